"""Calibration (docs/personalisation.md): the scale derivatives by the adjoint against central
differences of full equilibria, recovery of known scales from a synthetic radiograph, the
CAL.h5 chain (/calibration carried and applied downstream)."""
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import brace_cli as bc
from brace_cli.design.calibration import FlexibilityScene, flexibility_scene_config
from brace_cli.design.parameters import PARAMETERS, set_scales
from brace_cli.errors import ConfigError, ConvergenceError, InputError
from brace_cli.mechanics.layout import State
from brace_cli.stages.engine import build_model, with_material
from brace_cli.stages.objects import stage_config

ROOT = Path(__file__).resolve().parent.parent
TRUNK = ("tissue", "joints_intervertebral", "joints_costal")


def scene(mesh, test="side_bending"):
    st = bc.load(mesh)
    cfg = stage_config(st, None, {"solver.tolerance_N": 1e-10})
    tr = with_material(st.trunk, cfg)
    return FlexibilityScene(build_model(tr, None, flexibility_scene_config(cfg, tr, test)))


@pytest.mark.parametrize("test", ["side_bending", "supine"])
def test_scale_gradient_matches_central_differences(coarse_s1, test):
    """dΨ/dθ by the adjoint = central differences of full equilibria, every trunk scale, to 1e-4
    relative (the calibration objective's gradient is c dΨ/dc of these)."""
    sc = scene(coarse_s1 / "mesh.h5", test)
    theta = {"tissue": 0.8, "joints_intervertebral": 0.7, "joints_costal": 1.3}
    psi, g = sc.cobb(theta, TRUNK, gradient=True)
    for k, name in enumerate(TRUNK):
        h = 1e-4 * theta[name]
        up = sc.cobb(dict(theta, **{name: theta[name] + h}))[0]
        down = sc.cobb(dict(theta, **{name: theta[name] - h}))[0]
        fd = (up - down) / (2 * h)
        assert abs(g[k] - fd) <= 1e-4 * abs(fd) + 1e-9, (test, name, g[k], fd)
    assert np.all(np.abs(g) > 1e-3)  # every scale moves the test's Cobb angle


@pytest.mark.parametrize("scales,truth", [(TRUNK, 0.6), (("joints_intervertebral",), 0.6)])
def test_recovers_known_scales_from_a_synthetic_radiograph(coarse_s1, scales, truth):
    """A patient with stiffness × truth: its test scene gives the 'radiograph'; calibrating from
    that one angle returns the factor within 2 % (the identifiable combination: one common
    factor on the listed families)."""
    sc = scene(coarse_s1 / "mesh.h5")
    radiograph = sc.cobb(dict.fromkeys(scales, truth))[0]
    overrides = {"calibration.scales": list(scales)}
    cal = bc.calibrate(coarse_s1 / "mesh.h5", test="side_bending", cobb_deg=radiograph, overrides=overrides)
    c = cal.trunk.calibration
    assert c["names"] == list(scales)
    assert np.allclose(c["scales"], truth, rtol=0.02)
    assert abs(c["attrs"]["calibrated_cobb_deg"] - radiograph) < 0.01
    assert c["attrs"]["measured_cobb_deg"] == radiograph


def test_cal_file_is_carried_and_applied_downstream(coarse_s1, tmp_path):
    """CAL.h5 is a mesh stage with /calibration: init-brace accepts it, every later stage carries
    the group, and the equilibrium uses the scales (a softer trunk corrects more)."""
    rest = bc.load(coarse_s1 / "mesh.h5").metrics["cobb_rest_deg"]
    cal = bc.calibrate(coarse_s1 / "mesh.h5", test="side_bending", cobb_deg=0.3 * rest).save(tmp_path / "cal.h5")
    factor = cal.trunk.calibration["attrs"]["factor"]
    assert factor < 1  # the radiograph asks for more bending than the built stiffness gives
    sim = bc.simulate(bc.init_brace(tmp_path / "cal.h5")).save(tmp_path / "sim.h5")
    again = bc.load(tmp_path / "sim.h5").trunk.calibration
    assert again["names"] == cal.trunk.calibration["names"]
    assert np.array_equal(again["scales"], cal.trunk.calibration["scales"])
    assert again["attrs"]["input_sha256"] == bc.load(coarse_s1 / "mesh.h5").file_sha256
    plain = bc.load(coarse_s1 / "sim.h5")
    assert sim.metrics["cobb_deg"] < plain.metrics["cobb_deg"] - 0.05
    model = bc.model_of(tmp_path / "sim.h5")
    assert model.scales["tissue"] == pytest.approx(factor)
    assert model.scales["contact"] == 1.0


def test_set_scales_multiplies_the_terms(coarse_s1):
    """θ scales each term's energy linearly: W_t(x; θ) = θ W_t(x; 1) at a fixed state."""
    model = bc.model_of(coarse_s1 / "sim.h5")
    st = bc.load(coarse_s1 / "sim.h5").state
    x = State(st["brace/dofs"], st["bones/translation"], st["bones/rotation"], st["tissue/nodes"])
    e1 = model.system.evaluate(x, gradient=False).energies
    set_scales(model, {n: 1.7 for n in PARAMETERS})
    e2 = model.system.evaluate(x, gradient=False).energies
    for term in ("tissue", "joints", "contact", "strap"):
        assert e2[term] == pytest.approx(1.7 * e1[term], rel=1e-12), term
    assert e2["reg"] == e1["reg"]
    assert not math.isnan(e2["contact"])


def test_side_bending_pipeline_is_the_calibration_scene(coarse_s1, tmp_path):
    """pipelines/bending_side.yaml through `simulate` gives the calibration scene's equilibrium
    at θ = 1 (S1 is convex right: +7.5 N·m)."""
    sc = scene(coarse_s1 / "mesh.h5")
    state = sc.solve({})
    sim = bc.simulate(coarse_s1 / "mesh.h5", pipeline=ROOT / "pipelines/bending_side.yaml",
                      overrides={"solver.tolerance_N": 1e-10})
    assert np.allclose(sim.state["bones/rotation"], state.R, atol=1e-7)
    # between the standing end vertebrae the curve is corrected (the free-end Cobb of
    # /metrics measures the largest tilt pair, here the bend of the whole trunk)
    assert sc.cobb({})[0] < 0.7 * sim.metrics["cobb_rest_deg"] < sim.metrics["cobb_deg"]


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "brace_cli.cli", *map(str, args)], capture_output=True, text=True)


def test_calibrate_cli_uses_the_subject_file_and_fails_in_one_line(coarse_s1, tmp_path):
    """`brace calibrate MESH -o CAL` reads the subject's flexibility: (S1: side bending 15.6°);
    bad requests are one-line errors with their exit codes and no file."""
    mesh = coarse_s1 / "mesh.h5"
    r = run_cli("-q", "calibrate", mesh, "-o", tmp_path / "cal.h5")
    assert r.returncode == 0, r.stderr
    a = bc.load(tmp_path / "cal.h5").trunk.calibration["attrs"]
    assert a["test"] == "side_bending" and a["measured_cobb_deg"] == 15.6
    assert abs(a["calibrated_cobb_deg"] - 15.6) <= 0.01
    cases = [(("--test", "fulcrum_bending"), InputError.exit_code, "flexibility.test"),
             (("--cobb", 40), InputError.exit_code, "less than the standing"),
             (("--cobb", -80), ConvergenceError.exit_code, "calibration:"),
             (("--set", "calibration.scales=[bones]"), ConfigError.exit_code, "unknown parameter 'bones'")]
    for args, code, text in cases:
        out = tmp_path / "bad.h5"
        r = run_cli("calibrate", mesh, "-o", out, *args)
        lines = r.stderr.strip().splitlines()
        assert r.returncode == code and len(lines) == 1 and text in lines[0], (args, r.stderr)
        assert "Traceback" not in r.stderr and not out.exists()
