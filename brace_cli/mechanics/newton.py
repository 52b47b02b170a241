"""Newton's method with backtracking line search on the total energy (Nocedal & Wright 3.1).

The Hessian has a fixed sparsity pattern, so CHOLMOD's symbolic analysis is done once per
System and every iteration is only a numeric refactorisation. Far from equilibrium the
element Hessians are projected to PSD (a descent direction is guaranteed); once the residual
is below `exact_below_N` the exact Hessian is used, for quadratic convergence. Steps that
produce an undefined energy (an inverted element) are rejected by the line search. A full step
may raise W once on probation (the watchdog, `SolverSettings.watchdog`): from rest under a large
load the full Newton step overshoots in W yet converges in fewer iterations than the halved one,
as long as it lands where the exact Hessian is used (a full step that presses a trunk deep into
its brace does not, and is backtracked).
"""
import logging
import os
import time
from dataclasses import dataclass, field

# CHOLMOD 3 (SuiteSparse 5, Debian 12) copies supernodes with a fixed 4-thread OpenMP team,
# whatever OMP_NUM_THREADS says; on a 2-core machine those threads spin and take the cores from
# OpenBLAS's dense kernels. Capping OpenMP before libgomp loads (with sksparse, just below) made a
# 50k-tet factorisation 0.41-0.46 s -> 0.25-0.29 s wall (docs/solver.md). A user's own setting wins.
os.environ.setdefault("OMP_THREAD_LIMIT", "1")

import numpy as np  # noqa: E402
from sksparse.cholmod import CholmodNotPositiveDefiniteError, analyze  # noqa: E402

from brace_cli.errors import ConvergenceError

log = logging.getLogger("brace.newton")


@dataclass
class SolverSettings:
    tolerance_N: float = 1e-3
    max_iterations: int = 60
    max_halvings: int = 30
    exact_below_N: float = 1.0
    armijo: float = 1e-4
    # below this residual (the contact assignments are frozen, steps are small) the Newton
    # system is first solved by CG preconditioned with the previous factorisation
    reuse_factor_below_N: float = 1.0
    inner_rtol: float = 1e-9
    inner_max_iterations: int = 8
    # watchdog (Chamberlain et al. 1982): a full Newton step whose energy is defined is taken
    # even if W rises, provided the next step brings W below the full step's Armijo bound from
    # the point before it; otherwise Newton goes back there and backtracks as usual. Only a
    # full step that lands below `exact_below_N` (the exact Hessian's region) goes on probation
    watchdog: bool = True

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
    t_line_search: float = 0.0
    t_total: float = 0.0
    factorizations: int = 0
    evaluation: object = None  # the final state's System.evaluate result (a system.Evaluation)


class Factorizer:
    """CHOLMOD with one symbolic analysis per pattern, numeric refactorisation per call.

    `solve_near(A, b)` solves with a matrix A close to the last one factorised (a Newton step
    near equilibrium, or the adjoint at the converged state one step after Newton's last
    factorisation): conjugate gradients preconditioned by the existing factor, falling back to
    factorising A.
    """

    def __init__(self):
        self.symbolic = None
        self.valid = False  # holds a numeric factor

    def factor(self, A):
        """Factorise A: a sparse matrix, or a `system.SymmetricCSC` (CHOLMOD reads the lower
        triangle only)."""
        A = getattr(A, "lower", A)
        if self.symbolic is None:
            # nested dissection (METIS) fills less than the default AMD on these 3D meshes:
            # ~10 % fewer entries in L and a quarter less factorisation time at 10k tets
            try:
                self.symbolic = analyze(A, mode="supernodal", ordering_method="metis")
            except Exception:  # CHOLMOD built without METIS
                self.symbolic = analyze(A, mode="supernodal")
        self.valid = False
        self.symbolic.cholesky_inplace(A)
        self.valid = True
        return self.symbolic

    def solve_near(self, A, b, rtol=1e-11, max_iterations=30):
        """x with ‖A x − b‖ ≤ rtol ‖b‖; raises CholmodNotPositiveDefiniteError if A is not PD.

        Sets `factored` (it fell back to factorising A) and `iterations` (of CG)."""
        self.factored, self.iterations = False, 0
        if self.valid:
            x, self.iterations = _pcg(A, b, self.symbolic, rtol, max_iterations)
            if x is not None:
                return x
        self.factored = True
        return self.factor(A)(b)


def _dot(a, b):
    """a · b of 1-D arrays without BLAS. numpy's BLAS and CHOLMOD's are two OpenBLAS
    instances with their own threads; a threaded BLAS ddot leaves its workers spinning for a
    while, taking the cores from CHOLMOD's next triangular solve (measured: 8 CG iterations at
    50k tets 0.77 s with BLAS dots, 0.1 s without, 2 cores)."""
    return float(np.einsum("i,i->", a, b))


def _norm(a):
    return float(np.sqrt(_dot(a, a)))


def _pcg(A, b, M, rtol, max_iterations, slack=1e3):
    """Preconditioned conjugate gradients (preconditioner solve M(r)): (x, iterations), x None
    if not converged or A shows non-positive curvature.

    A try that cannot succeed is cut short: from the second iteration on, if the mean residual
    reduction so far, kept up to `max_iterations`, would still leave the residual `slack` times
    above the target, CG gives up (a stale factor far from A stalls at ~1e-3 after a fast
    start; near equilibrium each iteration gains ~10x)."""
    nb = _norm(b)
    if nb == 0.0:
        return np.zeros_like(b), 0
    x = M(b)
    r = b - A @ x
    z = M(r)
    p = z.copy()
    rz = _dot(r, z)
    r0 = _norm(r)
    for k in range(max_iterations):
        rn = _norm(r)
        if rn <= rtol * nb:
            return x, k
        if k >= 2 and rn * (rn / r0) ** ((max_iterations - k) / k) > slack * rtol * nb:
            return None, k
        Ap = A @ p
        pAp = _dot(p, Ap)
        if not pAp > 0:
            return None, k
        a = rz / pAp
        x += a * p
        r -= a * Ap
        z = M(r)
        rz_new = _dot(r, z)
        p = z + (rz_new / rz) * p
        rz = rz_new
    return (x if _norm(r) <= rtol * nb else None), max_iterations


def _line_search(system, state, dx, E0, slope, r, s, relax, alpha=1.0, gradient_first=False):
    """Backtracking (halving) from `alpha` until W satisfies Armijo's sufficient decrease:
    (trial state, its evaluation, alpha, trials, accepted), or (None, None, alpha, trials, False). Trials are
    energy-only, except the first with `gradient_first` (near equilibrium the full step is
    taken, and its gradient, the next residual, costs less in the same evaluation).

    `relax`: the full step is taken whenever its energy is defined and it lands where the
    Hessian is exact (`_lands_exact`), even if W rises (the watchdog, Chamberlain et al. 1982:
    `solve` checks it one step later). Near equilibrium,
    where energy differences drown in round-off, a step that keeps W to machine precision and
    reduces the residual is accepted (``accepted`` True)."""
    trials = 0
    for _ in range(s.max_halvings):
        trial = system.apply(state, alpha * dx)
        ev_t = system.evaluate(trial, gradient=gradient_first and trials == 0)
        trials += 1
        Et = ev_t.energy
        if np.isfinite(Et):
            if Et <= E0 + s.armijo * alpha * slope or (relax and alpha == 1.0 and _lands_exact(ev_t, s)):
                return trial, ev_t, alpha, trials, False
            if abs(Et - E0) <= 1e-12 * max(abs(E0), 1.0):
                if not ev_t.has_gradient:
                    ev_t = system.evaluate(trial, gradient=True, prev=ev_t)
                if np.max(np.abs(ev_t.grad)) < r:
                    return trial, ev_t, alpha, trials, True
        alpha *= 0.5
    return None, None, alpha, trials, False


def _lands_exact(ev_t, s):
    """A full step may go on probation (the watchdog) only if it lands where Newton keeps the
    exact Hessian: its residual, known when the trial carries its gradient, below
    `exact_below_N`. A full step that throws the state out of that region (a braced trunk
    from rest: 10 N to 4,000 N, pressed deep into the brace) is backtracked as usual."""
    return ev_t.has_gradient and float(np.max(np.abs(ev_t.grad))) < s.exact_below_N


def _direction(system, ev, r, s, fac, r_failed, info, label):
    """Newton's direction at evaluation `ev` (residual r): (dx, slope gᵀdx, exact, linear solve
    used, r_failed, t1 Hessian built, t2 factorised, t3 solved). The exact Hessian below
    `exact_below_N`, else the projected one; the projected one whenever the exact one is not
    positive definite or gives no descent."""
    g = ev.grad
    exact = r < s.exact_below_N
    H = system.hessian(ev, project=not exact)
    t1 = time.perf_counter()
    linear = "factor"
    try:
        if exact and r < s.reuse_factor_below_N and fac.valid and r < 0.1 * r_failed:
            # near equilibrium H changes little between iterations (and between contact
            # re-assignment passes): CG on H with the last factor as preconditioner
            # converges in a few back-substitutions, and factorises only if it does not
            dx = -fac.solve_near(H, g, s.inner_rtol, s.inner_max_iterations)
            info.factorizations += fac.factored
            # after a failed try (H drifting away from the factor, e.g. large strains)
            # factorise directly until the residual has dropped tenfold (the quadratic phase)
            r_failed = r if fac.factored else r_failed
            linear = "factor" if fac.factored else f"cg {fac.iterations}"
            t2 = time.perf_counter()
        else:
            F = fac.factor(H)
            info.factorizations += 1
            t2 = time.perf_counter()
            dx = -F(g)
    except CholmodNotPositiveDefiniteError:
        if not exact:
            raise ConvergenceError(f"{label}: projected Hessian not positive definite "
                                   "(a DoF is unconstrained?)") from None
        H = system.hessian(ev, project=True)
        F = fac.factor(H)
        info.factorizations += 1
        exact, linear = False, "factor"
        t2 = time.perf_counter()
        dx = -F(g)
    t3 = time.perf_counter()
    slope = _dot(g, dx)
    if slope >= 0 and exact:  # exact Hessian gave no descent: fall back to projection
        H = system.hessian(ev, project=True)
        dx = -fac.factor(H)(g)
        info.factorizations += 1
        slope = _dot(g, dx)
        exact = False
    return dx, slope, exact, linear, r_failed, t1, t2, t3


def _watched_search(system, state, ev, dx, slope, r, s, watch, exact, label, it):
    """The line search of one iteration under the watchdog: (state, ev, dx, E0, slope of the
    point stepped from — the checkpoint if a relaxed step is undone —, trial, its evaluation,
    α, trials, watch). `watch`: (state, ev, dx, E0, bound) before a relaxed step on probation."""
    E0 = ev.energy
    trial, ev_t, alpha, trials, accepted = _line_search(system, state, dx, E0, slope, r, s,
                                                        relax=s.watchdog and watch is None,
                                                        gradient_first=exact)
    if watch is not None and (ev_t is None or ev_t.energy > watch[4]):
        # the step after a relaxed one did not bring W below the checkpoint's sufficient
        # decrease: back to the checkpoint, and the usual backtracking from α = 1/2 there
        state, ev, dx, E0, _ = watch
        slope = _dot(ev.grad, dx)
        log.debug("newton %s it %2d  relaxed step rejected: back to the checkpoint", label, it)
        trial, ev_t, alpha, n_t, accepted = _line_search(system, state, dx, E0, slope,
                                                         float(np.max(np.abs(ev.grad))), s, relax=False, alpha=0.5)
        trials += n_t
        watch = None
    elif watch is not None:
        watch = None  # the relaxed step paid off
    if ev_t is None:
        raise ConvergenceError(f"{label}: line search failed at iteration {it} "
                               f"(residual {r:.3g} N)")
    if alpha == 1.0 and not ev_t.energy <= E0 + s.armijo * slope and not accepted:
        watch = (state, ev, dx, E0, E0 + s.armijo * slope)  # a relaxed (watchdog) step
    return state, ev, dx, E0, slope, trial, ev_t, alpha, trials, watch


def solve(system, state, settings=None, factorizer=None, label="equilibrium", evaluation=None):
    """Static equilibrium from `state`. Returns (state, SolveInfo); raises ConvergenceError.

    Per iteration: one Hessian, built from the evaluation that gave the residual (no second
    evaluation of the state), one numeric factorisation (near equilibrium: CG preconditioned
    by the previous one, `reuse_factor_below_N`), and line-search trials that are energy-only,
    except the first with the exact Hessian, which carries its gradient (the full step is then
    almost always taken); the accepted point's gradient is its one gradient evaluation (after
    a relaxed step that did not pay off, Newton goes back to the checkpoint: the watchdog).
    `info.evaluation` is the final state's evaluation (the adjoint builds its exact Hessian
    from it). `evaluation`: the start's own evaluation with its gradient, if the caller has it.
    """
    s = settings or SolverSettings()
    fac = factorizer or getattr(system, "factorizer", None) or Factorizer()
    system.factorizer = fac
    info = SolveInfo()
    t_start = time.perf_counter()
    ev = system.evaluate(state, gradient=True) if evaluation is None else evaluation
    if not np.isfinite(ev.energy):
        raise ConvergenceError(f"{label}: the starting state has an undefined energy (inverted element)")
    r_failed = np.inf  # residual at the last failed CG try
    watch = None  # (state, ev, dx, E0, bound) before a relaxed step, while it is on probation
    for it in range(s.max_iterations + 1):
        g = ev.grad
        r = float(np.max(np.abs(g))) if g.size else 0.0
        info.residuals.append(r)
        info.residual_N, info.energy_J, info.iterations = r, ev.energy, it
        if r <= s.tolerance_N:
            info.converged = True
            break
        if it == s.max_iterations:
            break
        t0 = time.perf_counter()
        dx, slope, exact, linear, r_failed, t1, t2, t3 = _direction(system, ev, r, s, fac, r_failed, info, label)
        state, ev, dx, E0, slope, trial, ev_t, alpha, trials, watch = _watched_search(
            system, state, ev, dx, slope, r, s, watch, exact, label, it)
        state = trial
        t4 = time.perf_counter()
        if not ev_t.has_gradient:  # the accepted trial's own work is reused
            ev = system.evaluate(state, gradient=True, prev=ev_t)
        else:
            ev = ev_t
        t5 = time.perf_counter()
        info.t_assembly += (t1 - t0) + (t5 - t4)
        info.t_factor += t2 - t1
        info.t_solve += t3 - t2
        info.t_line_search += t4 - t3
        log.debug("newton %s it %2d  E=%.9g J  |f|=%.3e N  step=%.3g  %s  "
                  "assembly %.3fs factor %.3fs solve %.3fs (%s) line search %.3fs (%d trials) gradient %.3fs",
                  label, it, E0, r, alpha, "exact" if exact else "psd", t1 - t0, t2 - t1, t3 - t2, linear,
                  t4 - t3, trials, t5 - t4)
    info.t_total = time.perf_counter() - t_start
    info.evaluation = ev
    if len(info.residuals) > 2:
        ratios = [b / a for a, b in zip(info.residuals[:-1], info.residuals[1:]) if a > 0]
        log.debug("newton %s residual ratios: %s", label, " ".join(f"{q:.2e}" for q in ratios))
    if not info.converged:
        raise ConvergenceError(f"{label}: Newton did not converge in {info.iterations} iterations "
                               f"(residual {info.residual_N:.3g} N > tolerance {s.tolerance_N:g} N)")
    return state, info
