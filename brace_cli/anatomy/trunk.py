"""The trunk model carried by every stage file: subject, skin, bones, spine, tissue, joints.

`Trunk` is the in-memory form; `write_trunk`/`read_trunk` map it to the HDF5 groups of
docs/design.md section 7 (a contract: outside tools read them), one `io.schema` group each.
"""
from dataclasses import dataclass

import numpy as np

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
    calibration: dict = None  # per-patient scales (/calibration: names, scales, history, attrs)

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


def tissue_material(tissue):
    """The /tissue/material record of a configuration's `tissue` section (one material)."""
    mu, lam = lame_from_young(tissue["young_Pa"], tissue["poisson"])
    return {"model": tissue["model"], "mu_Pa": mu, "lambda_Pa": lam, "young_Pa": tissue["young_Pa"],
            "poisson": tissue["poisson"]}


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
    g = write_group(f, "tissue", {"nodes": t.nodes, "tets": t.tets, "attached_bone": t.attached_bone}, dims)
    write_attrs(g, "material", t.material)
    write_group(f, "joints", {"bone_a": t.joint_bone_a, "bone_b": t.joint_bone_b, "anchor": t.joint_anchor,
                              "frame": t.joint_frame, "k_translation_N_per_m": t.joint_k_translation,
                              "k_rotation_Nm_per_rad": t.joint_k_rotation, "kind": t.joint_kind}, dims)
    if t.calibration:
        c = t.calibration
        write_group(f, "calibration", {k: c[k] for k in ("names", "scales", "history")}, dims, attrs=c["attrs"])


def read_trunk(f, dims=None):
    """The Trunk of an open stage file (every group checked against the schema)."""
    dims = {} if dims is None else dims
    subject = read_group(f, "subject", dims)
    skin, bones = read_group(f, "skin", dims), read_group(f, "bones", dims)
    spine, tissue = read_group(f, "spine", dims), read_group(f, "tissue", dims)
    joints = read_group(f, "joints", dims)
    calibration = read_group(f, "calibration", dims, optional=True)
    if calibration is not None:
        calibration["names"] = list(calibration["names"])
        calibration["attrs"] = calibration.pop("attrs")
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
        geometry=read_attrs(f, "subject/geometry") or None, calibration=calibration,
    )
