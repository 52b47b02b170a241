"""`init_brace`: a mesh stage -> the reference Boston brace and its design space (`BraceStage`).

The design heights follow the three-point principle (docs/design.md 4.4): the apex and the
end vertebrae below and above it, clamped inside the brace; more than three heights are spread
evenly between the clamped end levels, keeping the apex.
"""
import logging
import time

import numpy as np

from brace_cli.anatomy.cobb import main_curve
from brace_cli.brace import geometry as bg
from brace_cli.brace.file import brace_record
from brace_cli.errors import ConfigError
from brace_cli.io.config import dump
from brace_cli.stages.objects import BraceStage, as_stage, stage_config

log = logging.getLogger("brace.init")


def init_brace(stage, pipeline=None, overrides=None):
    """Reference brace surface, straps, hinge and design space from a mesh stage (or its file)."""
    t0 = time.perf_counter()
    src = as_stage(stage, ("mesh",))
    cfg = stage_config(src, pipeline, overrides)
    brace = make_brace(src.trunk, cfg)
    log.info("%s: brace %d triangles, heights %s m", src.trunk.subject["id"], len(brace["faces"]),
             np.round(brace["heights"], 3))
    return BraceStage(trunk=src.trunk, config_yaml=dump(cfg), input_sha256=src.file_sha256 or "",
                      metrics=dict(src.metrics), timing=dict(src.timing), brace=brace,
                      wall_s=time.perf_counter() - t0)


def brace_config(cfg):
    """The `brace` section of a resolved configuration, checked (brace.geometry)."""
    try:
        return bg.resolve_brace_config(cfg["brace"])
    except ValueError as exc:
        raise ConfigError("pipeline", "brace", str(exc)) from None


def main_curve_of(trunk):
    """The subject's main curve (apex, end vertebrae): given in the subject file, or measured on
    the rest spine (user data without a curve)."""
    curve = trunk.subject.get("curve")
    if curve is not None:
        return curve
    idx = trunk.spine_bone_index
    curve = main_curve(trunk.rest_rotation[idx], trunk.endplate_sup, trunk.endplate_inf,
                       trunk.rest_translation[idx], trunk.spine_names)
    if curve["apex"] is None:
        raise ConfigError("subject", "curve", f"the measured curve {curve['upper_end']}-{curve['lower_end']} "
                          "has no apex between its end vertebrae; give curve: in the subject file "
                          "to place the design heights")
    return curve


def design_heights(trunk, cfg, bcfg):
    """(brace range (y_bottom, y_top), the K design heights) of a trunk."""
    d = cfg["design"]
    names = trunk.spine_names
    yv = trunk.rest_translation[trunk.spine_bone_index, 1]
    for key in ("brace_bottom", "brace_top"):
        if d[key] not in names:
            raise ConfigError("pipeline", f"design.{key}", f"expected a vertebra T1..L5, got {d[key]!r}")
    curve = main_curve_of(trunk)
    y_lo, y_hi = bg.clamp_brace_range(trunk.skin_vertices, yv[names.index(d["brace_bottom"])],
                                      yv[names.index(d["brace_top"])], bcfg)
    K = int(d["n_heights"])
    if K < 3:
        raise ConfigError("pipeline", "design.n_heights", f"expected at least 3, got {K}")
    y_low_end, y_apex, y_up_end = (yv[names.index(curve[k])] for k in ("lower_end", "apex", "upper_end"))
    base = bg.clamp_design_heights([y_low_end, y_apex, y_up_end], y_lo, y_hi, bcfg)
    if K > 3:  # spread evenly between the (clamped) end levels, keeping the apex; spreading
        # before clamping would pile the heights beyond the brace rim 1 mm apart
        lower = np.linspace(base[0], base[1], (K + 1) // 2 + 1)[:-1]
        upper = np.linspace(base[1], base[2], K - len(lower))
        base = np.concatenate([lower, upper])
    return (y_lo, y_hi), bg.clamp_design_heights(base, y_lo, y_hi, bcfg)


def make_brace(trunk, cfg):
    """The brace dict (brace/file.py) of the reference brace for a trunk and a configuration."""
    bcfg = brace_config(cfg)
    y_range, heights = design_heights(trunk, cfg, bcfg)
    center_x = 0.0  # the central sacral vertical line: origin at the centre of S1 (docs/design.md 3.2)
    try:
        geo = bg.build_brace(trunk.skin_vertices, trunk.skin_faces, *y_range, heights, center_x, bcfg,
                             tuple(cfg["design"]["axes"]))
    except ValueError as exc:
        raise ConfigError("pipeline", "brace", str(exc)) from None
    return brace_record(geo, bcfg["k_strap_N_per_m"], bg.regularization_stiffness(bcfg), y_range)
