"""Bounded L-BFGS over the brace design (scipy L-BFGS-B) of a reduced objective (design/objective.py),
adjoint or finite-difference gradients.

L(p) is a smooth function of p (docs/contact.md), so every design is solved warm, from the
equilibrium of the previous evaluation, and the run ends on the projected gradient (or ftol,
or a cap): `optimize` reports why (`reason`). The end vertebrae of the Cobb angle are re-chosen
at every evaluation and held fixed within it. A design without an equilibrium never aborts the
run: a line-search trial is rejected (reported as worse than every design seen), a perturbed
design of the finite differences is retried from the base equilibrium and otherwise replaced
by the difference in the other direction.
"""
import logging
import time

import numpy as np
from scipy.optimize import minimize

from brace_cli.errors import ConvergenceError
from brace_cli.io.config import pipeline_defaults

log = logging.getLogger("brace.optimize")

HISTORY_COLUMNS = ("objective", "cobb_deg", "force_N", "gradient_norm", "seconds", "evaluations",
                   "projected_gradient")
#: Why an optimisation ended (`/optimization@reason`).
REASONS = ("gradient", "ftol", "max_iterations", "max_evaluations", "line_search", "rejected",
           "kkt")  # kkt: SLSQP's criterion, in the epigraph form (design/epigraph.py)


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
            g = self.rf.derivative() if self.method == "adjoint" else self.fd_gradient(p, L, ends, state, start)
        except ConvergenceError as exc:
            return self._reject(p, exc)
        if self.predict:
            self.predictor = self.eq.predictor(state)
        metrics = self.rf.metrics(state)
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


def _reason(res):
    """`REASONS` entry of an L-BFGS-B result."""
    msg = str(res.message)
    for text, reason in (("PROJECTED GRADIENT", "gradient"), ("REDUCTION OF F", "ftol"),
                         ("ITERATIONS REACHED", "max_iterations"), ("EVALUATIONS EXCEEDS", "max_evaluations")):
        if text in msg:
            return reason
    return "line_search"


def optimize(rf, p0, bounds, method="adjoint", options=None, fd_eps=1e-4, fd_scheme="forward",
             fd_solve="fresh", on_step=None):
    """Minimise the reduced objective `rf` over the box `bounds` from p0. Returns a dict: p,
    history rows (HISTORY_COLUMNS), message, reason (REASONS), converged (the gradient or ftol
    criterion), steps, evaluations, wall_s, last (p, state, metrics, L, gradient of the last
    evaluation), solves, rejected, fd_retries, fd_flipped; scale (σ of the scaled variables) and
    hess_inv (L-BFGS-B's inverse Hessian in them, a LinearOperator; None if it stopped early)."""
    opt = options if options is not None else pipeline_defaults()["optimizer"]
    if opt.get("cobb", "fixed_ends") == "epigraph":
        from brace_cli.design.epigraph import optimize_epigraph
        return optimize_epigraph(rf, p0, bounds, method, opt, fd_eps, fd_scheme, fd_solve, on_step)
    prob = DesignProblem(rf, method, fd_eps, fd_scheme, fd_solve, predict=opt.get("predict", True))
    history = []
    t0 = time.perf_counter()

    # L-BFGS-B works on u = (p - p0) / scale, one tenth of each bound's width, so that its first
    # step (unit length along -g) moves ~10% of the box rather than to a corner, and the scale
    # (dimensionless) and shift (metres) parameters are comparable.
    p0 = np.asarray(p0, float)
    bounds = np.asarray(bounds, float)
    scale = 0.1 * (bounds[:, 1] - bounds[:, 0])
    to_p = lambda u: p0 + scale * np.asarray(u, float)  # noqa: E731
    best = {"u": np.zeros_like(p0)}
    ulo, uhi = (bounds[:, 0] - p0) / scale, (bounds[:, 1] - p0) / scale

    def projected(u, gu):
        """L-BFGS-B's criterion: max |P(u − g) − u| in the scaled variables (P onto the box)."""
        return float(np.max(np.abs(np.clip(u - gu, ulo, uhi) - u)))

    def fun(u):
        L, g = prob.value_and_grad(to_p(u))
        return L, g * scale

    def record(u):
        best["u"] = np.array(u, float)
        L, g = prob.value_and_grad(to_p(u))
        _, state, m, _, _ = prob.last
        row = (L, m["cobb_deg"], m["total_force_N"], float(np.linalg.norm(g)),
               time.perf_counter() - t0, prob.evaluations, projected(best["u"], g * scale))
        history.append(row)
        if on_step:
            on_step(len(history) - 1, row)

    record(np.zeros_like(p0))
    ubounds = [tuple(b) for b in (bounds - p0[:, None]) / scale[:, None]]
    try:
        res = minimize(fun, np.zeros_like(p0), jac=True, method="L-BFGS-B", bounds=ubounds, callback=record,
                       options={"maxiter": int(opt["max_iterations"]), "maxfun": int(opt["max_evaluations"]),
                                "gtol": float(opt["gtol"]), "ftol": float(opt["ftol"])})
        u, message, reason, steps = res.x, str(res.message), _reason(res), int(res.nit)
        hess_inv = getattr(res, "hess_inv", None)
    except TooManyRejected as exc:  # stop at the last accepted step
        hess_inv = None
        u, reason, steps = best["u"], "rejected", len(history) - 1
        message = f"stopped: more than {prob.max_rejected} trial designs without an equilibrium (last: {exc})"
        log.warning("%s", message)
    # final equilibrium at the optimum (cached when it was the last evaluation)
    p = np.clip(to_p(u), bounds[:, 0], bounds[:, 1])
    prob.value_and_grad(p)
    return {"p": p, "history": np.array(history), "message": message, "reason": reason,
            "converged": reason in ("gradient", "ftol"), "steps": steps, "evaluations": prob.evaluations,
            "wall_s": time.perf_counter() - t0, "last": prob.last, "solves": rf.equilibrium.solves,
            "rejected": prob.rejected, "fd_retries": prob.fd_retries, "fd_flipped": prob.fd_flipped,
            "scale": scale, "hess_inv": hess_inv}
