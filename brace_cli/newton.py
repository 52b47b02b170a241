"""Newton's method with backtracking line search on the total energy (Nocedal & Wright 3.1).

The Hessian has a fixed sparsity pattern, so CHOLMOD's symbolic analysis is done once per
System and every iteration is only a numeric refactorisation. Far from equilibrium the
element Hessians are projected to PSD (a descent direction is guaranteed); once the residual
is below `exact_below_N` the exact Hessian is used, for quadratic convergence. Steps that
produce an undefined energy (an inverted element) are rejected by the line search.
"""
import logging
import time
from dataclasses import dataclass, field

import numpy as np
from sksparse.cholmod import CholmodNotPositiveDefiniteError, analyze

from .errors import ConvergenceError

log = logging.getLogger("brace.newton")


@dataclass
class SolverSettings:
    tolerance_N: float = 1e-3
    max_iterations: int = 60
    max_halvings: int = 30
    exact_below_N: float = 1.0
    armijo: float = 1e-4

    @classmethod
    def from_config(cls, cfg):
        return cls(tolerance_N=float(cfg["tolerance_N"]), max_iterations=int(cfg["max_iterations"]),
                   max_halvings=int(cfg["line_search_max_halvings"]),
                   exact_below_N=float(cfg["exact_hessian_below_N"]))


@dataclass
class SolveInfo:
    iterations: int = 0
    residual_N: float = np.inf
    energy_J: float = np.nan
    converged: bool = False
    residuals: list = field(default_factory=list)
    t_assembly: float = 0.0
    t_factor: float = 0.0
    t_solve: float = 0.0
    t_total: float = 0.0
    factorizations: int = 0


class Factorizer:
    """CHOLMOD with one symbolic analysis per pattern, numeric refactorisation per call."""

    def __init__(self):
        self.symbolic = None

    def factor(self, A):
        if self.symbolic is None:
            self.symbolic = analyze(A, mode="supernodal")
        self.symbolic.cholesky_inplace(A)
        return self.symbolic


def solve(system, state, settings=None, factorizer=None, label="equilibrium", refresh=None):
    """Static equilibrium from `state`. Returns (state, SolveInfo); raises ConvergenceError.

    `refresh(state, residual)`, if given, runs before each iteration and returns True when it
    changed the energy (e.g. new contact assignments): the state is then re-evaluated.
    """
    s = settings or SolverSettings()
    fac = factorizer or getattr(system, "factorizer", None) or Factorizer()
    system.factorizer = fac
    info = SolveInfo()
    t_start = time.perf_counter()
    ev = system.evaluate(state, gradient=True)
    if not np.isfinite(ev["energy"]):
        raise ConvergenceError(f"{label}: the starting state has an undefined energy (inverted element)")
    for it in range(s.max_iterations + 1):
        if refresh is not None and it > 0 and refresh(state, info.residual_N):
            ev = system.evaluate(state, gradient=True)
        g = ev["grad"]
        r = float(np.max(np.abs(g))) if g.size else 0.0
        info.residuals.append(r)
        info.residual_N, info.energy_J, info.iterations = r, ev["energy"], it
        if r <= s.tolerance_N:
            info.converged = True
            break
        if it == s.max_iterations:
            break
        t0 = time.perf_counter()
        exact = r < s.exact_below_N
        H = system.evaluate(state, gradient=True, hessian=True, project=not exact)["hessian"]
        t1 = time.perf_counter()
        try:
            F = fac.factor(H)
        except CholmodNotPositiveDefiniteError:
            if not exact:
                raise ConvergenceError(f"{label}: projected Hessian not positive definite "
                                       "(a DoF is unconstrained?)") from None
            H = system.evaluate(state, gradient=True, hessian=True, project=True)["hessian"]
            F = fac.factor(H)
            exact = False
        info.factorizations += 1
        t2 = time.perf_counter()
        dx = -F(g)
        t3 = time.perf_counter()
        slope = float(g @ dx)
        if slope >= 0 and exact:  # exact Hessian gave no descent: fall back to projection
            H = system.evaluate(state, gradient=True, hessian=True, project=True)["hessian"]
            dx = -fac.factor(H)(g)
            slope = float(g @ dx)
        alpha, E0 = 1.0, ev["energy"]
        for _ in range(s.max_halvings):
            trial = system.apply(state, alpha * dx)
            ev_t = system.evaluate(trial, gradient=True)
            Et = ev_t["energy"]
            if np.isfinite(Et):
                if Et <= E0 + s.armijo * alpha * slope:
                    break
                # near equilibrium energy differences drown in round-off: accept a step that
                # reduces the residual while the energy is unchanged to machine precision
                if abs(Et - E0) <= 1e-12 * max(abs(E0), 1.0) and np.max(np.abs(ev_t["grad"])) < r:
                    break
            alpha *= 0.5
        else:
            raise ConvergenceError(f"{label}: line search failed at iteration {it} "
                                   f"(residual {r:.3g} N)")
        state, ev = trial, ev_t
        t4 = time.perf_counter()
        info.t_assembly += t1 - t0
        info.t_factor += t2 - t1
        info.t_solve += t3 - t2
        log.debug("newton %s it %2d  E=%.9g J  |f|=%.3e N  step=%.3g  %s  "
                  "assembly %.3fs factor %.3fs solve %.3fs line search %.3fs",
                  label, it, E0, r, alpha, "exact" if exact else "psd", t1 - t0, t2 - t1, t3 - t2, t4 - t3)
    info.t_total = time.perf_counter() - t_start
    if len(info.residuals) > 2:
        ratios = [b / a for a, b in zip(info.residuals[:-1], info.residuals[1:]) if a > 0]
        log.debug("newton %s residual ratios: %s", label, " ".join(f"{q:.2e}" for q in ratios))
    if not info.converged:
        raise ConvergenceError(f"{label}: Newton did not converge in {info.iterations} iterations "
                               f"(residual {info.residual_N:.3g} N > tolerance {s.tolerance_N:g} N)")
    return state, info
