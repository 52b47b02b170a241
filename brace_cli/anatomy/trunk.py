"""The trunk model carried by every stage file: subject, skin, bones, spine, tissue, joints.

`Trunk` is the in-memory form; `write_trunk`/`read_trunk` map it to the HDF5 groups of
docs/design.md section 7 (a contract: outside tools read them), one `io.schema` group each.
"""
import dataclasses
from dataclasses import dataclass

import numpy as np

from brace_cli.anatomy.regions import REMAINDER
from brace_cli.io.config import safe_load
from brace_cli.io.schema import read_attrs, read_group, write_attrs, write_group
from brace_cli.mechanics.energies.tissue import lame_from_young

COMPONENT_OF_KIND = {"vertebra": "vertebrae", "rib": "ribs", "sternum": "sternum", "pelvis": "pelvis"}


@dataclass
class Trunk:
    subject: dict
    subject_yaml: str
    skin_vertices: np.ndarray
    skin_faces: np.ndarray
    bone_names: list
    bone_kind: list
    rest_translation: np.ndarray
    rest_rotation: np.ndarray
    fixed: np.ndarray
    spine_names: list
    spine_bone_index: np.ndarray
    endplate_sup: np.ndarray
    endplate_inf: np.ndarray
    nodes: np.ndarray
    tets: np.ndarray
    attached_bone: np.ndarray
    material: dict
    joint_bone_a: np.ndarray
    joint_bone_b: np.ndarray
    joint_anchor: np.ndarray
    joint_frame: np.ndarray
    joint_k_translation: np.ndarray
    joint_k_rotation: np.ndarray
    joint_kind: list
    sample_points: np.ndarray = None
    sample_bone: np.ndarray = None
    geometry: dict = None  # user data: the files and what the fit did (/subject/geometry attrs)
    tissue_region: np.ndarray = None   # (nt,) region label per tet (index into region_names)
    region_names: list = None          # ["trunk", ...] (anatomy/regions.py)
    tissue_mu: np.ndarray = None       # (nt,) Lamé μ per tet [Pa] (None: `material` alone)
    tissue_lambda: np.ndarray = None   # (nt,) Lamé λ per tet [Pa]

    @property
    def n_bones(self):
        return len(self.bone_names)

    def bone_index(self, name):
        return self.bone_names.index(name)


def select_components(anatomy, components):
    """Keep only the bones (and their joints and samples) of the listed scene components."""
    keep = np.array([COMPONENT_OF_KIND[k] in components for k in anatomy.bone_kind])
    if not keep[[i for i, k in enumerate(anatomy.bone_kind) if k == "pelvis"]].all():
        raise ValueError("every scene needs the pelvis (it anchors the spine)")
    new = -np.ones(len(keep), int)
    new[keep] = np.arange(keep.sum())
    jk = keep[anatomy.joint_bone_a] & keep[anatomy.joint_bone_b]
    sk = keep[anatomy.sample_bone]
    return dict(
        bone_names=[n for n, k in zip(anatomy.bone_names, keep) if k],
        bone_kind=[n for n, k in zip(anatomy.bone_kind, keep) if k],
        rest_translation=anatomy.rest_translation[keep],
        rest_rotation=anatomy.rest_rotation[keep],
        fixed=np.asarray(anatomy.fixed)[keep],
        spine_bone_index=new[np.asarray(anatomy.spine_bone_index)],
        joint_bone_a=new[anatomy.joint_bone_a[jk]], joint_bone_b=new[anatomy.joint_bone_b[jk]],
        joint_anchor=anatomy.joint_anchor[jk], joint_frame=anatomy.joint_frame[jk],
        joint_k_translation=anatomy.joint_k_translation[jk],
        joint_k_rotation=anatomy.joint_k_rotation[jk],
        joint_kind=[n for n, k in zip(anatomy.joint_kind, jk) if k],
        sample_points=anatomy.sample_points[sk], sample_bone=new[anatomy.sample_bone[sk]],
    )


def region_material(tissue, name):
    """(Young's modulus, Poisson's ratio) of region `name` in a `tissue` section (`trunk`: the
    section's own young_Pa, poisson)."""
    sec = tissue if name == REMAINDER else tissue[name]
    return float(sec["young_Pa"]), float(sec["poisson"])


def tissue_material(tissue, region, names=(REMAINDER,)):
    """The tissue material of a configuration's `tissue` section on tets labelled `region` (nt,)
    with region `names`: the /tissue/material attributes (`mu_Pa`, `lambda_Pa`, `young_Pa`,
    `poisson` only when one material fills the mesh) and the per-tet and per-region arrays of
    /tissue (docs/hdf5.md)."""
    names = list(names)
    E, nu = np.array([region_material(tissue, n) for n in names], float).reshape(-1, 2).T
    mu_r, lam_r = lame_from_young(E, nu)
    region = np.asarray(region, np.int64)
    attrs = {"model": tissue["model"]}
    used = np.unique(region) if len(region) else np.array([0])
    if len({(E[i], nu[i]) for i in used}) == 1:
        i = int(used[0])
        attrs.update({"mu_Pa": float(mu_r[i]), "lambda_Pa": float(lam_r[i]), "young_Pa": float(E[i]),
                      "poisson": float(nu[i])})
    return attrs, {"region": region, "region_names": names, "mu_Pa": mu_r[region], "lambda_Pa": lam_r[region]}


def with_tissue_material(trunk, tissue):
    """The trunk with the material of `tissue` (a configuration's section) on its labelled tets."""
    region = trunk.tissue_region if trunk.tissue_region is not None else np.zeros(len(trunk.tets), np.int64)
    names = trunk.region_names or [REMAINDER]
    attrs, a = tissue_material(tissue, region, names)
    return dataclasses.replace(trunk, material=attrs, tissue_region=a["region"], region_names=a["region_names"],
                               tissue_mu=a["mu_Pa"], tissue_lambda=a["lambda_Pa"])


def tet_lame(trunk):
    """(μ, λ) of the trunk's tets: per-tet arrays, or the scalars of a one-material record."""
    if trunk.tissue_mu is not None:
        return trunk.tissue_mu, trunk.tissue_lambda
    return float(trunk.material["mu_Pa"]), float(trunk.material["lambda_Pa"])


def subject_attrs(subject):
    """The /subject attributes of a subject mapping (`age_years` NaN when not given)."""
    age = subject.get("age_years")
    return {"id": subject["id"], "sex": subject["sex"], "age_years": np.nan if age is None else float(age),
            "height_cm": float(subject["height_cm"])}


def subject_record(subject_yaml, attrs):
    """`Trunk.subject` as a stage file holds it: the subject file's mapping with the /subject
    attributes over it (the same in memory and after reading a file back)."""
    return safe_load(subject_yaml) | dict(attrs)


def write_trunk(f, t: Trunk, dims):
    """Write the trunk groups (all stages) to an open h5py file; `dims`: the file's sizes."""
    g = write_group(f, "subject", {"yaml": t.subject_yaml}, dims, attrs=subject_attrs(t.subject))
    if t.geometry:
        write_attrs(g, "geometry", t.geometry)
    write_group(f, "skin", {"vertices": t.skin_vertices, "faces": t.skin_faces}, dims)
    write_group(f, "bones", {"names": t.bone_names, "kind": t.bone_kind, "rest_translation": t.rest_translation,
                             "rest_rotation": t.rest_rotation, "fixed": np.asarray(t.fixed, bool),
                             "sample_points": t.sample_points, "sample_bone": t.sample_bone}, dims)
    write_group(f, "spine", {"names": t.spine_names, "bone_index": t.spine_bone_index,
                             "endplate_sup": t.endplate_sup, "endplate_inf": t.endplate_inf}, dims)
    per_tet = {"region": t.tissue_region, "region_names": t.region_names, "mu_Pa": t.tissue_mu,
               "lambda_Pa": t.tissue_lambda} if t.tissue_mu is not None else {}
    g = write_group(f, "tissue", {"nodes": t.nodes, "tets": t.tets, "attached_bone": t.attached_bone} | per_tet,
                    dims)
    write_attrs(g, "material", t.material)
    write_group(f, "joints", {"bone_a": t.joint_bone_a, "bone_b": t.joint_bone_b, "anchor": t.joint_anchor,
                              "frame": t.joint_frame, "k_translation_N_per_m": t.joint_k_translation,
                              "k_rotation_Nm_per_rad": t.joint_k_rotation, "kind": t.joint_kind}, dims)


def read_trunk(f, dims=None):
    """The Trunk of an open stage file (every group checked against the schema)."""
    dims = {} if dims is None else dims
    subject = read_group(f, "subject", dims)
    skin, bones = read_group(f, "skin", dims), read_group(f, "bones", dims)
    spine, tissue = read_group(f, "spine", dims), read_group(f, "tissue", dims)
    joints = read_group(f, "joints", dims)
    return Trunk(
        subject=subject_record(subject["yaml"], subject["attrs"]), subject_yaml=subject["yaml"],
        skin_vertices=skin["vertices"], skin_faces=skin["faces"],
        bone_names=list(bones["names"]), bone_kind=list(bones["kind"]),
        rest_translation=bones["rest_translation"], rest_rotation=bones["rest_rotation"], fixed=bones["fixed"],
        spine_names=list(spine["names"]), spine_bone_index=spine["bone_index"],
        endplate_sup=spine["endplate_sup"], endplate_inf=spine["endplate_inf"],
        nodes=tissue["nodes"], tets=tissue["tets"], attached_bone=tissue["attached_bone"],
        material=read_attrs(f, "tissue/material"),
        joint_bone_a=joints["bone_a"], joint_bone_b=joints["bone_b"], joint_anchor=joints["anchor"],
        joint_frame=joints["frame"], joint_k_translation=joints["k_translation_N_per_m"],
        joint_k_rotation=joints["k_rotation_Nm_per_rad"], joint_kind=list(joints["kind"]),
        sample_points=bones.get("sample_points"), sample_bone=bones.get("sample_bone"),
        geometry=read_attrs(f, "subject/geometry") or None,
        **_per_tet_material(tissue, read_attrs(f, "tissue/material")),
    )


def _per_tet_material(tissue, material):
    """The Trunk's per-tet fields from a /tissue group; files without labels (older writers)
    are one region, `trunk`, of the /tissue/material attributes."""
    nt = len(tissue["tets"])
    if "mu_Pa" in tissue:
        region = tissue.get("region", np.zeros(nt, np.int64))
        names = list(tissue["region_names"]) if "region_names" in tissue else [REMAINDER]
        return {"tissue_region": region, "region_names": names, "tissue_mu": tissue["mu_Pa"],
                "tissue_lambda": tissue["lambda_Pa"]}
    return {"tissue_region": np.zeros(nt, np.int64), "region_names": [REMAINDER],
            "tissue_mu": np.full(nt, float(material["mu_Pa"])),
            "tissue_lambda": np.full(nt, float(material["lambda_Pa"]))}
