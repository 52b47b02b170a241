"""Exports of a stage: the trunk for ParaView (VTU), the brace for fabrication (STL), and the
subject as user data (skin STL + landmark CSV + subject YAML, docs/user-data.md)."""
import contextlib
from pathlib import Path

import numpy as np
import trimesh

from brace_cli.anatomy.subject import user_data_yaml
from brace_cli.anatomy.userdata import UNIT_SCALE, write_landmarks_csv
from brace_cli.errors import InputError, OutputError
from brace_cli.io import export as io_export
from brace_cli.io.atomic import atomic_paths
from brace_cli.io.stagefile import STAGES, open_stage
from brace_cli.stages.objects import Stage, as_stage


def export(stage, vtu=None, stl=None, thickness_mm=4.0, split=False, brace_vtu=None):
    """Write the deformed trunk (`vtu`), the designed brace as a closed solid shell
    `thickness_mm` thick (`stl`; with `split` also one STL per half) and/or the designed brace
    surface with its contact pressure per vertex (`brace_vtu`) of a stage object or file;
    returns a summary per output (io/export.py)."""
    if isinstance(stage, Stage):
        with stage.h5() as f:
            return io_export.export_file(f, vtu, stl, thickness_mm, split, brace_vtu)
    with open_stage(stage, STAGES) as f:
        return io_export.export_file(f, vtu, stl, thickness_mm, split, brace_vtu)


def export_subject(stage, output_dir, units="m"):
    """Write a stage's subject as user data into `output_dir`: <id>.yaml (a subject file with a
    `geometry:` section), <id>_skin.stl (the rest skin, ASCII STL with shortest round-trip
    decimals, so it reads back bit for bit) and <id>_landmarks.csv (per vertebra the rest
    centre and the world directions of the superior and inferior endplates, R_i d_sup and
    R_i d_inf, exactly what cobb.py measures), so that `mesh` re-imports it. The three files
    are renamed into place together; nothing is left behind on error. Returns their paths."""
    if units not in UNIT_SCALE:
        raise InputError("export-subject", "units", f"expected m|mm, got {units!r}")
    src = as_stage(stage, STAGES)
    trunk = src.trunk
    idx = np.asarray(trunk.spine_bone_index, np.int64)
    R = trunk.rest_rotation[idx]
    sup = np.einsum("nij,nj->ni", R, trunk.endplate_sup)
    inf = np.einsum("nij,nj->ni", R, trunk.endplate_inf)
    sup /= np.linalg.norm(sup, axis=1, keepdims=True)
    inf /= np.linalg.norm(inf, axis=1, keepdims=True)
    scale = 1.0 / UNIT_SCALE[units]
    sid = str(trunk.subject["id"])
    out = Path(output_dir)
    names = {"yaml": f"{sid}.yaml", "skin": f"{sid}_skin.stl", "landmarks": f"{sid}_landmarks.csv"}
    if out.exists() and not out.is_dir():
        raise OutputError(f"{out}: -o: expected a directory, got a file")
    created = not out.exists()
    keys = ("skin", "landmarks", "yaml")
    try:
        with atomic_paths([out / names[k] for k in keys]) as tmps:
            tmp = dict(zip(keys, tmps))
            mesh = trimesh.Trimesh(trunk.skin_vertices * scale, np.asarray(trunk.skin_faces), process=False)
            mesh.export(tmp["skin"], file_type="stl_ascii")  # exact doubles: the round trip is exact
            write_landmarks_csv(tmp["landmarks"], trunk.spine_names, trunk.rest_translation[idx] * scale, sup, inf)
            tmp["yaml"].write_text(user_data_yaml(trunk.subject, src.name, units, names["skin"], names["landmarks"]))
    except BaseException:
        if created:
            with contextlib.suppress(OSError):
                out.rmdir()
        raise
    return {k: out / v for k, v in names.items()}
