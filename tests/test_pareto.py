"""`brace pareto` / `bc.pareto` (design/pareto.py, stages/pareto.py) on the coarse pipeline's S1:
the λ grid, the front's order, the ε-constraint points, the stage file against docs/hdf5.md,
and the report's pareto table and figure."""
import csv
import math
import shutil

import h5py
import numpy as np
import pytest
from click.testing import CliRunner
from test_pipeline import schema_problems

import brace_cli as bc
import brace_cli.design.pareto as dp
from brace_cli.cli import main
from brace_cli.design.objective import Objective, ReducedObjective
from brace_cli.design.pareto import lambda_front, lambda_grid, neighbour_pass
from brace_cli.io.config import pipeline_defaults
from brace_cli.stages.engine import model_of


def test_lambda_grid_holds_the_default_lambda():
    lams = lambda_grid(2e-7, [3.0, 1 / 3], 9)
    assert lams[4] == 2e-7 and np.all(np.diff(lams) < 0)
    assert lams[0] == pytest.approx(6e-7, rel=1e-12) and lams[-1] == pytest.approx(2e-7 / 3, rel=1e-12)
    assert np.allclose(np.diff(np.log(lams)), np.log(1 / 3) / 4)


@pytest.fixture(scope="module")
def front(coarse_pipeline_cli, tmp_path_factory):
    """A 3-point front and both ε-constraint points, saved to pareto.h5."""
    d = tmp_path_factory.mktemp("pareto")
    sim = coarse_pipeline_cli / "sim.h5"
    with h5py.File(coarse_pipeline_cli / "opt.h5") as f:  # the default-λ optimum: bounds that bind
        force, cobb = f["metrics"].attrs["total_force_N"], f["metrics"].attrs["cobb_deg"]
    stage = bc.pareto(sim, points=3, force_max_N=0.8 * force, cobb_max_deg=cobb - 0.3)
    stage.save(d / "pareto.h5")
    return d, stage


def test_front_rows(front):
    _, st = front
    p = st.pareto
    assert list(p["kind"]) == ["lambda"] * 3 + ["force_max", "cobb_max"]
    lam0 = p["attrs"]["lambda_default"]
    assert p["attrs"]["default_index"] == 1 and p["lambda"][1] == lam0 and np.all(np.diff(p["lambda"][:3]) < 0)
    assert all(math.isnan(v) for v in p["lambda"][3:]) and all(math.isnan(v) for v in p["bound"][:3])
    # along the front the contact penalty weakens: more force, less Cobb
    assert np.all(np.diff(p["force_N"][:3]) > 0) and np.all(np.diff(p["cobb_deg"][:3]) <= 0)
    # the file's /state and /metrics are the default-λ point's equilibrium
    assert st.metrics["cobb_deg"] == pytest.approx(p["cobb_deg"][1], rel=1e-12)
    assert st.metrics["total_force_N"] == pytest.approx(p["force_N"][1], rel=1e-9)
    assert np.array_equal(st.state["design"], p["designs"][1]) and np.array_equal(st.design, p["designs"][1])


def test_front_holds_the_optimize_optimum(coarse_pipeline_cli):
    """The continuation starts at λ0 from the initial design: with the optimiser's own gtol its
    point is `brace optimize`'s optimum (same start, same problem, so the same iterates), and the
    points on either side continue from it."""
    with h5py.File(coarse_pipeline_cli / "opt.h5") as f:
        design, L = f["optimization/design"][()], f["metrics"].attrs["objective"]
    st = bc.pareto(coarse_pipeline_cli / "sim.h5", points=3, overrides=["pareto.gtol=null"])
    p = st.pareto
    k = p["attrs"]["default_index"]
    assert np.allclose(p["designs"][k], design, rtol=0, atol=1e-9), (p["designs"][k], design)
    assert p["objective"][k] == pytest.approx(L, rel=1e-9)
    assert p["attrs"]["first_s"] == p["seconds"][k]
    assert p["force_N"][0] < p["force_N"][k] < p["force_N"][2]


def test_constrained_points_meet_their_bounds(front):
    _, st = front
    p = st.pareto
    tol = 1e-3  # pareto.constraint_tolerance, relative
    assert p["force_N"][3] <= p["bound"][3] * (1 + 2 * tol)
    assert p["cobb_deg"][4] <= p["bound"][4] * (1 + 2 * tol)
    # with force ≤ F the Cobb angle is no worse than the front's point below F
    below = [i for i in range(3) if p["force_N"][i] <= p["bound"][3]]
    assert p["cobb_deg"][3] <= min(p["cobb_deg"][i] for i in below) + 0.05


def test_pareto_file_round_trip_and_schema(front):
    d, st = front
    again = bc.load(d / "pareto.h5")
    assert type(again) is bc.ParetoStage
    for k in ("designs", "cobb_deg", "force_N", "steps", "lambda"):
        assert np.array_equal(again.pareto[k], st.pareto[k], equal_nan=True), k
    missing, undocumented = schema_problems([d / "pareto.h5"])
    assert not missing and not undocumented, (missing, undocumented)


def test_report_with_pareto(front, coarse_pipeline_cli, tmp_path):
    d, st = front
    work = tmp_path / "S1"
    work.mkdir()
    shutil.copy(coarse_pipeline_cli / "opt.h5", work / "opt.h5")
    shutil.copy(d / "pareto.h5", work / "pareto.h5")
    r = CliRunner().invoke(main, ["-q", "report", str(work / "opt.h5"), "-o", str(tmp_path / "res")],
                           catch_exceptions=False)
    assert r.exit_code == 0, r.output
    rows = list(csv.DictReader(open(tmp_path / "res/pareto.csv")))
    assert [x["kind"] for x in rows[:-1]] == list(st.pareto["kind"]) and rows[-1]["subject"] == "avg"
    for x, f, c in zip(rows, st.pareto["force_N"], st.pareto["cobb_deg"]):
        assert float(x["force_N"]) == pytest.approx(f, rel=1e-9) and float(x["cobb_deg"]) == pytest.approx(c, rel=1e-9)
    assert [x["default"] for x in rows[:3]] == ["0", "1", "0"]
    assert (tmp_path / "res/S1_pareto.png").stat().st_size > 10_000
    assert (tmp_path / "res/S1_sagittal.png").stat().st_size > 10_000
    cobb = next(csv.DictReader(open(tmp_path / "res/cobb.csv")))
    with h5py.File(work / "opt.h5") as f:
        m = dict(f["metrics"].attrs)
    for k in ("peak_pressure_kPa", "kyphosis_deg", "kyphosis_rest_deg", "lordosis_deg", "apical_rotation_deg",
              "trunk_shift_mm"):
        assert float(cobb[k]) == pytest.approx(m[k], rel=1e-9), k


def test_pareto_cli_and_bad_input(coarse_pipeline_cli, tmp_path):
    run = lambda *a: CliRunner().invoke(main, ["-q", "pareto", str(coarse_pipeline_cli / "sim.h5"), *a])  # noqa: E731
    r = run("-o", str(tmp_path / "p.h5"), "--points", "2", "--set", "optimizer.max_iterations=2")
    assert r.exit_code == 0, r.output
    with h5py.File(tmp_path / "p.h5") as f:
        assert f.attrs["stage"] == "pareto" and len(f["pareto/kind"]) == 2
    r = run("-o", str(tmp_path / "q.h5"), "--points", "1")
    assert r.exit_code == 2 and "--points" in r.output and "Traceback" not in r.output
    r = run("-o", str(tmp_path / "q.h5"), "--force-max-N", "-5")
    assert r.exit_code == 2 and "--force-max-N" in r.output
    r = run("-o", str(tmp_path / "q.h5"), "--set", "pareto.lambda_factors=[1.0, 1.0]")
    assert r.exit_code != 0 and "pareto.lambda_factors" in r.output


def test_inspect_summarises_the_front(front):
    """`brace inspect` of a pareto file has a /pareto line: its attributes and dataset sizes."""
    d, st = front
    line = next(x for x in bc.inspect(d / "pareto.h5").splitlines() if x.startswith("pareto: "))
    n = len(st.pareto["kind"])
    assert "default_index=1" in line and f"designs {n}x{st.pareto['designs'].shape[1]}" in line
    assert f"force_N {n}" in line


def test_continuation_runs_outward_from_lambda0(coarse_pipeline_cli, monkeypatch):
    """5 points: λ0 (the middle) first, then toward 3λ0, then again from λ0's optimum toward
    λ0/3 (then the neighbour pass, if a point's neighbour beats it); the second leg's first
    solve starts from λ0's design and equilibrium (or the predictor's move from it), not from
    the first leg's last point; each continuation point starts from its neighbour's curvature."""
    seen, solve = [], dp.optimize

    def watched(rf, p, bounds, method, options, metric=None):
        seen.append((rf.objective.lam, np.array(p, float), metric))
        return solve(rf, p, bounds, method, options, metric=metric)
    monkeypatch.setattr(dp, "optimize", watched)
    st = bc.pareto(coarse_pipeline_cli / "sim.h5", points=5, overrides=["optimizer.max_iterations=3"])
    lam = st.pareto["lambda"]
    assert [s[0] for s in seen[:5]] == [lam[2], lam[1], lam[0], lam[3], lam[4]]
    assert all(s[0] != lam[2] for s in seen[5:])  # the neighbour pass never re-optimises λ0's point
    d = st.pareto["designs"]
    p3 = seen[3][1]  # the second leg's start: λ0's optimum, or the predictor's move from it
    assert np.linalg.norm(p3 - d[2]) < np.linalg.norm(p3 - d[0])
    assert not np.allclose(d[2], d[0])
    # each continuation point starts from its neighbour's curvature, λ0's from SLSQP's identity
    assert seen[0][2] is None and all(s[2] is not None for s in seen[1:5])
    assert seen[3][2] is seen[1][2]  # the second leg starts from λ0's curvature too


def test_neighbour_pass_replaces_a_point_its_neighbour_beats(coarse_s1):
    """A point whose L_λ is above its neighbour's optimum evaluated at its λ (here: its recorded
    L raised by hand, as a worse local optimum would have it) is optimised again from that
    neighbour and replaced; points already at least as good as their neighbours stay."""
    model = model_of(coarse_s1 / "brace.h5")
    rf = ReducedObjective(model)
    b = model.brace
    lam0 = rf.objective.lam
    lams = lambda_grid(lam0, [2.0, 0.5], 3)
    opt = dict(pipeline_defaults()["optimizer"], epigraph_rtol=1e-3)
    rows = lambda_front(rf, b["design_initial"], b["design_bounds"], lams, opt, start=1)
    assert np.all(np.diff([r["metrics"]["total_force_N"] for r in rows]) > 0)
    assert neighbour_pass(rf, b["design_bounds"], lams, rows, opt, skip=1) == 0  # nothing to improve
    true_L, steps = rows[0]["objective"], rows[0]["steps"]
    rows[0]["objective"] = true_L + 0.05  # a worse optimum than its neighbour's design gives at λ[0]
    rf.objective = Objective(model, lam=lams[0])
    rf.equilibrium.start_from(rows[1]["state"], rows[1]["design"])
    L_nb = rf(rows[1]["design"])
    assert L_nb < rows[0]["objective"]
    assert neighbour_pass(rf, b["design_bounds"], lams, rows, opt, skip=1) == 1
    assert rows[0]["objective"] <= L_nb and abs(rows[0]["objective"] - true_L) <= 2e-3 * true_L
    assert rows[0]["steps"] > steps and rows[0]["lam"] == lams[0]
