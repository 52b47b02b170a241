"""DesignProblem and optimize: a trial or perturbed design without an equilibrium is a rejected step
or a retried / one-sided difference, never an abort; warm starts; the convergence reason."""
import csv

import numpy as np
import pytest
from conftest import brace

from brace_cli.design.objective import ReducedObjective
from brace_cli.design.optimization import REASONS, DesignProblem, TooManyRejected, optimize
from brace_cli.errors import ConvergenceError
from brace_cli.mechanics.newton import SolverSettings
from brace_cli.stages.engine import model_of


class FakeEquilibrium:
    """The equilibrium of L = |p|² is p itself; none for p[0] > 1 (or at the designs of `fail`,
    from the starts of `fail`); counts solves and records their starts."""

    def __init__(self):
        self.solves = 0
        self.state = None
        self.fail = {}      # design bytes -> starts (None: every start) from which it fails
        self.starts = []
        self.p = None
        self.strict_start = False  # fail unless started from the last equilibrium
        self.settings = SolverSettings()

    def solve(self, p=None, state=None):
        p = self.p if p is None else np.asarray(p, float)
        self.p = p
        state = self.state if state is None else state
        self.solves += 1
        self.starts.append(None if state is None else np.array(state))
        bad = self.fail.get(p.tobytes(), ())
        moved = self.strict_start and state is not None and self.state is not None and state is not self.state
        if p[0] > 1 or bad is None or moved or any(state is not None and np.array_equal(state, b) for b in bad):
            raise ConvergenceError("no equilibrium")
        self.state = np.array(p, float)
        return self.state, None

    def snapshot(self):
        return self.p, self.state

    def predictor(self, state):
        return None  # no dx/dp: every design starts from the last equilibrium

    def start_from(self, state, design):
        self.state = state

    def restore(self, snap):
        self.p, self.state = snap


class FakeReducedObjective:
    """L = |p|² (the equilibrium state is p)."""

    def __init__(self):
        self.equilibrium = FakeEquilibrium()
        self.point = None

    def __call__(self, p, start=None):
        state, _ = self.equilibrium.solve(p, state=start)
        self.point = (state, (0, 1))
        return float(state @ state)

    def value(self, state, ends=None):
        return float(state @ state)

    def derivative(self):
        return 2 * self.point[0]

    def gradient(self, state, ends=None, corrected=False):
        return float(state @ state), 2 * state  # an exact equilibrium: nothing to correct

    def metrics(self, state):
        return {"cobb_deg": 0.0, "total_force_N": 0.0}


def test_rejected_trial_backtracks_and_forces_a_resolve():
    rf = FakeReducedObjective()
    ev = rf.equilibrium
    prob = DesignProblem(rf)
    L0, g0 = prob.value_and_grad(np.array([0.5, 0.0]))
    L, g = prob.value_and_grad(np.array([2.0, 0.0]))
    assert L > L0 and np.array_equal(g, g0)   # worse than every design seen, last good slope
    assert prob.rejected == 1
    n = ev.solves
    assert prob.value_and_grad(np.array([0.5, 0.0]))[0] == L0
    assert ev.solves == n + 1  # the failed solve moved the model: the good design is solved again
    assert np.array_equal(ev.starts[-1], [0.5, 0.0])  # ... warm, from its own last equilibrium


def test_rejections_are_capped():
    prob = DesignProblem(FakeReducedObjective())
    prob.value_and_grad(np.array([0.5, 0.0]))
    for k in range(prob.max_rejected):
        prob.value_and_grad(np.array([2.0 + k, 0.0]))
    with pytest.raises(ConvergenceError):
        prob.value_and_grad(np.array([99.0, 0.0]))
    with pytest.raises(TooManyRejected):
        prob.value_and_grad(np.array([98.0, 0.0]))


def test_first_design_without_equilibrium_is_an_error():
    with pytest.raises(ConvergenceError):
        DesignProblem(FakeReducedObjective()).value_and_grad(np.array([2.0, 0.0]))


def test_warm_start_from_the_previous_evaluation():
    """Every design is solved from the equilibrium of the evaluation before it (no anchor)."""
    rf = FakeReducedObjective()
    prob = DesignProblem(rf)
    for p in ([0.5, 0.0], [0.3, 0.1], [0.2, -0.1]):
        prob.value_and_grad(np.array(p))
    assert rf.equilibrium.starts[0] is None
    assert np.array_equal(rf.equilibrium.starts[1], [0.5, 0.0])
    assert np.array_equal(rf.equilibrium.starts[2], [0.3, 0.1])


def _fd_problem(fail):
    """A DesignProblem with forward FD (ε = 1e-3) on L = |p|²; `fail`: {perturbed design: starts
    it fails from (None: all)}, the base design p = (0.5, 0.2) solved after (0.4, 0.1)."""
    rf = FakeReducedObjective()
    prob = DesignProblem(rf, "fd", fd_eps=1e-3)
    prob.value_and_grad(np.array([0.4, 0.1]))
    rf.equilibrium.fail = {np.array(k, float).tobytes(): v for k, v in fail.items()}
    return rf, prob


def test_perturbed_design_without_equilibrium_is_retried_from_the_base():
    """A perturbed design that fails from the evaluation's start (fresh FD) is solved again from the
    base equilibrium: the forward difference is unchanged."""
    rf, prob = _fd_problem({(0.501, 0.2): [np.array([0.4, 0.1])]})
    L, g = prob.value_and_grad(np.array([0.5, 0.2]))
    assert prob.fd_retries == 1 and prob.fd_flipped == 0 and prob.rejected == 0
    np.testing.assert_allclose(g, [2 * 0.5 + 1e-3, 2 * 0.2 + 1e-3], rtol=1e-9)


def test_perturbed_design_without_any_equilibrium_takes_the_other_side():
    """If it fails from the base equilibrium too, the backward difference replaces it."""
    rf, prob = _fd_problem({(0.501, 0.2): None})
    L, g = prob.value_and_grad(np.array([0.5, 0.2]))
    assert prob.fd_flipped == 1 and prob.rejected == 0
    np.testing.assert_allclose(g, [2 * 0.5 - 1e-3, 2 * 0.2 + 1e-3], rtol=1e-9)
    assert np.array_equal(rf.equilibrium.state, [0.5, 0.2])  # back at the base equilibrium


def test_no_difference_at_all_rejects_the_design():
    rf, prob = _fd_problem({(0.501, 0.2): None, (0.499, 0.2): None})
    L, g = prob.value_and_grad(np.array([0.5, 0.2]))
    assert prob.rejected == 1 and L > 0.4 ** 2 + 0.1 ** 2


def test_optimisation_continues_past_failed_perturbed_solves():
    """L-BFGS-B with fresh FD gradients on L = |p|² in a box, where every solve that does not
    start from the last equilibrium fails (so every perturbed design fails from the evaluation's
    start): each is retried from the base equilibrium, and the run ends at the minimum, on the
    gradient criterion."""
    rf = FakeReducedObjective()
    rf.equilibrium.strict_start = True
    res = optimize(rf, np.array([0.6, 0.3]), np.array([[-1.0, 1.0], [-1.0, 1.0]]), "fd",
                   {"max_iterations": 50, "max_evaluations": 100, "gtol": 1e-6, "ftol": 1e-12}, fd_eps=1e-7)
    assert res["reason"] in REASONS and res["reason"] == "gradient" and res["converged"]
    assert res["fd_retries"] >= 2 * (res["evaluations"] - 1) and res["rejected"] == 0 and res["fd_flipped"] == 0
    np.testing.assert_allclose(res["p"], 0.0, atol=1e-5)


@pytest.fixture(scope="module")
def coarse_problem(coarse_s1):
    model = model_of(coarse_s1 / "brace.h5")
    rf = ReducedObjective(model)
    rf.equilibrium.settings.tolerance_N = 1e-6  # well below the force change of a 1e-5 step
    return rf


@pytest.mark.parametrize("fd_solve", ["fresh", "warm"])
def test_fd_gradient_matches_adjoint_and_restores_the_base(coarse_problem, fd_solve):
    """Both FD baselines (Eq. 11, forward) approximate the adjoint gradient at the first design
    of an optimisation, cost one equilibrium per parameter, and leave the evaluator at the base
    equilibrium (design, state, the pressure that is written)."""
    rf = coarse_problem
    ev = rf.equilibrium
    p = np.asarray(rf.model.brace["design_initial"], float)
    adj = DesignProblem(rf, "adjoint")
    L_a, g_a = adj.value_and_grad(p)
    prob = DesignProblem(rf, "fd", fd_eps=1e-5, fd_solve=fd_solve)
    n0 = ev.solves
    L_f, g_f = prob.value_and_grad(p)
    assert ev.solves - n0 == 1 + len(p)
    assert abs(L_f - L_a) <= 1e-6 * abs(L_a)
    err = np.linalg.norm(g_f - g_a) / np.linalg.norm(g_a)
    assert err <= 2e-3, (err, g_f, g_a)
    assert np.array_equal(ev.model.brace_map.p, p)
    assert ev.state is prob.last[1]  # the base's own equilibrium
    pressure = rf.contact_record()["pressure_Pa"].copy()
    rf.metrics(prob.last[1])  # re-evaluates the base equilibrium
    assert np.array_equal(rf.contact_record()["pressure_Pa"], pressure)


def test_failed_optimisation_is_recorded_and_reported(coarse_pipeline_cli, tmp_path):
    """`--record-failure`: an optimisation without an equilibrium writes OPT.failed instead of
    OPT (exit 0); a stage reading it propagates the record; `report` lists the subject as failed
    (a blank row in Table 2, failed.csv) beside a good one; `export --skip-failed` writes nothing;
    a later successful run removes the record."""
    d = tmp_path / "S9"
    d.mkdir()
    opt = d / "opt.h5"
    opt.write_bytes(b"stale")  # an earlier run's result must not survive a failure
    brace("-q", "optimize", coarse_pipeline_cli / "sim.h5", "-o", opt, "--record-failure",
          "--set", "solver.max_iterations=1")
    rec = d / "opt.h5.failed"
    assert not opt.exists() and rec.exists()
    text = rec.read_text()
    assert "Newton did not converge" in text and "stage: optimize" in text and "exit_code: 5" in text
    # a stage whose input failed records the failure too
    brace("-q", "optimize", opt, "-o", d / "opt2.h5", "--record-failure")
    assert "optimize failed: " in (d / "opt2.h5.failed").read_text()
    brace("-q", "export", opt, "--stl", tmp_path / "b.stl", "--skip-failed")
    assert not (tmp_path / "b.stl").exists()
    rec.write_text(text.replace("id: S1", "id: S9"))  # another subject beside the good S1
    out = tmp_path / "results"
    brace("-q", "report", coarse_pipeline_cli / "opt.h5", opt, "-o", out, "--no-figures")
    rows = list(csv.reader(open(out / "cobb.csv")))
    failed_row = next(r for r in rows if r[0] != "avg" and r[2] == "")
    assert failed_row[1] != "" and all(v == "" for v in failed_row[2:])
    failed = list(csv.reader(open(out / "failed.csv")))
    assert failed[0] == ["subject", "optimisation", "file", "reason"] and len(failed) == 3  # header, row, avg
    assert "Newton did not converge" in failed[1][3]
    brace("-q", "optimize", coarse_pipeline_cli / "sim.h5", "-o", opt, "--record-failure",
          "--set", "optimizer.max_iterations=1")
    assert opt.exists() and not rec.exists()


def test_predicted_start_gives_the_same_equilibrium_in_fewer_iterations(coarse_problem):
    """The adjoint optimiser starts a design from x + (dx/dp)(p − p_x): the same equilibrium as
    from the last one (to the solver's tolerance: one smooth energy, no per-point state), the
    prediction's residual below the last equilibrium's, and fewer Newton iterations; finite
    differences never predict (Eq. 11 treats the simulation as a black box)."""
    rf = coarse_problem
    ev, sysm = rf.equilibrium, rf.model.system
    p0 = np.asarray(rf.model.brace["design_initial"], float)
    lo, hi = np.asarray(rf.model.brace["design_bounds"], float).T
    p1 = np.clip(p0 + 0.15 * (hi - lo) * np.linspace(-1, 1, len(p0)), lo, hi)
    fd = DesignProblem(rf, "fd", fd_eps=1e-5, predict=True)
    fd.value_and_grad(p0)
    fd.value_and_grad(p1)
    assert not fd.predict and fd.predictor is None and fd.predicted == 0
    runs = {}
    for predict in (False, True):
        ev.state, ev._design = rf.model.rest_state(), None
        prob = DesignProblem(rf, "adjoint", predict=predict)
        prob.value_and_grad(p0)
        n0 = ev.newton_iterations
        L1, g1 = prob.value_and_grad(p1)
        runs[predict] = (ev.newton_iterations - n0, prob.last[1], L1, g1, prob.predicted)
        if predict:  # from p1's equilibrium back to p0: the prediction is nearer than the start
            x1 = prob.last[1]
            start, e_start = ev.predicted_start(prob.predictor, p0, alphas=(1.0,))
            r_pred = np.max(np.abs(sysm.evaluate(start, gradient=True).grad))
            assert np.array_equal(e_start.grad, sysm.evaluate(start, gradient=True).grad)
            r_last = np.max(np.abs(sysm.evaluate(x1, gradient=True).grad))
            assert r_pred < 0.2 * r_last, (r_pred, r_last)
    (n_plain, x_plain, L_plain, g_plain, k0), (n_pred, x_pred, L_pred, g_pred, k1) = runs[False], runs[True]
    assert k0 == 0 and k1 == 1
    assert n_pred < n_plain, (n_pred, n_plain)
    assert np.max(np.abs(x_pred.x - x_plain.x)) <= 1e-6
    assert abs(L_pred - L_plain) <= 1e-8 * abs(L_plain)
    assert np.linalg.norm(g_pred - g_plain) <= 1e-5 * np.linalg.norm(g_plain)


def test_failed_prediction_falls_back_to_the_last_equilibrium(coarse_problem):
    """Newton failing from the predicted start (made to fail here): the design is solved again
    from the last equilibrium, with the same L and gradient as without predicting, the
    evaluation is not counted as predicted, and the equilibrium knows the design of its state."""
    rf = coarse_problem
    ev = rf.equilibrium
    p0 = np.asarray(rf.model.brace["design_initial"], float)
    lo, hi = np.asarray(rf.model.brace["design_bounds"], float).T
    p1 = np.clip(p0 + 0.1 * (hi - lo), lo, hi)
    runs, failed = {}, []
    for predict in (False, True):
        ev.state, ev._design = rf.model.rest_state(), None
        prob = DesignProblem(rf, "adjoint", predict=predict)
        prob.value_and_grad(p0)
        x = prob.last[1]
        run = ev._run

        def failing(state, label="equilibrium", **kw):  # Newton from anywhere but x fails
            if state is not x and not failed:
                failed.append(label)
                raise ConvergenceError("made to fail")
            return run(state, label, **kw)
        ev._run = failing
        try:
            runs[predict] = prob.value_and_grad(p1), prob.predicted
        finally:
            del ev._run
        assert np.array_equal(ev._design, p1)
        if not predict:
            assert failed == []  # without a prediction every solve starts from x
    assert failed == ["equilibrium"]  # the predicted start was tried, and failed
    (L0, g0), k0 = runs[False]
    (L1, g1), k1 = runs[True]
    assert k0 == 0 and k1 == 0
    assert abs(L1 - L0) <= 1e-8 * abs(L0)
    assert np.linalg.norm(g1 - g0) <= 1e-5 * np.linalg.norm(g0)
