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
from scipy.optimize import minimize

from brace_cli.anatomy.cobb import frontal_tilt
from brace_cli.design.problem import DesignProblem, TooManyRejected
from brace_cli.errors import ConvergenceError, InputError
from brace_cli.mechanics.newton import CholmodNotPositiveDefiniteError
from brace_cli.mechanics.sensitivity import state_sensitivity

log = logging.getLogger("brace.optimize")


def tilts_and_gradients(V):
    """Frontal tilts α (n,) of the endplate vectors V (n,3) and dα/dV (n,3):
    α = atan(v_y/v_x), dα/dv = (−v_y, v_x, 0)/(v_x² + v_y²) (anatomy/cobb.py)."""
    r2 = V[:, 0] ** 2 + V[:, 1] ** 2
    G = np.stack([-V[:, 1], V[:, 0], np.zeros(len(V))], axis=1) / r2[:, None]
    return frontal_tilt(V), G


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
        """(y, dy/dp (1 + 2 n_v, P), dx/dp) by the direct method (module doc)."""
        sysm, ev = self.rf.model.system, self.eq.evaluation(state)
        try:
            S = state_sensitivity(sysm, ev)
        except CholmodNotPositiveDefiniteError as exc:
            raise ConvergenceError(f"sensitivity: exact Hessian not positive definite at the equilibrium ({exc})") \
                from None
        m = self.rf.measures(ev, ends, self.rest_measures)
        gLy, dLdp = np.zeros_like(ev.gy), np.zeros(sysm.n_parameters)
        slopes = {}
        for t in self.rest_terms:
            slopes[t.measure] = slopes.get(t.measure, 0.0) + t.fn(m[t.measure])[1]
        for name, slope in slopes.items():
            self.rf._add_gradient(ev, ends, name, slope, gLy, dLdp)
        Lr = sum(t.fn(m[t.measure])[0] for t in self.rest_terms)
        g_rest = dLdp + sysm.to_dofs(gLy, ev.frame) @ S
        q = np.concatenate([self.q_sup, self.q_inf])
        a, G = tilts_and_gradients(ev.Y[q])
        dY = np.stack([sysm.tangent(S[:, k], ev.frame)[q] for k in range(S.shape[1])], axis=2)  # (2nv,3,P)
        return np.concatenate([[Lr], a]), np.vstack([g_rest, np.einsum("ni,nip->np", G, dY)]), S

    def evaluate(self, p):
        """(y, dy/dp) at design p (cached); the DesignProblem's `last` and `predictor` updated.
        A design without an equilibrium gets the last good design's tilts and slopes with an
        L_rest above every one seen (as `DesignProblem._reject`)."""
        p = np.asarray(p, float)
        key = p.tobytes()
        if key in self.cache:
            return self.cache[key]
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
            self.eq.start_from(self.last[1], self.last[0])
            y, J = self.pieces
            y = y.copy()
            y[0] = self.Lr_max + 1.0
            self.cache = {}
            return y, J
        metrics = self.rf.metrics(state)
        nv, (i, j) = len(self.q_sup), ends
        d = y[1 + i] - y[1 + nv + j]
        s = 1.0 if d >= 0 else -1.0  # dL/dp with the largest pair's Cobb angle, as L-BFGS-B sees it
        g = J[0] + self.cobb_part(abs(d) / self.psi0)[1] * s * (J[1 + i] - J[1 + nv + j]) / self.psi0
        self.last = (p.copy(), state, metrics, L, g)
        self.L_max, self.Lr_max = max(self.L_max, L), max(self.Lr_max, y[0])
        self.pieces = (y, J)
        self.cache = {key: (y, J)}
        return y, J


def optimize_epigraph(rf, p0, bounds, method="adjoint", options=None, fd_eps=1e-4, fd_scheme="forward",
                      fd_solve="fresh", on_step=None):
    """`optimization.optimize` in the epigraph form (module doc): the same arguments and result
    dict (`hess_inv` None; the history's projected_gradient is L-BFGS-B's measure of L with the
    largest pair held, in these scaled variables: it does not vanish at a kink, and SLSQP's
    criterion is its own).
    The result is the iterate of least L (SLSQP's last one need not be: its line search is on a
    merit function that also weighs the constraints' violation); when that is an earlier one, the
    history's last row is the result's, in place of the last iterate's. `steps`: the iterations
    that moved the design (one history row each; SLSQP's last iteration may not). Caps:
    `max_iterations` SLSQP iterations over all rounds, `max_evaluations` designs."""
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
    to_p = lambda z: p0 + scale * np.asarray(z[:P], float)  # noqa: E731
    ulo, uhi = (bounds[:, 0] - p0) / scale, (bounds[:, 1] - p0) / scale

    best = {"L": np.inf, "z": np.zeros(P + 1)}
    stalled = {"yes": False, "cap": False}
    max_evaluations = int(opt["max_evaluations"])

    def consider(z):
        prob.evaluate(to_p(z))
        L = prob.last[3]
        if L < best["L"]:  # SLSQP's iterates need not lower L (its merit function weighs violation)
            best["L"], best["z"] = L, np.array(z, float)

    rtol = float(opt.get("epigraph_rtol") or 0.0)

    def row_of(z):
        _, _, m, L, g = prob.last
        u = np.asarray(z[:P], float)  # L-BFGS-B's criterion of L with the largest pair held (at a kink it stays > 0)
        pg = float(np.max(np.abs(np.clip(u - g * scale, ulo, uhi) - u)))
        return (L, m["cobb_deg"], m["total_force_N"], float(np.linalg.norm(g)), time.perf_counter() - t0,
                prob.evaluations, pg)

    def record(z, final=False):
        consider(z)
        L = prob.last[3]
        if rtol > 0 and len(history) >= 2 and not final:  # stalled: L fell by < rtol in each of 2 iterations
            Ls = [history[-2][0], history[-1][0], L]
            if all(a - b < rtol * abs(b) for a, b in zip(Ls[:-1], Ls[1:])):
                stalled["yes"] = True
        if not history or prob.evaluations > history[-1][5]:  # a row per iteration that moved the design
            row = row_of(z)
            history.append(row)
            if on_step:
                on_step(len(history) - 1, row)
        if prob.evaluations >= max_evaluations and not final:
            stalled["cap"] = True
        if (stalled["yes"] or stalled["cap"]) and not final:
            raise StopIteration

    def f(z):
        y, J = prob.evaluate(to_p(z))
        c, dc = prob.cobb_part(z[P])
        return y[0] + c, np.concatenate([J[0] * scale, [dc]])

    pairs = None

    def cons(z):
        y, _ = prob.evaluate(to_p(z))
        i, j, s = pairs
        return z[P] - s * (y[1 + i] - y[1 + nv + j]) / prob.psi0

    def cons_jac(z):
        _, J = prob.evaluate(to_p(z))
        i, j, s = pairs
        out = np.ones((len(i), P + 1))
        out[:, :P] = -(s[:, None] * (J[1 + i] - J[1 + nv + j])) * scale / prob.psi0
        return out

    y, _ = prob.evaluate(p0)
    record(np.zeros(P + 1))
    ub = [tuple(b) for b in (bounds - p0[:, None]) / scale[:, None]] + [(0.0, None)]
    z = np.zeros(P + 1)
    steps, budget, reason, message = 0, int(opt["max_iterations"]), "max_iterations", ""
    try:
        for rnd in range(rounds):
            y, _ = prob.evaluate(to_p(z))
            new = competing_pairs(y[1:1 + nv], y[1 + nv:], margin)
            if pairs is not None:  # A grows: the old pairs and the new ones (each once, the old sign)
                old = set(zip(pairs[0].tolist(), pairs[1].tolist()))
                keep = [k for k in range(len(new[0])) if (int(new[0][k]), int(new[1][k])) not in old]
                new = tuple(np.concatenate([a, b[keep]]) for a, b in zip(pairs, new))
            pairs = new
            z[P] = max(float(np.max(-cons(np.r_[z[:P], 0.0]))), 0.0)  # τ = the largest pair's Ψ/Ψ0
            res = minimize(f, z, jac=True, method="SLSQP", bounds=ub,
                           constraints=[{"type": "ineq", "fun": cons, "jac": cons_jac}], callback=record,
                           options={"maxiter": max(budget - steps, 1), "ftol": float(opt.get("epigraph_ftol", 1e-9))})
            steps += int(res.nit)
            consider(res.x)
            z = best["z"].copy()
            message = str(res.message) if not stalled["yes"] else \
                f"L fell by less than {rtol:g} (relative) in each of 2 iterations"
            reason = {0: "kkt", 9: "max_iterations", 99: "max_evaluations" if stalled["cap"] else "ftol"}.get(
                int(res.status), "line_search")
            # the largest pair at the optimum among A? (else A grows and SLSQP goes on)
            prob.evaluate(to_p(z))
            i_e, j_e = rf.end_vertebrae(prob.last[1])
            if any(int(a) == i_e and int(b) == j_e for a, b in zip(pairs[0], pairs[1])) or steps >= budget \
                    or stalled["yes"] or stalled["cap"]:
                break
            log.info("epigraph: the largest Cobb pair %s at the optimum is new: round %d with it", (i_e, j_e), rnd + 2)
    except TooManyRejected as exc:
        reason = "rejected"
        message = f"stopped: more than {prob.max_rejected} trial designs without an equilibrium (last: {exc})"
        log.warning("%s", message)
    p = np.clip(to_p(best["z"]), bounds[:, 0], bounds[:, 1])  # the iterate of least L
    prob.evaluate(p)
    if history[-1][0] != prob.last[3]:  # the history's last row is the result
        history[-1] = row_of(best["z"])
    return {"p": p, "history": np.array(history), "message": message, "reason": reason,
            "converged": reason in ("kkt", "ftol"), "steps": len(history) - 1, "evaluations": prob.evaluations,
            "wall_s": time.perf_counter() - t0, "last": prob.last, "solves": rf.equilibrium.solves,
            "rejected": prob.rejected, "fd_retries": prob.fd_retries, "fd_flipped": prob.fd_flipped,
            "scale": scale, "hess_inv": None}
