"""`calibrate`: a mesh stage + the subject's flexibility radiograph -> the same stage with
/calibration (CAL.h5), whose scales every later stage applies (docs/personalisation.md)."""
import dataclasses
import logging
import math
import time

from brace_cli.design.calibration import TESTS, FlexibilityScene, convex_side, fit, flexibility_scene_config
from brace_cli.errors import ConfigError, InputError
from brace_cli.io.config import dump
from brace_cli.stages import engine
from brace_cli.stages.objects import MeshStage, as_stage, stage_config

log = logging.getLogger("brace.calibrate")


def flexibility_of(trunk, source, test=None, cobb_deg=None):
    """(test, measured Cobb deg) from the subject's `flexibility:` (or the arguments), checked
    against the rest curve the mesh measured (the subject file is checked when read)."""
    flex = trunk.subject.get("flexibility") or {}
    test = test or flex.get("test")
    cobb = flex.get("cobb_deg") if cobb_deg is None else cobb_deg
    if test is None or cobb is None:
        raise InputError(source, "subject flexibility", "expected a flexibility: section (test, cobb_deg) in the "
                         "subject file, or --test and --cobb")
    if test not in TESTS:
        raise InputError(source, "subject flexibility.test", f"expected {'|'.join(sorted(TESTS))} (a test with a "
                         f"scene), got {test!r}")
    return test, float(cobb)


def calibrate(stage, test=None, cobb_deg=None, pipeline=None, overrides=None):
    """Fit the stiffness scales `calibration.scales` (one common factor) so that the test scene
    reproduces the flexibility radiograph's Cobb angle.

    stage: a mesh stage (object or file; a calibrated one is recalibrated from the built
    stiffnesses); test, cobb_deg: the test and its measured Cobb angle (deg, signed: negative =
    reversed), default the subject file's `flexibility:`. Returns a MeshStage with /calibration."""
    t0 = time.perf_counter()
    src = as_stage(stage, ("mesh",))
    cfg = stage_config(src, pipeline, overrides)
    test, measured = flexibility_of(src.trunk, src.name, test, cobb_deg)
    rest = float(src.metrics.get("cobb_rest_deg", math.nan))
    if not (measured < rest):
        raise InputError(src.name, "flexibility.cobb_deg", f"expected less than the standing Cobb angle "
                         f"{rest:.2f} deg for a correcting test, got {measured:g}")
    side = (src.trunk.subject.get("flexibility") or {}).get("side")
    if side is not None and side != convex_side(src.trunk):
        raise InputError(src.name, "flexibility.side", f"expected the convex side {convex_side(src.trunk)} "
                         f"(the correcting bend), got {side!r}")
    c = cfg["calibration"]
    lo, hi = c["bounds"]
    if not (0 < lo < 1 < hi):
        raise ConfigError("pipeline", "calibration.bounds", f"expected 0 < low < 1 < high, got {c['bounds']}")
    trunk = dataclasses.replace(engine.with_material(src.trunk, cfg), calibration=None)
    model = engine.build_model(trunk, None, flexibility_scene_config(cfg, trunk, test), source=src.name)
    try:
        out = fit(FlexibilityScene(model), c["scales"], measured, {}, (lo, hi), c["tolerance_deg"], c["max_iterations"])
    except ValueError as exc:
        raise ConfigError("pipeline", "calibration.scales", str(exc)) from None
    attrs = {"test": test, "measured_cobb_deg": out["measured_cobb_deg"],
             "calibrated_cobb_deg": out["calibrated_cobb_deg"], "residual_deg": out["residual_deg"],
             "factor": out["factor"], "iterations": out["iterations"], "evaluations": out["evaluations"],
             "input_sha256": src.file_sha256 or "", "status": out["status"], "message": out["message"],
             "standing_cobb_deg": rest, "wall_s": time.perf_counter() - t0}
    names = list(out["scales"])
    calibration = {"names": names, "scales": [out["scales"][n] for n in names], "history": out["history"],
                   "attrs": attrs}
    log.info("%s: %s Cobb %.2f deg (standing %.2f): factor %.4f on %s, test scene %.4f deg, %d evaluations",
             trunk.subject["id"], test, measured, rest, out["factor"], ", ".join(names), out["calibrated_cobb_deg"],
             out["evaluations"])
    cal_trunk = dataclasses.replace(trunk, calibration=calibration)
    return MeshStage(trunk=cal_trunk, config_yaml=dump(cfg), input_sha256=src.file_sha256 or "",
                     metrics=dict(src.metrics), timing=dict(src.timing, calibrate_s=time.perf_counter() - t0),
                     wall_s=time.perf_counter() - t0)
