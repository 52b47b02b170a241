"""One design evaluation for an optimiser: L(p) and dL/dp (adjoint or finite differences),
warm or predicted starts, rejected trials (`DesignProblem`; drivers in design/optimization.py
and design/epigraph.py)."""
import dataclasses
import logging
from contextlib import contextmanager

import numpy as np

from brace_cli.errors import ConvergenceError

log = logging.getLogger("brace.optimize")


@contextmanager
def adjoint_tolerance(rf, options, method):
    """Within the block, the solves of `rf` at Newton tolerance `optimizer.adjoint_tolerance_N`
    when `method` is the adjoint (unchanged otherwise). The adjoint corrects L and the outputs
    it differentiates for the residual (mechanics/sensitivity.py: error O(residual²)), so its
    solves stop at a looser tolerance than `optimizer.tolerance_N`, which finite differences
    need: their differences of independent solves cannot be corrected."""
    eq, tol = rf.equilibrium, options.get("adjoint_tolerance_N") if method == "adjoint" else None
    saved = eq.settings
    if tol is not None:
        eq.settings = dataclasses.replace(saved, tolerance_N=float(tol))
    try:
        yield
    finally:
        eq.settings = saved


class TooManyRejected(ConvergenceError):
    """More trial designs without an equilibrium than `DesignProblem.max_rejected`."""


class DesignProblem:
    """L(p) and dL/dp for L-BFGS-B: `value_and_grad(p)`, cached for the last p.

    `rf`: the reduced objective (objective.ReducedObjective); `method` "adjoint" or "fd"."""

    def __init__(self, rf, method="adjoint", fd_eps=1e-4, fd_scheme="forward", fd_solve="fresh", predict=True):
        self.rf = rf
        self.eq = rf.equilibrium
        self.method = method
        self.eps, self.scheme, self.fd_solve = float(fd_eps), fd_scheme, fd_solve
        self.evaluations = 0
        self.cache = {}
        self.last = None
        self.rejected = 0       # trial designs whose equilibrium did not converge
        self.fd_retries = 0     # perturbed designs solved again from the base equilibrium
        self.fd_flipped = 0     # ... and those replaced by the other direction's difference
        self.max_rejected = 8
        self.L_max = -np.inf
        # adjoint only: each design starts from the first-order prediction x + (dx/dp)(p - p_x)
        # of the last equilibrium (P back-substitutions); finite differences treat the
        # simulation as the black box of Eq. 11 and start from the last equilibrium
        self.predict = bool(predict) and method == "adjoint"
        self.predictor = None
        self.predicted = 0      # evaluations started from the prediction

    def value_and_grad(self, p):
        p = np.asarray(p, float)
        key = p.tobytes()
        if key in self.cache:
            return self.cache[key]
        self.evaluations += 1
        log.debug("evaluation %d at p = %s", self.evaluations, np.array2string(p, precision=5))
        start = self.eq.state  # the previous evaluation's equilibrium
        try:
            L = self._solve(p)  # the reduced objective at p: solve (warm), end vertebrae, L
            state, ends = self.rf.point
            if self.method == "adjoint":  # L corrected for the solve's residual (adjoint_tolerance)
                L, g = self.rf.gradient(state, ends, corrected=True)
            else:
                g = self.fd_gradient(p, L, ends, state, start)
        except ConvergenceError as exc:
            return self._reject(p, exc)
        if self.predict:
            self.predictor = self.eq.predictor(state)
        metrics = self.rf.metrics(state)
        metrics["objective"] = L  # the L the optimiser sees (with the adjoint: corrected)
        self.last = (p.copy(), state, metrics, L, g)
        self.L_max = max(self.L_max, L)
        self.cache = {key: (L, g)}
        return L, g

    def _solve(self, p):
        """L at p, Newton from the predicted start when there is one (the better of the full
        prediction and the last equilibrium by residual); if that does not converge, from the
        last equilibrium with its continuations (`Equilibrium.solve`)."""
        if self.predictor is None:
            return self.rf(p)
        x, p_x, _ = self.predictor
        start, ev = self.eq.predicted_start(self.predictor, p, alphas=(1.0, 0.0))  # ev: start's, at p
        if start is x:  # ev is x's evaluation at p, usable when x is where the solve starts anyway
            return self.rf(p, evaluation=ev if x is self.eq.state else None)
        try:
            L = self.rf(p, start=start, continuation=False, evaluation=ev)
            self.predicted += 1
            return L
        except ConvergenceError as exc:
            log.info("no equilibrium from the predicted start (%s): from the last equilibrium", exc)
            self.eq.start_from(x, p_x)
            return self.rf(p)

    def _reject(self, p, exc):
        """A trial design without an equilibrium (e.g. a line-search step to a corner of the
        box that squeezes the trunk hard) is reported to L-BFGS-B as worse than every design
        seen, with the slope of the last good one, so its line search backtracks toward it."""
        self.rejected += 1
        if self.last is None:
            raise exc
        if self.rejected > self.max_rejected:
            raise TooManyRejected(str(exc))
        log.warning("no equilibrium at trial design %s (%s): step rejected",
                    np.array2string(p, precision=4), exc)
        self.eq.start_from(self.last[1], self.last[0])  # the next solve: from the last good equilibrium
        self.cache = {}
        return self.L_max + 1.0, self.last[4]

    def fd_gradient(self, p, L0, ends, base_state, start=None, value=None):
        """Eq. 11: one extra equilibrium per parameter (two for central differences). `value`:
        (state, ends) -> the differenced quantity, L by default (a vector: g is (P, its size)).

        fd_solve "fresh": every perturbed design is solved the way the optimiser solves a design,
        from the same start as the base evaluation (`start`, the previous evaluation's
        equilibrium), so each costs what a design evaluation costs (the paper's baseline).
        "warm": Newton starts from the base equilibrium and reuses its factorisation, about a
        fifth of a fresh solve: the cheapest finite differences this engine can do. A perturbed
        design without an equilibrium is solved again from the base equilibrium; if that fails
        too, the difference in the other direction replaces it (backward for forward
        differences; one-sided for central ones); if both fail, ConvergenceError."""
        base = self.eq.snapshot()  # design, state and its evaluation
        first = base_state if (start is None or self.fd_solve == "warm") else start

        def L_at(q):
            starts = [first] if first is base_state else [first, base_state]
            for k, s0 in enumerate(starts):
                self.eq.restore(base)
                try:
                    s, _ = self.eq.solve(q, state=s0)
                    return self.rf.value(s, ends) if value is None else value(s, ends)
                except ConvergenceError as exc:
                    log.warning("no equilibrium at perturbed design %s from the %s (%s)",
                                np.array2string(q, precision=6), "start" if k == 0 else "base equilibrium", exc)
                    self.fd_retries += k == 0 and len(starts) > 1
            return None

        L0 = np.asarray(L0, float)
        g = np.zeros((len(p), *L0.shape))
        for i in range(len(p)):
            e = np.zeros_like(p)
            e[i] = self.eps
            Lp = L_at(p + e)
            Lm = L_at(p - e) if (self.scheme == "central" or Lp is None) else None
            if Lp is not None and Lm is not None:
                g[i] = (Lp - Lm) / (2 * self.eps)
            elif Lp is not None:
                g[i] = (Lp - L0) / self.eps
            elif Lm is not None:
                self.fd_flipped += 1
                g[i] = (L0 - Lm) / self.eps
            else:
                self.eq.restore(base)
                raise ConvergenceError(f"finite differences: no equilibrium at p ± {self.eps:g} e_{i + 1}")
        self.eq.restore(base)  # back to the base equilibrium (what metrics and pressure read)
        return g
