"""DesignProblem: a trial design without an equilibrium is a rejected step, not an abort."""
import numpy as np
import pytest

from brace_cli.errors import ConvergenceError
from brace_cli.optimization import DesignProblem


class FakeEvaluator:
    """L = |p|², no equilibrium for p[0] > 1; counts solves."""

    def __init__(self):
        self.model = type("M", (), {"contact": None})()
        self.solves = 0

    def equilibrium(self, p, state=None):
        self.solves += 1
        if p[0] > 1:
            raise ConvergenceError("no equilibrium")
        return np.array(p, float), None

    def predictor(self, state):
        return None

    def metrics(self, state):
        return {"_ends": (0, 1)}

    def gradient(self, state, ends):
        return float(state @ state), 2 * state


def test_rejected_trial_backtracks_and_forces_a_resolve():
    ev = FakeEvaluator()
    prob = DesignProblem(ev)
    L0, g0 = prob.value_and_grad(np.array([0.5, 0.0]))
    L, g = prob.value_and_grad(np.array([2.0, 0.0]))
    assert L > L0 and np.array_equal(g, g0)   # worse than every design seen, last good slope
    assert prob.rejected == 1
    n = ev.solves
    assert prob.value_and_grad(np.array([0.5, 0.0]))[0] == L0
    assert ev.solves == n + 1  # the failed solve moved the model: the good design is solved again


def test_rejections_are_capped():
    ev = FakeEvaluator()
    prob = DesignProblem(ev)
    prob.value_and_grad(np.array([0.5, 0.0]))
    for k in range(prob.max_rejected):
        prob.value_and_grad(np.array([2.0 + k, 0.0]))
    with pytest.raises(ConvergenceError):
        prob.value_and_grad(np.array([99.0, 0.0]))


def test_first_design_without_equilibrium_is_an_error():
    with pytest.raises(ConvergenceError):
        DesignProblem(FakeEvaluator()).value_and_grad(np.array([2.0, 0.0]))
