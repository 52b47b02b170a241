"""`simulate` and `optimize`: a stage with a trunk (and a brace) -> an equilibrium (`SimStage`),
or the optimised brace design and its equilibrium (`OptStage`)."""
import logging
import time

from brace_cli.brace.file import as_design
from brace_cli.errors import InputError
from brace_cli.io.config import check_limits, dump
from brace_cli.io.stagefile import STAGES
from brace_cli.stages import engine
from brace_cli.stages.objects import OptStage, SimStage, as_stage, stage_config

log = logging.getLogger("brace.simulate")
log_opt = logging.getLogger("brace.optimize")


def simulate(stage, design=None, gradient=False, extra_loads=(), pipeline=None, overrides=None):
    """Static equilibrium: bones, tissue and (if present) the brace at design p.

    stage: a stage object or file (mesh|brace|sim|opt); design: p = (s1..sK, e1..eK), e in
    metres (default: the brace's initial design); gradient: also dL/dp (adjoint) in
    state["gradient"]; extra_loads: applied loads {bone, force_N, moment_Nm} on top of the
    configuration's `scene.loads`; pipeline, overrides: as for `mesh` (the default
    configuration is the one stored in the input stage)."""
    t0 = time.perf_counter()
    p = None if design is None else as_design(design)
    src = as_stage(stage, STAGES)
    cfg = stage_config(src, pipeline, overrides)
    if extra_loads:
        loads = list(cfg["scene"]["loads"] or []) + [dict(load) for load in extra_loads]
        cfg["scene"]["loads"] = check_limits("scene.loads", loads, "extra_loads")
    trunk = engine.with_material(src.trunk, cfg)
    brace = getattr(src, "brace", None)
    state, metrics, timing, _ = engine.equilibrium(trunk, brace, cfg, p, gradient, src.name)
    log.info("%s: Cobb %.2f -> %.2f deg (%s-%s), force %.1f N, %d Newton iterations, residual %.2e N",
             trunk.subject["id"], metrics["cobb_rest_deg"], metrics["cobb_deg"], metrics["cobb_upper_end"],
             metrics["cobb_lower_end"], metrics["total_force_N"], metrics["newton_iterations"],
             metrics["residual_N"])
    return SimStage(trunk=trunk, config_yaml=dump(cfg), input_sha256=src.file_sha256 or "", brace=brace,
                    state=state, metrics=metrics, timing=timing, wall_s=time.perf_counter() - t0)


def optimize(stage, gradient="adjoint", pipeline=None, overrides=None):
    """Optimise the brace design p from the initial design (L-BFGS-B; gradient `adjoint` or
    `fd`), with the history of the steps and the optimum's equilibrium.

    stage: a stage object or file with a brace (brace|sim|opt); pipeline, overrides: as for
    `simulate`."""
    t0 = time.perf_counter()
    if gradient not in ("adjoint", "fd"):
        raise InputError("gradient", "", f"expected adjoint|fd, got {gradient!r}")
    src = as_stage(stage, ("brace", "sim", "opt"))
    cfg = stage_config(src, pipeline, overrides)
    trunk = engine.with_material(src.trunk, cfg)
    sid = trunk.subject["id"]

    def on_step(k, row):
        log_opt.info("%s %s step %2d  L=%.7f  Cobb %.2f deg  force %.1f N  |g|=%.2e  projected %.1e  %.1f s",
                     sid, gradient, k, row[0], row[1], row[2], row[3], row[6], row[4])

    state, metrics, opt, timing, _ = engine.optimization(trunk, src.brace, cfg, gradient, src.name, on_step)
    a = opt["attrs"]
    log_opt.info("%s: %s in %d steps (%d evaluations, %d solves), %.1f s: Cobb %.2f -> %.2f deg, force %.1f N",
                 sid, a["message"], a["steps"], a["evaluations"], a["solves"], a["wall_s"],
                 metrics["cobb_rest_deg"], metrics["cobb_deg"], metrics["total_force_N"])
    return OptStage(trunk=trunk, config_yaml=dump(cfg), input_sha256=src.file_sha256 or "", brace=src.brace,
                    state=state, metrics=metrics, optimization=opt, timing=timing, wall_s=time.perf_counter() - t0)
