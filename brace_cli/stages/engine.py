"""The one module of stages/ that calls the design layer (`scene.Model`,
`objective.ReducedObjective`, `optimization.optimize`, `pareto`, `verification.gradient_check`): a
stage's trunk, brace and configuration in; the arrays of /state,
the metrics and the optimisation record out.
"""
import logging
import time

import numpy as np

from brace_cli.anatomy.trunk import with_tissue_material
from brace_cli.brace.file import check_design
from brace_cli.brace.geometry import brace_points, design_transform
from brace_cli.brace.pressure import vertex_pressure
from brace_cli.design.objective import Objective, ReducedObjective
from brace_cli.design.optimization import HISTORY_COLUMNS, DesignProblem, cobb_form, optimize
from brace_cli.design.parameters import set_scales
from brace_cli.design.pareto import constrained, lambda_front, lambda_grid
from brace_cli.design.scene import Model
from brace_cli.design.verification import gradient_check
from brace_cli.errors import ConfigError, ConvergenceError, DesignError
from brace_cli.mechanics.newton import SolverSettings
from brace_cli.stages.objects import as_stage, stage_config

log = logging.getLogger("brace.engine")


def with_material(trunk, cfg):
    """The trunk with the material of the run's configuration (so `tissue.young_Pa` overrides
    work on any stage; the stage written records it in /tissue/material)."""
    return with_tissue_material(trunk, cfg["tissue"])


def build_model(trunk, brace, cfg, design=None, source="stage"):
    """The scene of a trunk (with its material) and a brace (None: none, or not among the
    scene's components) at design p (None: the brace's initial design)."""
    if "tissue" not in cfg["scene"]["components"] and len(trunk.tets):
        raise ConfigError(source, "scene.components", "expected `tissue` among the components of a stage "
                          "with a tissue mesh (its state holds the tissue nodes)")
    brace = brace if "brace" in cfg["scene"]["components"] else None
    if design is not None:
        if brace is None:
            raise DesignError("design", "", f"expected a stage file with a brace, {source} has none "
                              "(run init-brace first, and keep `brace` in scene.components)")
        check_design(design, brace)
    model = Model(trunk, cfg, brace=brace, design=design, source=source)  # source: for messages
    if trunk.calibration:  # a calibrated trunk (CAL.h5 and the stages after it): its scales
        set_scales(model, dict(zip(trunk.calibration["names"], trunk.calibration["scales"])))
    return model


def model_of(stage, pipeline=None, overrides=None, design=None, cfg=None):
    """The scene `Model` of a stage (object or file) with its stored configuration (or
    `pipeline`) and `overrides`, or the given `cfg`: for tests, benchmarks, gradcheck."""
    src = as_stage(stage)
    cfg = stage_config(src, pipeline, overrides) if cfg is None else cfg
    return build_model(with_material(src.trunk, cfg), getattr(src, "brace", None), cfg, design, src.name)


def state_record(model, state, contact=None, gradient=None):
    """The /state datasets of an equilibrium `state` of `model`; `contact`: the contact's
    record of its evaluation (`ReducedObjective.contact_record`)."""
    out = {"bones/translation": state.t, "bones/rotation": state.R, "tissue/nodes": state.x}
    if model.with_brace:
        bm, geo = model.brace_map, model.brace
        d, _ = design_transform(geo["vertices"], bm.p, bm.heights, bm.center_x, model.interpolation, bm.center_z)
        out.update({"design": bm.p, "brace/vertices": brace_points(state.q, d, geo["half"], bm.hinge),
                    "brace/dofs": state.q})
    if model.with_brace and contact is not None:
        out.update({f"contact/{k}": contact[k] for k in ("points", "area_m2", "window", "pressure_Pa",
                                                          "half_window", "half_pressure_Pa")})
        c = model.contact
        out["brace/vertex_pressure_Pa"] = vertex_pressure(c.surface, c.interp, c.p, model.brace["vertices"],
                                                          model.brace["half"], contact["halves"])
    if gradient is not None:
        out["gradient"] = gradient
    return {k: np.array(v, copy=True) for k, v in out.items() if v is not None}


def equilibrium(trunk, brace, cfg, design=None, with_gradient=False, source="stage"):
    """(state record, metrics, timing, model) of the static equilibrium at design p; with
    `with_gradient` also dL/dp (adjoint) in the state record."""
    t0 = time.perf_counter()
    model = build_model(trunk, brace, cfg, design, source)
    rf = ReducedObjective(model)
    t_build = time.perf_counter() - t0
    state, info = rf.equilibrium.solve()
    metrics = rf.metrics(state)
    metrics["newton_iterations"] = info.iterations
    metrics["residual_N"] = info.residual_N
    grad = rf.gradient(state, rf.end_vertebrae(state))[1] if with_gradient and model.with_brace else None
    record = state_record(model, state, rf.contact_record() if model.with_brace else None, gradient=grad)
    timing = {"build_s": t_build, "solve_s": info.t_total, "assembly_s": info.t_assembly, "factor_s": info.t_factor}
    return record, metrics, timing, model


def optimizer_settings(cfg):
    """Newton's settings for the optimiser's solves: the solver's, at `optimizer.tolerance_N`
    (`optimize` runs the adjoint's at `optimizer.adjoint_tolerance_N`: design/problem.py)."""
    return SolverSettings.from_config(dict(cfg["solver"], tolerance_N=cfg["optimizer"]["tolerance_N"]))


def optimization(trunk, brace, cfg, method="adjoint", source="stage", on_step=None):
    """(state record, metrics, optimisation record, timing, model) of the brace design from the
    initial design (L-BFGS-B or the epigraph form: `optimizer.cobb`); `on_step(k, row)` after
    each step."""
    model = build_model(trunk, brace, cfg, None, source)
    if not model.with_brace:
        raise ConfigError(source, "scene.components", "optimize needs a scene with a brace")
    rf = ReducedObjective(model, optimizer_settings(cfg))
    eq = rf.equilibrium
    g = cfg["gradient"]
    res = optimize(rf, model.brace["design_initial"], model.brace["design_bounds"], method, cfg["optimizer"],
                   g["fd_eps"], g["fd_scheme"], g["fd_solve"], on_step=on_step)
    p, state, metrics, _, grad = res["last"]
    metrics["newton_iterations"] = eq.info.iterations
    metrics["residual_N"] = eq.info.residual_N
    record = state_record(model, state, rf.contact_record(), gradient=grad)
    opt = {"history": res["history"], "columns": list(HISTORY_COLUMNS), "design": np.array(p, copy=True),
           "attrs": {"gradient": method, "steps": res["steps"], "evaluations": res["evaluations"],
                     "solves": res["solves"], "wall_s": res["wall_s"], "converged": res["converged"],
                     "message": res["message"], "reason": res["reason"], "rejected": res["rejected"],
                     "newton_iterations_total": eq.newton_iterations,
                     "fd_solve": g["fd_solve"] if method == "fd" else "",
                     "cobb": cobb_form(cfg["optimizer"], method)}}
    timing = {"optimize_s": res["wall_s"], "equilibrium_s": eq.t_solve}
    return record, metrics, opt, timing, model


# -- the speed-accuracy sweep: one optimisation step's work at a design ------------------------

def fresh(model):
    """Back to a just-built model: no factorisation (each sweep row is timed as a first solve,
    symbolic analysis included)."""
    model.system.factorizer = None
    return model


def reference_design(model, cfg, steps):
    """The optimum of a short adjoint optimisation (at most `steps` optimiser steps)."""
    rf = ReducedObjective(fresh(model), optimizer_settings(cfg))
    g = cfg["gradient"]
    res = optimize(rf, model.brace["design_initial"], model.brace["design_bounds"], "adjoint",
                   dict(cfg["optimizer"], max_iterations=steps), g["fd_eps"], g["fd_scheme"])
    return np.asarray(res["last"][0], float)


def evaluate_step(model, cfg, p, tol, method):
    """Equilibrium from rest at p with Newton tolerance `tol`, then dL/dp by `method`: wall
    time, iterations, solves, Cobb angle, force and the gradient (`_grad`); a solve that does
    not converge is a row with `converged` False (that is the trade being measured)."""
    rf = ReducedObjective(fresh(model), SolverSettings.from_config(dict(cfg["solver"], tolerance_N=tol)))
    ev = rf.equilibrium
    g = cfg["gradient"]
    t0 = time.perf_counter()
    try:
        state, _ = ev.solve(p)
        m = rf.metrics(state)
        ends = rf.end_vertebrae(state)
        if method == "adjoint":
            _, grad = rf.gradient(state, ends)
        else:
            L = rf.value(state, ends)
            problem = DesignProblem(rf, "fd", g["fd_eps"], g["fd_scheme"], g["fd_solve"])
            grad = problem.fd_gradient(p, L, ends, state)
        converged = True
    except ConvergenceError as exc:
        log.warning("tolerance %g, %s: %s", tol, method, exc)
        m, grad, converged = {"cobb_deg": None, "total_force_N": None}, None, False
    return {"wall_s": time.perf_counter() - t0, "newton_iterations": ev.newton_iterations,
            "solves": ev.solves, "converged": converged, "cobb_deg": m["cobb_deg"],
            "force_N": m["total_force_N"], "_grad": grad}


def check_gradient(model, eps, h0, steps):
    """The adjoint dL/dp at the model's design against central differences, with the Taylor
    remainder rates of L(p) (design.verification.GradientCheck)."""
    return gradient_check(ReducedObjective(model), eps=eps, h0=h0, steps=steps)


# -- the Cobb-force front ----------------------------------------------------------------------

#: the per-point metrics of /pareto (name in /pareto: name in the metrics)
PARETO_METRICS = {"cobb_deg": "cobb_deg", "force_N": "total_force_N", "peak_pressure_kPa": "peak_pressure_kPa",
                  "kyphosis_deg": "kyphosis_deg", "lordosis_deg": "lordosis_deg",
                  "apical_rotation_deg": "apical_rotation_deg"}


def pareto(trunk, brace, cfg, factors, points, constraints=(), source="stage", on_point=None):
    """(state record, metrics, /pareto dict, timing, model) of the front (design/pareto.py): the
    λ continuation over `points` values λ0·f between `factors`, then the ε-constraint points
    `constraints` [(kind, bound)], each warm-started from the front's point nearest to its
    bound. /state and /metrics: the point of λ closest to the configuration's λ0."""
    model = build_model(trunk, brace, cfg, None, source)
    if not model.with_brace:
        raise ConfigError(source, "scene.components", "pareto needs a scene with a brace")
    rf = ReducedObjective(model, optimizer_settings(cfg))
    lam0 = rf.objective.lam
    t0 = time.perf_counter()
    lams = lambda_grid(lam0, factors, points)
    pc = cfg["pareto"]
    # the points beside λ0's at the front's tolerances; λ0's is `brace optimize`'s optimum
    options = dict(cfg["optimizer"], gtol=cfg["optimizer"]["gtol"] if pc["gtol"] is None else pc["gtol"],
                   epigraph_rtol=pc["epigraph_rtol"])
    default = int(np.argmin(np.abs(np.log(lams / lam0))))
    rows = lambda_front(rf, model.brace["design_initial"], model.brace["design_bounds"], lams, options, on_point,
                        start=default, start_options=cfg["optimizer"])
    for kind, bound in constraints:
        key = "total_force_N" if kind == "force_max" else "cobb_deg"
        near = min(rows[:len(lams)], key=lambda r: abs(r["metrics"][key] - bound))
        rf.equilibrium.start_from(near["state"], near["design"])
        rows.append(constrained(rf, near["design"], model.brace["design_bounds"], kind, bound, options,
                                cfg["objective"]["reference_force_N"], pc["penalty_rho"], pc["outer_iterations"],
                                pc["constraint_tolerance"]))
        if on_point:
            on_point(rows[-1])
    wall = time.perf_counter() - t0
    out = {"kind": [r["kind"] for r in rows], "lambda": [r["lam"] for r in rows], "bound": [r["bound"] for r in rows],
           "objective": [r["objective"] for r in rows], "designs": np.stack([r["design"] for r in rows]),
           "steps": np.array([r["steps"] for r in rows], np.int64), "seconds": [r["seconds"] for r in rows],
           "converged": np.array([r["converged"] for r in rows], bool),
           "attrs": {"lambda_default": lam0, "default_index": default, "wall_s": wall,
                     "first_s": rows[default]["seconds"]}}
    out.update({k: [float(r["metrics"].get(m, np.nan)) for r in rows] for k, m in PARETO_METRICS.items()})
    best = rows[default]
    rf.objective = Objective(model)  # /metrics@objective: the configuration's L at that point
    model.set_design(best["design"])
    rf.equilibrium.evaluation(best["state"])
    metrics = rf.metrics(best["state"])
    metrics["objective"] = rf.gradient(best["state"], corrected=True)[0]  # as the optimiser's (docs/objective.md)
    metrics["newton_iterations"] = 0
    metrics["residual_N"] = float(np.max(np.abs(rf.equilibrium.evaluation(best["state"]).grad)))
    record = state_record(model, best["state"], rf.contact_record())
    return record, metrics, out, {"pareto_s": wall, "equilibrium_s": rf.equilibrium.t_solve}, model
