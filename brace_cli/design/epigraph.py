"""The Cobb angle's maximum as constraints (the epigraph form), for optimisations whose optimum
sits where two Cobb angles compete (docs/objective.md, "Competing Cobb angles").

L(p) = Σ_c ℓ_c(Ψ(p)) + L_rest(p), with Ψ(p) = max_{i ≤ j} Ψ_ij(p), Ψ_ij = |α_i^sup − α_j^inf|
the Cobb angle of the end vertebrae (i, j), is the maximum of smooth functions. Where two of them
are equal at the optimum (a double curve whose two curves are balanced by the brace, or two end
vertebrae of nearly equal tilt) L has a kink, and L-BFGS-B, whose model of L is smooth, stalls
there: its steps alternate between the two sides and its line searches fail. The epigraph form
has no kink: with τ = Ψ/Ψ0 one more variable,

    min_{u, τ}  L_rest(p(u)) + Σ_c ℓ_c(Ψ0 τ)   s.t.  τ ≥ s_ij (α_i^sup − α_j^inf)/Ψ0,  (i, j) ∈ A,

every function in it smooth, and its optimum is that of min L when every ℓ_c is nondecreasing
(then τ is the largest Ψ_ij/Ψ0 at the optimum). SLSQP (Kraft 1988; scipy) solves it in L-BFGS-B's
scaled design u = (p − p0)/σ and τ, with the box on u. A: the pairs whose Ψ_ij is within
`margin` × the largest at the start, each with the sign s_ij it has there; if the largest pair
at the optimum is not in A, A grows by the pairs within the margin there and SLSQP goes on from
that point (at most `rounds` times).

Gradients: the adjoint method's alternative, the direct one, since the outputs (L_rest and the
2 n_v endplate tilts) outnumber the parameters: dx/dp = −H⁻¹ ∂g/∂p (one factorisation of the
exact Hessian, P back-substitutions; mechanics/sensitivity.state_sensitivity), dy/dp = J dx/dp,
then dα/dp = (∂α/∂y) dy/dp for every endplate and dL_rest/dp = ∂L_rest/∂p + (∂L_rest/∂x) dx/dp.
dx/dp is also the next design's predicted start (`DesignProblem._solve`). With `method` "fd"
the same outputs are forward differences of the P perturbed equilibria (Eq. 11).
"""
import logging
import time

import numpy as np
from scipy.linalg import solve_triangular
from scipy.optimize import minimize

from brace_cli.anatomy.cobb import frontal_tilt, tilts_and_gradients
from brace_cli.design.problem import DesignProblem, TooManyRejected
from brace_cli.errors import ConvergenceError, InputError
from brace_cli.mechanics.newton import CholmodNotPositiveDefiniteError
from brace_cli.mechanics.sensitivity import state_sensitivity

log = logging.getLogger("brace.optimize")


class EvaluationCap(Exception):
    """`max_evaluations` designs were evaluated: the run ends at the best one."""


def competing_pairs(a_sup, a_inf, margin):
    """(i, j, s) of the pairs i ≤ j with Ψ_ij = |α_i^sup − α_j^inf| ≥ (1 − margin) max Ψ, and
    s_ij = sign(α_i^sup − α_j^inf) (+1 at 0)."""
    d = a_sup[:, None] - a_inf[None, :]
    psi = np.where(np.triu(np.ones(d.shape, bool)), np.abs(d), -1.0)
    i, j = np.nonzero(psi >= (1.0 - margin) * psi.max())
    return i, j, np.where(d[i, j] < 0, -1.0, 1.0)


class EpigraphProblem(DesignProblem):
    """L_rest, the endplate tilts and their design derivatives at a design (module doc), cached
    for the last p; the DesignProblem's warm and predicted starts, rejection and FD."""

    def __init__(self, rf, method="adjoint", fd_eps=1e-4, fd_scheme="forward", fd_solve="fresh", predict=True):
        super().__init__(rf, method, fd_eps, fd_scheme, fd_solve, predict)
        obj = rf.objective
        self.cobb_terms = [t for t in obj.terms if t.measure == "cobb"]
        self.rest_terms = [t for t in obj.terms if t.measure != "cobb"]
        self.rest_measures = tuple(dict.fromkeys(t.measure for t in self.rest_terms))
        self.psi0 = float(obj.psi0)
        m = rf.model
        self.q_sup, self.q_inf = np.asarray(m.q_sup), np.asarray(m.q_inf)
        self.Lr_max = -np.inf
        self.pieces = None
        self.best = None  # (L, p) of the successful evaluation of least L
        self.max_evaluations = None  # EvaluationCap past this many designs
        self.failed = set()  # designs (bytes of p) without an equilibrium

    def cobb_part(self, tau):
        """Σ_c ℓ_c(Ψ0 τ) and its τ-derivative."""
        v = d = 0.0
        for t in self.cobb_terms:
            a, b = t.fn(self.psi0 * tau)
            v, d = v + a, d + self.psi0 * b
        return v, d

    def _outputs(self, state):
        """y = (L_rest, α^sup (n_v), α^inf (n_v)) at an equilibrium of the current design."""
        ev = self.eq.evaluation(state)
        m = self.rf.measures(ev, None, self.rest_measures)
        Lr = sum(t.fn(m[t.measure])[0] for t in self.rest_terms)
        return np.concatenate([[Lr], frontal_tilt(ev.Y[self.q_sup]), frontal_tilt(ev.Y[self.q_inf])])

    def _direct(self, state, ends):
        """(y, dy/dp (1 + 2 n_v, P), dx/dp) by the direct method (module doc); y corrected for
        the solve's residual by the Newton step δ to the equilibrium, y + (∂y/∂x) δ (error
        O(residual²), mechanics/sensitivity.py)."""
        sysm, ev = self.rf.model.system, self.eq.evaluation(state)
        try:
            S, step = state_sensitivity(sysm, ev, newton_step=True)
        except CholmodNotPositiveDefiniteError as exc:
            raise ConvergenceError(f"sensitivity: exact Hessian not positive definite at the equilibrium ({exc})") \
                from None
        Lr, gLy, dLdp = self.rf.partials(ev, ends, self.rest_terms)
        gLx = sysm.to_dofs(gLy, ev.frame)
        X = np.column_stack([S, step])  # the design directions and the step, through ∂y/∂x alike
        q = np.concatenate([self.q_sup, self.q_inf])
        a, G = tilts_and_gradients(ev.Y[q])
        dY = np.stack([sysm.tangent(X[:, k], ev.frame)[q] for k in range(X.shape[1])], axis=2)  # (2nv,3,P+1)
        da = np.einsum("ni,nip->np", G, dY)
        y = np.concatenate([[Lr + gLx @ step], a + da[:, -1]])
        return y, np.vstack([dLdp + gLx @ S, da[:, :-1]]), S

    def evaluate(self, p):
        """(y, dy/dp) at design p (cached); the DesignProblem's `last` and `predictor` updated.
        A design without an equilibrium gets the last good design's tilts and slopes with an
        L_rest above every one seen (as `DesignProblem._reject`)."""
        p = np.asarray(p, float)
        key = p.tobytes()
        if key in self.cache:
            return self.cache[key]
        if self.max_evaluations is not None and self.evaluations >= self.max_evaluations:
            raise EvaluationCap(f"{self.evaluations} designs evaluated")
        self.evaluations += 1
        start = self.eq.state
        try:
            L = self._solve(p)
            state, ends = self.rf.point
            if self.method == "adjoint":
                y, J, S = self._direct(state, ends)
                if self.predict:
                    self.predictor = (state, p.copy(), S)
            else:
                y = self._outputs(state)
                J = self.fd_gradient(p, y, ends, state, start, value=lambda s, _: self._outputs(s)).T
        except ConvergenceError as exc:
            self.rejected += 1
            if self.pieces is None:
                raise
            if self.rejected > self.max_rejected:
                raise TooManyRejected(str(exc)) from None
            log.warning("no equilibrium at trial design %s (%s): step rejected", np.array2string(p, precision=4), exc)
            self.failed.add(key)
            self.eq.start_from(self.last[1], self.last[0])
            y, J = self.pieces
            y = y.copy()
            y[0] = self.Lr_max + 1.0
            self.cache = {key: (y, J)}  # SLSQP asks f, the constraints and their slopes at one x
            return y, J
        metrics = self.rf.metrics(state)
        nv, (i, j) = len(self.q_sup), ends
        d = y[1 + i] - y[1 + nv + j]
        c, dc = self.cobb_part(abs(d) / self.psi0)
        if self.method == "adjoint":  # L of the corrected outputs (`_direct`), also in the metrics
            L = y[0] + c
            metrics["objective"] = L
        s = 1.0 if d >= 0 else -1.0  # dL/dp with the largest pair's Cobb angle, as L-BFGS-B sees it
        g = J[0] + dc * s * (J[1 + i] - J[1 + nv + j]) / self.psi0
        self.last = (p.copy(), state, metrics, L, g)
        self.L_max, self.Lr_max = max(self.L_max, L), max(self.Lr_max, y[0])
        self.pieces = (y, J)
        self.cache = {key: (y, J)}
        if self.best is None or L < self.best[0]:
            self.best = (L, p.copy())
        return y, J


def damped_bfgs(B, s, y):
    """B updated with the step s and the gradient change y by Powell's damped BFGS formula (the
    update SLSQP makes, Kraft 1988; Nocedal & Wright Procedure 18.2): y is replaced by
    r = θy + (1 − θ)Bs, θ the largest in [0, 1] with sᵀr ≥ 0.2 sᵀBs, so B stays positive definite."""
    Bs = B @ s
    sBs, sy = float(s @ Bs), float(s @ y)
    if not sBs > 0:
        return B
    theta = 1.0 if sy >= 0.2 * sBs else 0.8 * sBs / (sBs - sy)
    r = theta * y + (1.0 - theta) * Bs
    return B - np.outer(Bs, Bs) / sBs + np.outer(r, r) / float(s @ r)


#: a carried metric's eigenvalues are raised to this (in SLSQP's variables, where the identity is
#: its own start): a neighbour's curvature estimate that calls a direction flatter lets SLSQP's
#: first steps overshoot there (docs/objective.md, "Curvature from a nearby problem")
METRIC_FLOOR = 0.3


def conditioned(B, floor=1e-8, absolute=0.0):
    """B symmetrised, its eigenvalues raised to at least `floor` × the largest and to `absolute`
    (a metric that stays positive definite and invertible through many updates); None if B is
    not finite or has no positive eigenvalue."""
    B = np.asarray(B, float)
    if not np.all(np.isfinite(B)):
        return None
    w, V = np.linalg.eigh(0.5 * (B + B.T))
    if not w[-1] > 0:
        return None
    return (V * np.maximum(w, max(floor * w[-1], absolute))) @ V.T


def optimize_epigraph(rf, p0, bounds, method="adjoint", options=None, fd_eps=1e-4, fd_scheme="forward",
                      fd_solve="fresh", on_step=None, metric=None):
    """`optimization.optimize` in the epigraph form (module doc): the same arguments and result
    dict (`hess_inv` None; the history's projected_gradient is L-BFGS-B's measure of L with the
    largest pair held, in these scaled variables: it does not vanish at a kink, and SLSQP's
    criterion is its own).
    The result is the evaluated design of least L (SLSQP's last iterate need not be: its line
    search is on a merit function that also weighs the constraints' violation); when that is not
    the last row's, the history's last row is the result's, in place of it. `steps`: the iterations
    that moved the design (one history row each; SLSQP's last iteration may not). Caps:
    `max_iterations` SLSQP iterations over all rounds, `max_evaluations` designs.

    Curvature: SLSQP starts each run from an identity Hessian of the Lagrangian in its variables
    z = (u, τ). `metric` (a positive definite (P+1, P+1) matrix B in z, e.g. a nearby problem's
    `result["metric"]`; its eigenvalues raised to METRIC_FLOOR) makes that start B instead: SLSQP
    then works on w with z = z_start + R⁻¹w,
    B = RᵀR, the box on u (and τ ≥ 0) as linear constraints on w. The result's `metric` is B (or
    the identity) updated by the damped BFGS formula with the accepted iterates' steps and
    Lagrangian-gradient changes (the final multipliers of the pair constraints): an estimate of
    the Lagrangian Hessian at the optimum in z, for a continuation's next problem."""
    opt = options
    prob = EpigraphProblem(rf, method, fd_eps, fd_scheme, fd_solve, predict=opt.get("predict", True))
    for t in prob.cobb_terms:  # the epigraph form needs ℓ_c nondecreasing: checked on a grid
        d = [t.fn(prob.psi0 * x)[1] for x in np.linspace(0.0, 2.0, 41)]
        if min(d) < 0:
            raise InputError(rf.model.source or "pipeline", "optimizer.cobb",
                             f"epigraph needs objective terms nondecreasing in the Cobb angle ('{t.name}' is not)")
    margin, rounds = float(opt.get("epigraph_margin", 0.5)), int(opt.get("epigraph_rounds", 3))
    p0, bounds = np.asarray(p0, float), np.asarray(bounds, float)
    scale = float(opt.get("epigraph_scale", 0.5)) * (bounds[:, 1] - bounds[:, 0])
    nv, P = len(prob.q_sup), len(p0)
    history, t0 = [], time.perf_counter()
    to_p = lambda z: np.clip(p0 + scale * np.asarray(z[:P], float), bounds[:, 0], bounds[:, 1])  # noqa: E731
    to_z = lambda p: (np.asarray(p, float) - p0) / scale  # noqa: E731
    ulo, uhi = (bounds[:, 0] - p0) / scale, (bounds[:, 1] - p0) / scale
    prob.max_evaluations = int(opt["max_evaluations"])
    rtol = float(opt.get("epigraph_rtol") or 0.0)
    stalled = {"yes": False, "best": []}  # best: the least L so far at each callback

    def row_of(u):
        _, _, m, L, g = prob.last
        u = np.asarray(u[:P], float)  # L-BFGS-B's criterion of L with the largest pair held (at a kink it stays > 0)
        pg = float(np.max(np.abs(np.clip(u - g * scale, ulo, uhi) - u)))
        return (L, m["cobb_deg"], m["total_force_N"], float(np.linalg.norm(g)), time.perf_counter() - t0,
                prob.evaluations, pg)

    def record(w):
        """SLSQP's callback (scipy passes the iteration's first trial point): a history row when
        the design moved; the stall criterion on the least L so far."""
        z = zof(w)
        prob.evaluate(to_p(z))
        if prob.evaluations > history[-1][5]:
            history.append(row_of(z))
            if on_step:
                on_step(len(history) - 1, history[-1])
        b = stalled["best"]
        b.append(prob.best[0])
        if rtol > 0 and len(b) >= 3 and all(x - y < rtol * abs(y) for x, y in zip(b[-3:-1], b[-2:])):
            stalled["yes"] = True  # the least L fell by < rtol in each of 2 iterations
            raise StopIteration

    def f_z(z, y, J):
        c, dc = prob.cobb_part(z[P])
        return y[0] + c, np.concatenate([J[0] * scale, [dc]])

    def f(w):
        z = zof(w)
        v, g = f_z(z, *prob.evaluate(to_p(z)))
        return v, T.T @ g

    pairs = None

    def cons_z(z, y):
        i, j, s = pairs
        return z[P] - s * (y[1 + i] - y[1 + nv + j]) / prob.psi0

    def jac_z(J):
        i, j, s = pairs
        out = np.ones((len(i), P + 1))
        out[:, :P] = -(s[:, None] * (J[1 + i] - J[1 + nv + j])) * scale / prob.psi0
        return out

    def cons(w):
        z = zof(w)
        return cons_z(z, prob.evaluate(to_p(z))[0])

    def cons_jac(w):
        """The constraints' Jacobian, which SLSQP asks at its start and at each accepted iterate
        it goes on from (not at line-search trials, nor at an iterate it stops at): where the
        iterates for the returned metric are recorded (designs with an equilibrium)."""
        z = zof(w)
        p = to_p(z)
        y, J = prob.evaluate(p)
        if p.tobytes() not in prob.failed:
            iterates.append((z, y, J))
        return jac_z(J) @ T

    zlo, zhi = np.r_[ulo, 0.0], np.r_[uhi, np.inf]
    usable = metric is not None and np.shape(metric) == (P + 1, P + 1)
    B0 = conditioned(metric, absolute=METRIC_FLOOR) if usable else None  # eigenvalues ≥ 0.3: Cholesky holds
    if B0 is None:  # no metric, or an unusable one (not finite, wrong shape): SLSQP's identity
        metric, B0, T = None, np.eye(P + 1), np.eye(P + 1)
    else:  # z = z_start + T w, T = R⁻¹ with B0 = RᵀR
        T = solve_triangular(np.linalg.cholesky(B0).T, np.eye(P + 1))
    frame = {"z0": np.zeros(P + 1)}
    zof = lambda w: frame["z0"] + T @ np.asarray(w, float)  # noqa: E731
    if metric is None:  # w = z, SLSQP's own bounds on it
        box, box_cons = {"bounds": [*map(tuple, np.c_[ulo, uhi]), (0.0, None)]}, []
    else:  # the box as linear constraints on w: z − zlo ≥ 0, zhi − z ≥ 0 (finite sides)
        fin = np.isfinite(zhi)
        box = {}
        box_cons = [{"type": "ineq", "fun": lambda w: np.r_[zof(w) - zlo, (zhi - zof(w))[fin]],
                     "jac": lambda w: np.vstack([T, -T[fin]])}]
    iterates = []  # (z, y, J) of each round's start and SLSQP's accepted iterates (`cons_jac`)
    steps, budget, reason, message, mu = 0, int(opt["max_iterations"]), "max_iterations", "", None
    prob.evaluate(p0)  # the initial design: a failure here is the caller's (as with L-BFGS-B)
    history.append(row_of(np.zeros(P)))
    try:
        for rnd in range(rounds):
            z = np.r_[to_z(prob.best[1]), 0.0]
            y, J = prob.evaluate(prob.best[1])
            new = competing_pairs(y[1:1 + nv], y[1 + nv:], margin)
            if pairs is not None:  # A grows: the old pairs and the new ones, a pair with each sign once
                old = set(zip(pairs[0].tolist(), pairs[1].tolist(), pairs[2].tolist()))
                keep = [k for k in range(len(new[0])) if (int(new[0][k]), int(new[1][k]), float(new[2][k])) not in old]
                new = tuple(np.concatenate([a, b[keep]]) for a, b in zip(pairs, new))
            pairs = new
            # τ = the largest pair's Ψ/Ψ0 at the design SLSQP starts from (z's round trip of best)
            z[P] = max(float(np.max(-cons_z(np.r_[z[:P], 0.0], prob.evaluate(to_p(z))[0]))), 0.0)
            stalled["best"] = []  # the stall criterion counts this round's iterations
            if metric is not None:  # w = 0 at the round's start
                frame["z0"], z = z, np.zeros(P + 1)
            res = minimize(f, z, jac=True, method="SLSQP", **box,
                           constraints=[{"type": "ineq", "fun": cons, "jac": cons_jac}, *box_cons], callback=record,
                           options={"maxiter": max(budget - steps, 1), "ftol": float(opt.get("epigraph_ftol", 1e-9))})
            steps += int(res.nit)
            mu = (len(pairs[0]), getattr(res, "multipliers", None))  # the pair constraints' come first
            message = str(res.message) if not stalled["yes"] else \
                f"L fell by less than {rtol:g} (relative) in each of 2 iterations"
            reason = {0: "kkt", 9: "max_iterations", 99: "ftol"}.get(int(res.status), "line_search")
            # the largest pair at the best design, with its sign there, among A? (else A grows, SLSQP goes on)
            y, _ = prob.evaluate(prob.best[1])
            i_e, j_e = rf.end_vertebrae(prob.last[1])
            s_e = 1.0 if y[1 + i_e] >= y[1 + nv + j_e] else -1.0
            covered = any(int(a) == i_e and int(b) == j_e and float(c) == s_e for a, b, c in zip(*pairs))
            if covered or steps >= budget or stalled["yes"]:
                break
            log.info("epigraph: the largest Cobb pair %s at the optimum is new: round %d with it", (i_e, j_e), rnd + 2)
    except EvaluationCap:
        reason, message = "max_evaluations", f"{prob.max_evaluations} designs evaluated"
    except TooManyRejected as exc:
        reason = "rejected"
        message = f"stopped: more than {prob.max_rejected} trial designs without an equilibrium (last: {exc})"
        log.warning("%s", message)
    # the curvature for a next problem: B0 updated along the accepted iterates (docstring)
    # (a round cut short by a cap keeps the round before's multipliers: A grew by appending, so
    # they are its first pairs', the new pairs' are 0)
    B, npairs = B0, len(pairs[0]) if pairs is not None else 0
    lam = np.zeros(npairs)
    if mu is not None and mu[1] is not None:
        k = min(mu[0], npairs, len(mu[1]))
        lam[:k] = np.maximum(np.asarray(mu[1][:k], float), 0.0)
    lag = [f_z(z, y, J)[1] - jac_z(J).T @ lam for z, y, J in iterates] if npairs else []
    for k in range(1, len(lag)):
        step = iterates[k][0] - iterates[k - 1][0]
        if np.linalg.norm(step) > 1e-8 * (1.0 + np.linalg.norm(iterates[k][0])):  # no round-off steps
            B = damped_bfgs(B, step, lag[k] - lag[k - 1])
    B = conditioned(B)
    B = np.eye(P + 1) if B is None else B
    prob.max_evaluations = None  # the result's own evaluation is not a trial
    p = prob.best[1]  # the evaluated design of least L (successful evaluations only)
    prob.evaluate(p)
    if history[-1][0] != prob.last[3]:  # the history's last row is the result
        history[-1] = row_of(to_z(p))
    return {"p": p, "history": np.array(history), "message": message, "reason": reason,
            "converged": reason in ("kkt", "ftol"), "steps": len(history) - 1, "evaluations": prob.evaluations,
            "wall_s": time.perf_counter() - t0, "last": prob.last, "solves": rf.equilibrium.solves,
            "rejected": prob.rejected, "fd_retries": prob.fd_retries, "fd_flipped": prob.fd_flipped,
            "scale": scale, "hess_inv": None, "metric": B}
