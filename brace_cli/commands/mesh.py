"""`brace mesh SUBJECT.yaml -o mesh.h5`: synthetic anatomy and the soft-tissue tet mesh."""
import logging
import time

import click
import numpy as np

from ..errors import ConfigError, InputError
from .common import check_output, config_text, output_option, resolve_config, stage_options

log = logging.getLogger("brace.mesh")


def build_trunk(subject, subject_yaml, cfg, source="subject"):
    """Subject + configuration -> Trunk (anatomy, scene selection, TetGen mesh)."""
    from .. import anatomy as anat
    from ..cobb import cobb_angle
    from ..energies.tissue import lame_from_young
    from ..meshing import tetrahedralize
    from ..trunk import Trunk, select_components

    timing = {}
    t0 = time.perf_counter()
    try:
        acfg = anat.anatomy_config(cfg["anatomy"] or {})
    except KeyError as exc:
        raise ConfigError("pipeline", f"anatomy.{exc.args[0]}", "unknown key") from None
    geometry = None
    if subject.get("geometry"):  # user data: the template morphed onto the scan and landmarks
        from ..morph import build_user_anatomy
        from ..userdata import load_geometry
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
    mu, lam = lame_from_young(cfg["tissue"]["young_Pa"], cfg["tissue"]["poisson"])
    trunk = Trunk(subject=subject, subject_yaml=subject_yaml,
                  skin_vertices=a.skin_vertices, skin_faces=a.skin_faces,
                  spine_names=list(anat.VERTEBRAE), endplate_sup=a.endplate_sup, endplate_inf=a.endplate_inf,
                  nodes=nodes, tets=tets, attached_bone=attached,
                  material={"model": cfg["tissue"]["model"], "mu_Pa": mu, "lambda_Pa": lam,
                            "young_Pa": cfg["tissue"]["young_Pa"], "poisson": cfg["tissue"]["poisson"]},
                  **sel)
    R = trunk.rest_rotation[trunk.spine_bone_index]
    angle, i, j = cobb_angle(R, trunk.endplate_sup, trunk.endplate_inf)
    trunk.cobb_rest = (float(np.degrees(angle)), anat.VERTEBRAE[i], anat.VERTEBRAE[j])
    trunk.geometry = None if geometry is None else geometry_provenance(geometry, a)
    return trunk, timing


def geometry_provenance(geometry, anatomy):
    """Attributes of /subject/geometry: the user files and what the fit did (docs/user-data.md)."""
    import yaml
    info = anatomy.info
    return {"skin": geometry.skin.path, "skin_sha256": geometry.skin_sha256,
            "landmarks": geometry.landmarks.path, "landmarks_sha256": geometry.landmarks_sha256,
            "units": geometry.units, "skin_repairs": "; ".join(geometry.skin.repairs),
            "template_yaml": yaml.safe_dump(info["template"], sort_keys=False),
            "max_bone_displacement_m": info["max_bone_displacement_m"],
            "n_points_pulled_inside": info["n_points_pulled_inside"], "max_pull_m": info["max_pull_m"],
            "n_points_dropped": info["n_dropped_skin_clearance_user"] + info["n_dropped_bone_overlap_user"]}


@click.command("mesh")
@click.argument("subject_file", type=click.Path(dir_okay=False))
@output_option
@click.option("--vtu", type=click.Path(dir_okay=False), default=None, help="Also write the mesh for ParaView.")
@stage_options
def command(subject_file, output, vtu, pipeline, overrides):
    """Anatomy (synthetic, or fitted to the subject's `geometry:` files) and tissue tet mesh."""
    from ..stagefile import stage_writer
    from ..subject import load_subject
    from ..trunk import write_trunk

    check_output(output, subject_file)
    if vtu:
        check_output(vtu, subject_file)
    cfg = resolve_config(pipeline, overrides)
    subject, text = load_subject(subject_file)
    trunk, timing = build_trunk(subject, text, cfg, source=subject_file)
    log.info("%s: %d bones, %d joints, %d tissue nodes, %d tets, %d skin triangles; rest Cobb %.2f deg (%s-%s)",
             subject["id"], trunk.n_bones, len(trunk.joint_bone_a), len(trunk.nodes), len(trunk.tets),
             len(trunk.skin_faces), *trunk.cobb_rest)
    with stage_writer(output, "mesh", config_text(cfg), subject_file) as f:
        write_trunk(f, trunk)
        if trunk.geometry:
            g = f["subject"].create_group("geometry")
            for k, v in trunk.geometry.items():
                g.attrs[k] = v
        m = f.create_group("metrics")
        m.attrs["cobb_rest_deg"], m.attrs["cobb_upper_end"], m.attrs["cobb_lower_end"] = trunk.cobb_rest
        tg = f.create_group("timing")
        for k, v in timing.items():
            tg.attrs[k] = v
    if vtu:
        write_vtu(vtu, trunk.nodes, trunk.tets, {"attached_bone": trunk.attached_bone})


def write_vtu(path, nodes, tets, point_data=None):
    import meshio
    from ..errors import OutputError
    try:
        meshio.write(path, meshio.Mesh(nodes, [("tetra", np.asarray(tets))], point_data=point_data or {}))
    except OSError as exc:
        raise OutputError(f"{path}: cannot write ({exc.strerror or exc})") from None
