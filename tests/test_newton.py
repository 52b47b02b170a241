"""newton.solve's line search on a small synthetic energy (no anatomy)."""
import numpy as np
import pytest
import scipy.sparse as sp

# CHOLMOD's analyze through newton, which caps CHOLMOD's threads before it loads (test_threads.py)
from brace_cli.mechanics.newton import SolverSettings, _pcg, analyze, solve
from brace_cli.mechanics.system import Evaluation


class Separable:
    """W(x) = Σ f(x_i), f(x) = sqrt(1 + x²) − 1: Newton's full step maps x to −x³, so from
    |x| > 1 it overshoots and W rises. `accepted`: the states Newton stepped from (a Hessian
    was built there: the start and every accepted step but the converged one); `trials`:
    every state evaluated."""

    def __init__(self):
        self.factorizer, self.accepted, self.trials = None, [], []

    def evaluate(self, x, gradient=True, prev=None, **_):
        self.trials.append(float(x[0]))
        out = Evaluation(x, None, float(np.sum(np.sqrt(1 + x * x) - 1)), {}, {})
        if gradient:
            out.grad = x / np.sqrt(1 + x * x)
        return out

    def hessian(self, ev, project=True):
        self.accepted.append(float(ev.state[0]))
        return sp.csc_matrix(sp.diags((1 + ev.state ** 2) ** -1.5))

    def apply(self, x, dx):
        return x + dx


def energy(x):
    return float(np.sqrt(1 + x * x) - 1)


SETTINGS = dict(tolerance_N=1e-10, reuse_factor_below_N=0.0)


def test_relaxed_step_that_does_not_pay_off_is_undone():
    """From 1.5 the full step (to −3.375) raises W and is taken on probation; the next step
    (backtracked to 1.85…) stays above the checkpoint's Armijo bound, so Newton goes back to
    1.5 and halves there (to −0.9375)."""
    sysm = Separable()
    x, info = solve(sysm, np.array([1.5]), SolverSettings(**SETTINGS))
    assert info.converged and abs(x[0]) < 1e-9
    a = sysm.accepted
    assert a[:3] == pytest.approx([1.5, -3.375, -0.9375]), a
    assert any(t > 1.5 and energy(t) > energy(1.5) for t in sysm.trials)   # the follow-up, rejected


def test_relaxed_step_that_pays_off_is_kept():
    """From 2 the full step (to −8) raises W; the next step's own search reaches 0.125, below
    the bound: kept. From 0.9 the full step lowers W anyway (ordinary Newton)."""
    sysm = Separable()
    x, info = solve(sysm, np.array([2.0]), SolverSettings(**SETTINGS))
    assert info.converged and abs(x[0]) < 1e-9 and sysm.accepted[:3] == [2.0, -8.0, 0.125]
    sysm = Separable()
    x, info = solve(sysm, np.array([0.9]), SolverSettings(**SETTINGS))
    assert info.converged and abs(x[0]) < 1e-9 and sysm.accepted[:2] == pytest.approx([0.9, -0.729])


def test_relaxed_step_must_land_where_the_hessian_is_exact():
    """From 2 the full step lands at −8, residual 0.992: with the exact Hessian used below
    1 N it goes on probation (above); below 0.95 N it would land outside that region, so it is
    backtracked like any step that raises W: halved to −3 (W still above W(2)), then to −0.5."""
    sysm = Separable()
    x, info = solve(sysm, np.array([2.0]), SolverSettings(**SETTINGS, exact_below_N=0.95))
    assert info.converged and abs(x[0]) < 1e-9
    assert sysm.accepted[:2] == pytest.approx([2.0, -0.5]), sysm.accepted
    assert -8.0 in sysm.trials and -3.0 in sysm.trials


@pytest.mark.parametrize("case", ["disabled"])
def test_monotone_when_disabled(case):
    """With watchdog=False every accepted step lowers W."""
    sysm = Separable()
    x, info = solve(sysm, np.array([2.0]), SolverSettings(**SETTINGS, watchdog=case != "disabled"))
    assert info.converged and abs(x[0]) < 1e-9
    E = [energy(v) for v in sysm.accepted]
    assert all(b < a for a, b in zip(E[:-1], E[1:]) if a > 0), sysm.accepted


def test_pcg_gives_up_early_when_it_cannot_converge():
    """A preconditioner far from A (the identity for a spread spectrum) is abandoned after a
    few iterations; a close one (A's own factor, slightly perturbed A) converges."""
    rng = np.random.default_rng(0)
    n = 400
    A = sp.csc_matrix(sp.diags(np.geomspace(1.0, 1e4, n)))
    b = rng.normal(size=n)
    x, k = _pcg(A, b, lambda r: r.copy(), 1e-9, 8)
    assert x is None and k <= 3
    F = analyze(A, mode="supernodal").cholesky(A)
    A2 = sp.csc_matrix(sp.diags(np.geomspace(1.0, 1e4, n) * (1 + 0.05 * rng.random(n))))
    x, k = _pcg(A2, b, F, 1e-9, 8)
    assert x is not None and np.linalg.norm(A2 @ x - b) <= 1e-9 * np.linalg.norm(b)
