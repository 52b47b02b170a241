"""Subject + configuration -> Trunk: the anatomy (synthetic or fitted to user data), the scene's
components and the TetGen mesh of the soft tissue."""
import time

import numpy as np
import yaml

from brace_cli.anatomy import synthetic as anat
from brace_cli.anatomy.cobb import cobb_angle
from brace_cli.anatomy.meshing import tetrahedralize
from brace_cli.anatomy.morph import build_user_anatomy
from brace_cli.anatomy.regions import label_tets
from brace_cli.anatomy.trunk import Trunk, select_components, tissue_material
from brace_cli.anatomy.userdata import load_geometry
from brace_cli.errors import ConfigError, InputError


def build_trunk(subject, subject_yaml, cfg, source="subject"):
    """Subject + configuration -> (Trunk, timing): anatomy, scene selection, TetGen mesh."""
    timing = {}
    t0 = time.perf_counter()
    try:
        acfg = anat.anatomy_config(cfg["anatomy"] or {})
    except KeyError as exc:
        raise ConfigError("pipeline", f"anatomy.{exc.args[0]}", "unknown key") from None
    geometry = None
    if subject.get("geometry"):  # user data: the template morphed onto the scan and landmarks
        geometry = load_geometry(subject, source)
        a = build_user_anatomy(subject, acfg, geometry, source)
    else:
        try:
            a = anat.build_anatomy(subject, acfg)
        except ValueError as exc:
            raise InputError(source, "curve", str(exc)) from None
    timing["anatomy_s"] = time.perf_counter() - t0
    comps = cfg["scene"]["components"]
    try:
        sel = select_components(a, comps)
    except ValueError as exc:
        raise ConfigError("pipeline", "scene.components", str(exc)) from None
    t0 = time.perf_counter()
    if "tissue" in comps:
        nodes, tets, attached = tetrahedralize(a.skin_vertices, a.skin_faces, sel["sample_points"],
                                               sel["sample_bone"], cfg["mesh"])
    else:  # e.g. the flexibility scene: no tetrahedral mesh at all
        nodes, tets, attached = np.zeros((0, 3)), np.zeros((0, 4), int), np.zeros(0, int)
    timing["tetgen_s"] = time.perf_counter() - t0
    region, names = label_tets(nodes, tets, a.skin_vertices, a.skin_faces, a.vertebra_centres,
                               float(subject["height_cm"]) / 100.0, acfg, cfg["tissue"])
    attrs, mat = tissue_material(cfg["tissue"], region, names)
    trunk = Trunk(subject=subject, subject_yaml=subject_yaml,
                  skin_vertices=a.skin_vertices, skin_faces=a.skin_faces,
                  spine_names=list(anat.VERTEBRAE), endplate_sup=a.endplate_sup, endplate_inf=a.endplate_inf,
                  nodes=nodes, tets=tets, attached_bone=attached, material=attrs,
                  geometry=None if geometry is None else geometry_provenance(geometry, a),
                  tissue_region=region, region_names=names, tissue_mu=mat["mu_Pa"], tissue_lambda=mat["lambda_Pa"],
                  **sel)
    return trunk, timing


def rest_cobb(trunk):
    """(Cobb angle in degrees, upper end, lower end) of the rest spine."""
    R = trunk.rest_rotation[trunk.spine_bone_index]
    angle, i, j = cobb_angle(R, trunk.endplate_sup, trunk.endplate_inf)
    return float(np.degrees(angle)), trunk.spine_names[i], trunk.spine_names[j]


def geometry_provenance(geometry, anatomy):
    """Attributes of /subject/geometry: the user files and what the fit did (docs/user-data.md)."""
    info = anatomy.info
    return {"skin": geometry.skin.path, "skin_sha256": geometry.skin_sha256,
            "landmarks": geometry.landmarks.path, "landmarks_sha256": geometry.landmarks_sha256,
            "units": geometry.units, "skin_repairs": "; ".join(geometry.skin.repairs),
            "template_yaml": yaml.safe_dump(info["template"], sort_keys=False),
            "max_bone_displacement_m": info["max_bone_displacement_m"],
            "n_points_pulled_inside": info["n_points_pulled_inside"], "max_pull_m": info["max_pull_m"],
            "n_points_dropped": info["n_dropped_skin_clearance_user"] + info["n_dropped_bone_overlap_user"]}
