"""`uq`: an optimised design (opt.h5) -> Latin-hypercube samples of the model-parameter scales,
one braced equilibrium each (in parallel processes), the adjoint sensitivities dCobb/dθ and
dF/dθ at the nominal scales, and the first-order prediction (docs/uncertainty.md).

The output is the input stage with /uq (io/schema.py, docs/hdf5.md); `write_csv` writes the
samples as CSV and `report.uq.uq_figure` the figure. Wall times are attributes only (/uq@wall_s,
/timing), never datasets, so two runs with the same seed give equal datasets for any --jobs.
"""
import concurrent.futures
import csv
import dataclasses
import logging
import math
import multiprocessing
import os
import time

import numpy as np

from brace_cli.design.objective import ReducedObjective
from brace_cli.design.parameters import (
    cobb_scale_gradient,
    current_scales,
    force_scale_gradient,
    set_scales,
    state_scale_sensitivity,
)
from brace_cli.design.uncertainty import first_order, latin_hypercube, parameter_ranges, summary
from brace_cli.errors import ConfigError, ConvergenceError, InputError
from brace_cli.io.config import dump, safe_load
from brace_cli.io.schema import write_group
from brace_cli.mechanics.layout import State
from brace_cli.stages import engine
from brace_cli.stages.objects import OptStage, as_stage, load, stage_config

log = logging.getLogger("brace.uq")
_WORKER = {}  # per process: the model, its base scales and the start state (`_init`)


def _setup(stage, cfg):
    """(model, base scales, start state) of an opt stage: the optimised design's model with the
    scales it is at, and its stored equilibrium (every sample starts there)."""
    trunk = engine.with_material(stage.trunk, cfg)
    model = engine.build_model(trunk, stage.brace, cfg, stage.design, stage.name)
    s = stage.state
    start = State(np.array(s["brace/dofs"]), np.array(s["bones/translation"]), np.array(s["bones/rotation"]),
                  np.array(s["tissue/nodes"]))
    return model, current_scales(model), start


def _init(path, cfg_yaml):
    """A worker process: the model of the opt stage `path` with the parent's configuration."""
    _WORKER["setup"] = _setup(load(path, ("opt",)), safe_load(cfg_yaml))


def _solve(model, base, start, names, theta):
    """(Cobb deg, force N, converged) of the equilibrium at scales base × θ, from `start`."""
    set_scales(model, {n: base[n] * float(t) for n, t in zip(names, theta)})
    model.system.factorizer = None  # a fresh factorisation: nothing carried between samples
    rf = ReducedObjective(model)
    try:
        state, _ = rf.equilibrium.solve(state=start.copy())
    except ConvergenceError as exc:
        log.warning("sample at %s: %s", np.round(theta, 4).tolist(), exc)
        return math.nan, math.nan, False
    m = rf.metrics(state)
    return float(m["cobb_deg"]), float(m["total_force_N"]), True


def _sample(job):
    i, names, theta = job
    model, base, start = _WORKER["setup"]
    return (i, *_solve(model, base, start, names, theta))


def nominal_sensitivities(model, base, start, names):
    """(Cobb deg, force N, dCobb/dθ deg, dF/dθ N) at θ = 1: Cobb by the adjoint with the end
    vertebrae of the nominal equilibrium held, F by the direct sensitivity dx/dθ."""
    set_scales(model, base)
    model.system.factorizer = None
    rf = ReducedObjective(model)
    state, _ = rf.equilibrium.solve(state=start.copy())
    m = rf.metrics(state)
    rel = [base[n] for n in names]  # d/dθ of a relative scale θ (the model is at base × θ)
    _, g = cobb_scale_gradient(rf, state, names)
    S = state_scale_sensitivity(model, rf.equilibrium.evaluation(state), names)
    dF = force_scale_gradient(rf, state, S, names)
    return (float(m["cobb_deg"]), float(m["total_force_N"]), np.degrees(g) * rel, dF * np.array(rel))


def _chunk(n, chunk):
    if chunk is None:
        return 0, n
    k, count = chunk
    if not (0 <= k < count):
        raise InputError("--chunk", "", f"expected I/N with 0 <= I < N, got {k}/{count}")
    return k * n // count, (k + 1) * n // count


def uq(stage, samples=200, seed=0, jobs=1, chunk=None, pipeline=None, overrides=None):
    """Latin-hypercube uncertainty study of an optimised design (module doc).

    stage: an opt stage (object or file); samples, seed: the hypercube; jobs: processes;
    chunk (I, N): only the I-th of N equal slices of the samples (the workflow's chunks; the
    hypercube is the whole one). Returns an OptStage with `uq` (the /uq group as a dict)."""
    t0 = time.perf_counter()
    src = as_stage(stage, ("opt",))
    cfg = stage_config(src, pipeline, overrides)
    if not isinstance(samples, int) or samples < 1:
        raise InputError("--samples", "", f"expected a positive integer, got {samples!r}")
    if not isinstance(jobs, int) or jobs < 1:
        raise InputError("--jobs", "", f"expected a positive integer, got {jobs!r}")
    try:
        names, ranges, dist = parameter_ranges(cfg["uq"])
    except ValueError as exc:
        raise ConfigError("pipeline", "uq", str(exc)) from None
    theta = latin_hypercube(samples, ranges, seed, dist)
    i0, i1 = _chunk(samples, chunk)
    model, base, start = _setup(src, cfg)
    cobb0, force0, dcobb, dforce = nominal_sensitivities(model, base, start, names)
    jobs_list = [(i, names, theta[i]) for i in range(i0, i1)]
    if jobs == 1 or len(jobs_list) < 2 or src.path is None:
        _WORKER["setup"] = (model, base, start)
        rows = [_sample(j) for j in jobs_list]
    else:
        ctx = multiprocessing.get_context("forkserver" if os.name == "posix" else "spawn")
        with concurrent.futures.ProcessPoolExecutor(jobs, mp_context=ctx, initializer=_init,
                                                    initargs=(str(src.path), dump(cfg))) as pool:
            rows = list(pool.map(_sample, jobs_list, chunksize=1))
    rows.sort(key=lambda r: r[0])
    cobb = np.array([r[1] for r in rows], float)
    force = np.array([r[2] for r in rows], float)
    ok = np.array([r[3] for r in rows], bool)
    pred_c, pred_f = first_order(cobb0, dcobb, ranges, dist), first_order(force0, dforce, ranges, dist)
    sc, sf = summary(cobb), summary(force)
    wall = time.perf_counter() - t0
    attrs = {"seed": int(seed), "n_samples": int(samples), "distribution": dist, "cobb_nominal_deg": cobb0,
             "force_nominal_N": force0, "first_sample": int(i0), "n_rows": int(i1 - i0),
             "cobb_mean_deg": sc[0], "cobb_std_deg": sc[1], "cobb_p05_deg": sc[2], "cobb_p95_deg": sc[3],
             "force_mean_N": sf[0], "force_std_N": sf[1], "force_p05_N": sf[2], "force_p95_N": sf[3],
             "cobb_first_order_mean_deg": pred_c[0], "cobb_first_order_std_deg": pred_c[1],
             "force_first_order_mean_N": pred_f[0], "force_first_order_std_N": pred_f[1],
             "n_failed": int((~ok).sum()), "input_sha256": src.file_sha256 or ""}
    group = {"parameter_names": names, "ranges": ranges, "samples": theta[i0:i1], "cobb_deg": cobb, "force_N": force,
             "converged": ok, "sensitivity": np.column_stack([dcobb, dforce]), "attrs": attrs}
    log.info("%s: %d samples (%s), %d failed, %.1f s (%d jobs): Cobb %.2f +- %.2f deg (first order %.2f +- %.2f), "
             "force %.1f +- %.1f N", src.trunk.subject["id"], i1 - i0, dist, attrs["n_failed"], wall, jobs, sc[0],
             sc[1], pred_c[0], pred_c[1], sf[0], sf[1])
    timing = dict(src.timing, uq_s=wall, uq_jobs=int(jobs))
    return UQStage(**{f.name: getattr(src, f.name) for f in dataclasses.fields(OptStage)
                      if f.name not in ("path", "file_sha256", "timing", "input_sha256", "wall_s")},
                   timing=timing, input_sha256=src.file_sha256 or "", wall_s=wall, uq=group)


def write_csv(path, group):
    """The samples as CSV: sample index, the scales, Cobb (deg), force (N), converged; floats in
    repr (shortest round-trip) form, so equal arrays give equal files."""
    names = list(group["parameter_names"])
    i0 = int(group["attrs"]["first_sample"])
    with open(path, "w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(["sample", *names, "cobb_deg", "force_N", "converged"])
        for k, (t, c, F, ok) in enumerate(zip(group["samples"], group["cobb_deg"], group["force_N"],
                                              group["converged"])):
            w.writerow([i0 + k, *(repr(float(v)) for v in t), repr(float(c)), repr(float(F)), int(bool(ok))])


@dataclasses.dataclass(kw_only=True, eq=False)
class UQStage(OptStage):
    """uq.h5: the opt stage with /uq (`uq`: parameter_names, ranges, samples, cobb_deg, force_N,
    converged, sensitivity (P, 2: dCobb/dθ deg, dF/dθ N) and its attributes under `attrs`)."""
    uq: dict = None

    def _write_groups(self, f, dims):
        super()._write_groups(f, dims)
        g = self.uq
        write_group(f, "uq", {k: v for k, v in g.items() if k != "attrs"}, dims, attrs=g["attrs"])

