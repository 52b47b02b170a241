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

from brace_cli.design.epigraph import optimize_epigraph
from brace_cli.design.problem import DesignProblem, TooManyRejected, adjoint_tolerance
from brace_cli.io.config import pipeline_defaults

log = logging.getLogger("brace.optimize")

HISTORY_COLUMNS = ("objective", "cobb_deg", "force_N", "gradient_norm", "seconds", "evaluations",
                   "projected_gradient")
#: Why an optimisation ended (`/optimization@reason`).
REASONS = ("gradient", "ftol", "max_iterations", "max_evaluations", "line_search", "rejected",
           "kkt")  # kkt: SLSQP's criterion, in the epigraph form (design/epigraph.py)


def cobb_form(options, method):
    """`optimizer.cobb` as it applies to `method`: `auto` is the epigraph form (design/epigraph.py)
    with adjoint gradients and L-BFGS-B on L (`fixed_ends`) with finite differences, whose
    truncation error (~1e-4 relative) stalls SLSQP (docs/objective.md)."""
    form = options.get("cobb", "auto")
    if form == "auto":
        return "epigraph" if method == "adjoint" else "fixed_ends"
    return form


def _reason(res):
    """`REASONS` entry of an L-BFGS-B result."""
    msg = str(res.message)
    for text, reason in (("PROJECTED GRADIENT", "gradient"), ("REDUCTION OF F", "ftol"),
                         ("ITERATIONS REACHED", "max_iterations"), ("EVALUATIONS EXCEEDS", "max_evaluations")):
        if text in msg:
            return reason
    return "line_search"


def optimize(rf, p0, bounds, method="adjoint", options=None, fd_eps=1e-4, fd_scheme="forward",
             fd_solve="fresh", on_step=None, metric=None):
    """Minimise the reduced objective `rf` over the box `bounds` from p0. Returns a dict: p,
    history rows (HISTORY_COLUMNS), message, reason (REASONS), converged (the gradient or ftol
    criterion), steps, evaluations, wall_s, last (p, state, metrics, L, gradient of the last
    evaluation), solves, rejected, fd_retries, fd_flipped; scale (σ of the scaled variables) and
    hess_inv (L-BFGS-B's inverse Hessian in them, a LinearOperator; None if it stopped early)."""
    opt = options if options is not None else pipeline_defaults()["optimizer"]
    with adjoint_tolerance(rf, opt, method):
        if cobb_form(opt, method) == "epigraph":
            return optimize_epigraph(rf, p0, bounds, method, opt, fd_eps, fd_scheme, fd_solve, on_step, metric)
        return _optimize_lbfgsb(rf, p0, bounds, method, opt, fd_eps, fd_scheme, fd_solve, on_step)


def _optimize_lbfgsb(rf, p0, bounds, method, opt, fd_eps, fd_scheme, fd_solve, on_step):
    """`optimize` by L-BFGS-B on L (`optimizer.cobb fixed_ends`)."""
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
