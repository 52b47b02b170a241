"""Bounded L-BFGS over the brace design (scipy L-BFGS-B), adjoint or finite-difference gradients.

One equilibrium solve per objective evaluation, warm-started from the last equilibrium. The
end vertebrae of the Cobb angle are re-chosen at every evaluation and held fixed within it.
"""
import logging
import time

import numpy as np
from scipy.optimize import minimize

log = logging.getLogger("brace.optimize")

HISTORY_COLUMNS = ("objective", "cobb_deg", "force_N", "gradient_norm", "seconds", "evaluations")


class DesignProblem:
    def __init__(self, evaluator, method="adjoint", fd_eps=1e-4, fd_scheme="forward", progress=None):
        self.ev = evaluator
        self.method = method
        self.eps, self.scheme = float(fd_eps), fd_scheme
        self.progress = progress
        self.evaluations = 0
        self.cache = {}
        self.last = None

    def _solve(self, p):
        state, info = self.ev.equilibrium(p)
        return state

    def value_and_grad(self, p):
        p = np.asarray(p, float)
        key = p.tobytes()
        if key in self.cache:
            return self.cache[key]
        self.evaluations += 1
        state = self._solve(p)
        base_state = state
        metrics = self.ev.metrics(state)
        ends = metrics["_ends"]
        if self.method == "adjoint":
            L, g = self.ev.gradient(state, ends)
        else:
            L, _ = self.ev.objective(state, ends)
            g = self.fd_gradient(p, L, ends, base_state)
        self.last = (p.copy(), state, metrics, L, g)
        self.cache = {key: (L, g)}
        return L, g

    def fd_gradient(self, p, L0, ends, base_state):
        """Eq. 11: one extra equilibrium per parameter (two for central differences)."""
        g = np.zeros_like(p)
        for i in range(len(p)):
            e = np.zeros_like(p)
            e[i] = self.eps
            sp_, _ = self.ev.equilibrium(p + e, state=base_state)
            Lp, _ = self.ev.objective(sp_, ends)
            if self.scheme == "central":
                sm, _ = self.ev.equilibrium(p - e, state=base_state)
                Lm, _ = self.ev.objective(sm, ends)
                g[i] = (Lp - Lm) / (2 * self.eps)
            else:
                g[i] = (Lp - L0) / self.eps
        self.ev.model.set_design(p)
        self.ev.state = base_state
        return g


def optimize(evaluator, p0, bounds, method="adjoint", options=None, fd_eps=1e-4, fd_scheme="forward",
             on_step=None):
    """Returns dict with p, history rows, message, converged, counts."""
    opt = options or {}
    prob = DesignProblem(evaluator, method, fd_eps, fd_scheme)
    history = []
    t0 = time.perf_counter()

    def record(p):
        L, g = prob.value_and_grad(p)
        _, state, m, _, _ = prob.last
        row = (L, m["cobb_deg"], m["total_force_N"], float(np.linalg.norm(g)),
               time.perf_counter() - t0, prob.evaluations)
        history.append(row)
        if on_step:
            on_step(len(history) - 1, row)

    record(np.asarray(p0, float))
    res = minimize(prob.value_and_grad, np.asarray(p0, float), jac=True, method="L-BFGS-B",
                   bounds=[tuple(b) for b in bounds], callback=lambda xk: record(xk),
                   options={"maxiter": int(opt.get("max_iterations", 40)),
                            "maxfun": int(opt.get("max_evaluations", 80)),
                            "gtol": float(opt.get("gtol", 1e-5)), "ftol": float(opt.get("ftol", 1e-7))})
    # final equilibrium at the optimum (warm)
    L, g = prob.value_and_grad(res.x)
    return {"p": res.x, "history": np.array(history), "message": str(res.message),
            "converged": bool(res.success), "steps": int(res.nit), "evaluations": prob.evaluations,
            "wall_s": time.perf_counter() - t0, "last": prob.last, "solves": evaluator.solves}
