"""The Cobb–force trade-off of one subject (docs/objective.md, "The Pareto front"):

* `lambda_front`: the minimisers of L_λ = L_Cobb + λ L_contact (+ the other configured terms)
  for a decreasing sequence of λ, by continuation outward from the configuration's λ0: each
  point's adjoint optimisation (`optimization.optimize`, L-BFGS-B or the epigraph form) starts
  from its neighbour's design, equilibrium and curvature, λ0's from the initial design with the optimiser's
  own settings (so the front holds `brace optimize`'s optimum); then `neighbour_pass`.
* `constrained`: the ε-constraint forms, "least Cobb with force ≤ F" (min L_Cobb s.t. F ≤ F_max)
  and "least force with Cobb ≤ target" (min F/F_ref s.t. Ψ ≤ Ψ_max), by an augmented
  Lagrangian (objective_terms.augmented_lagrangian): outer iterations of a warm-started
  optimisation with the multiplier update μ ← (μ + ρ c)₊ (and ρ ← 5ρ when the violation fell by
  less than 4×), until c ≤ `tol` and μ has settled.

Every point is a row dict: kind (`lambda`, `force_max`, `cobb_max`), lam, bound, design, the
optimum's metrics (cobb_deg, total_force_N, ...), objective, steps, seconds, converged.
"""
import logging
import math
import time

import numpy as np

from brace_cli.design.objective import Objective
from brace_cli.design.objective_terms import Term, augmented_lagrangian, linear
from brace_cli.design.optimization import optimize
from brace_cli.design.problem import adjoint_tolerance
from brace_cli.errors import ConvergenceError

log = logging.getLogger("brace.pareto")

#: the terms the paper's L has; the ε-constraint problems switch them off as their objective says
NO_CONTACT = {"contact": {"weight": 0.0}}
NO_PAPER = {"cobb": {"weight": 0.0}, "contact": {"weight": 0.0}}


def _row(kind, lam, bound, res, t0, outer=1):
    p, state, metrics, L, _ = res["last"]
    return {"kind": kind, "lam": lam, "bound": bound, "design": np.array(p, float), "metrics": metrics,
            "state": state, "objective": float(L), "steps": int(res["steps"]), "outer": outer,
            "seconds": time.perf_counter() - t0, "converged": bool(res["converged"]), "metric": res.get("metric")}


def lambda_front(rf, p0, bounds, lambdas, options, on_point=None, start=0, start_options=None, passes=3):
    """Rows of the front at each λ of `lambdas` (returned in that order), by continuation from
    λ[start] (optimised from p0 and rf's state with `start_options`, default `options`) outward:
    toward the first λ, then again from λ[start]'s optimum toward the last. Each optimisation is
    warm-started from its neighbour's design and equilibrium: L-BFGS-B moved by the quasi-Newton
    predictor of `predicted_design` when that lowers the new L, the epigraph form's SLSQP started
    from the neighbour's estimate of the Lagrangian Hessian (`metric`) instead of the identity.
    Then `neighbour_pass`, until nothing changes (at most `passes` times)."""
    with adjoint_tolerance(rf, options, "adjoint"):  # the neighbour pass's solves too
        return _lambda_front(rf, p0, bounds, lambdas, options, on_point, start, start_options, passes)


def _lambda_front(rf, p0, bounds, lambdas, options, on_point, start, start_options, passes):
    rows, p, res, res_start = {}, np.asarray(p0, float), None, None
    for leg in ([start, *range(start - 1, -1, -1)], range(start + 1, len(lambdas))):
        if start in rows:  # the second leg starts again from λ[start]'s optimum
            p, res = rows[start]["design"], res_start
            rf.equilibrium.start_from(rows[start]["state"], p)
        for k in leg:
            t0 = time.perf_counter()
            rf.objective = Objective(rf.model, lam=lambdas[k])
            if res is not None and res["hess_inv"] is not None:
                p = predicted_design(rf, p, bounds, res["scale"], res["hess_inv"])
            res = optimize(rf, p, bounds, "adjoint", start_options if (k == start and start_options) else options,
                           metric=None if res is None else res.get("metric"))
            res_start = res if k == start else res_start
            rows[k] = _row("lambda", float(lambdas[k]), math.nan, res, t0)
            p = rows[k]["design"]
            if on_point:
                on_point(rows[k])
    out = [rows[k] for k in range(len(lambdas))]
    for _ in range(passes):  # a point improved late in a pass can beat the one before it
        if not neighbour_pass(rf, bounds, lambdas, out, options, skip=start):
            break
    return out


def neighbour_pass(rf, bounds, lambdas, rows, options, skip=None, rtol=1e-3):
    """Where a neighbour's optimum is better at a point's own λ than the point (L_λ has local
    optima where Cobb angles compete: continuation from the other side can reach a lower one),
    the point is optimised again from that neighbour and replaced if that lowers its L (by more
    than `rtol`, relative: a point ends within its tolerance of its optimum). L_λ at a
    neighbour's design costs one evaluation at its stored equilibrium (no Newton iteration).
    The rows are changed in place (`seconds` and `steps` add up); returns how many changed."""
    changed = 0
    for k in range(len(rows)):
        if k == skip:
            continue
        rf.objective = Objective(rf.model, lam=lambdas[k])
        cand = []
        for nb in (k - 1, k + 1):
            if 0 <= nb < len(rows):
                rf.equilibrium.start_from(rows[nb]["state"], rows[nb]["design"])
                try:
                    cand.append((rf(rows[nb]["design"]), nb))
                except ConvergenceError:
                    continue
        if not cand or min(cand)[0] >= rows[k]["objective"] - rtol * abs(rows[k]["objective"]):
            continue
        L_nb, nb = min(cand)
        log.info("pareto: λ = %.4g: its neighbour's optimum has L %.6g < %.6g: optimised again from it",
                 lambdas[k], L_nb, rows[k]["objective"])
        t0 = time.perf_counter()
        rf.equilibrium.start_from(rows[nb]["state"], rows[nb]["design"])
        try:
            res = optimize(rf, rows[nb]["design"], bounds, "adjoint", options, metric=rows[nb].get("metric"))
        except ConvergenceError as exc:  # the point keeps its own optimum
            log.warning("pareto: λ = %.4g: optimising again from its neighbour failed (%s)", lambdas[k], exc)
            continue
        new = _row("lambda", float(lambdas[k]), math.nan, res, t0)
        if new["objective"] < rows[k]["objective"]:
            new["seconds"] += rows[k]["seconds"]
            new["steps"] += rows[k]["steps"]
            rows[k] = new
            changed += 1
    return changed


def predicted_design(rf, p, bounds, scale, hess_inv):
    """The start for the next λ: p − σ H⁻¹ (σ ∇L_λ(p)), H⁻¹ the previous optimisation's L-BFGS
    inverse Hessian in its scaled variables u = (p − p_start)/σ (∇L_λ(p) is mostly the change of
    λ times ∇L_contact, the old objective being stationary at p), projected onto the box; p
    itself if the prediction does not lower L_λ or has no equilibrium."""
    snap = rf.equilibrium.snapshot()
    try:
        L = rf(p)
        g = rf.derivative()
        q = np.clip(p - scale * hess_inv(g * scale), bounds[:, 0], bounds[:, 1])
        if rf(q) < L:
            return q
    except ConvergenceError:
        pass
    rf.equilibrium.restore(snap)
    return p


def constrained(rf, p0, bounds, kind, bound, options, force_ref, rho=20.0, outer=6, tol=1e-3):
    """The ε-constraint optimum of `kind` `force_max` (bound F_max in N) or `cobb_max` (bound in
    degrees) from design p0 and rf's state, by the augmented Lagrangian (module doc)."""
    t0 = time.perf_counter()
    if kind == "force_max":
        measure, scale, terms = "force", float(bound), NO_CONTACT
        base = ()
    elif kind == "cobb_max":
        measure, scale, terms = "cobb", math.radians(float(bound)), NO_PAPER
        base = (Term("force", "force", linear(1.0 / force_ref)),)
    else:
        raise ValueError(f"unknown constraint {kind!r}")

    def c(m):
        return m / scale - 1.0, 1.0 / scale

    mu, p, steps, last = 0.0, np.asarray(p0, float), 0, math.inf
    for k in range(1, outer + 1):
        rf.objective = Objective(rf.model, extra=base + (Term(kind, measure, augmented_lagrangian(c, rho, mu)),),
                                 terms=terms)
        res = optimize(rf, p, bounds, "adjoint", options)
        steps += res["steps"]
        p = np.asarray(res["p"], float)
        state, ends = rf.point
        cv = c(rf.measures(rf.equilibrium.evaluation(state), ends, (measure,))[measure])[0]
        new_mu = max(0.0, mu + rho * cv)
        settled = abs(new_mu - mu) <= tol * max(1.0, mu)
        mu = new_mu
        if cv <= tol and settled:
            break
        if cv > tol and cv > 0.25 * last:  # the violation fell by less than 4x: a stiffer penalty
            rho *= 5.0
        last = cv
    row = _row(kind, math.nan, float(bound), res, t0, outer=k)
    row["steps"], row["multiplier"], row["violation"] = steps, mu, cv
    return row


def lambda_grid(lam0, factors, n):
    """n values of λ from lam0·factors[0] to lam0·factors[1], geometric (decreasing when
    factors[0] > factors[1]: the force rises along the front); a value within 1e-6 of lam0
    is lam0."""
    lo, hi = (math.log10(f) for f in factors)
    f = 10.0 ** np.linspace(lo, hi, int(n))
    k = int(np.argmin(np.abs(np.log(f))))
    if abs(f[k] - 1.0) < 1e-6:  # a grid through λ0 (e.g. [3, 1/3], n odd) holds λ0 itself
        f[k] = 1.0
    return lam0 * f
