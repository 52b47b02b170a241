"""Benchmarks (not tests): every figure in results/bench.json is measured in this run.

    .venv/bin/python benchmarks/run.py --out results/bench.json [--quick]
    .venv/bin/python benchmarks/run.py --out /tmp/bench_newton.json --only newton

(`--only newton`: the default mesh alone and its newton_iter_over_factor(_cold) keys, measured
exactly as in the full run, without the adjoint, the other meshes and the optimisations.)

The keys (ratios measured in one run; absolute figures beside them):

* newton_iter_over_factor: one Newton iteration / one CHOLMOD numeric factorisation, braced S1
  at the default ("paper-scale") mesh, CPU time. The iteration is the one Newton repeats in the
  converged part of every solve, piece by piece at the equilibrium (medians of 7): the exact
  Hessian from the state's evaluation, a numeric factorisation, the back-substitution, and the
  line search's trial, evaluated with its gradient as Newton does with the exact Hessian. The
  factorisation (in the iteration and as the denominator) is the median of every numeric
  factorisation timed in this child: those of the cold equilibria (projected and exact
  Hessians) and the 7 above. newton_iter_over_factor_cold: the mean iteration of the whole
  braced equilibrium from rest instead (Equilibrium.solve: projected iterations included; CG
  iterations that reuse a factorisation make some iterations cheaper than one factorisation).
* adjoint_over_forward: adjoint gradient time / warm-started forward solve time after a small
  design change (median over 3 changes, each warm-started from the previous equilibrium).
* fd_over_adjoint_K3/K6/K12: `optimize` time with finite-difference gradients / with adjoint
  gradients, same subject (S1, default mesh), same settings, design space of K heights, both
  capped at the same number of L-BFGS iterations (--fd-steps, default 5), both starting cold,
  both with L-BFGS-B on L (`optimizer.cobb fixed_ends`: the paper's optimiser for both gradients).
  FD as in the paper (Eq. 11, `gradient.fd_solve fresh`: each perturbed design is solved the way
  the optimiser solves a design, from the same start: the previous evaluation's equilibrium).
  fd_warm_over_adjoint_K*: the same with warm FD (each perturbed equilibrium from the base one,
  reusing its factorisation: the cheapest FD). The
  adjoint optimisation (~2 s) runs three times and the median run counts (one 0.3 s hiccup of
  a shared host would move the ratio by 15 %); each FD optimisation (4-200 s) runs once.
* fd_over_adjoint_per_evaluation_P6/P12/P24/P48: the cost of one design evaluation (the
  equilibrium at a new design, warm from the previous one, and dL/dp) with FD gradients (fresh,
  Eq. 11: P more solves) over that with the adjoint (each at its optimiser tolerance:
  `optimizer.tolerance_N` and `adjoint_tolerance_N`, L corrected for the residual), S1 default
  mesh, K = 3, 6, 12, 24 heights (P = 2K parameters), median of 3 evaluations each (`child_per_evaluation`);
  fd_over_adjoint_per_parameter: the least-squares slope of that ratio against P, and
  fd_over_adjoint_per_evaluation_linearity its R² (1: exactly linear).
* optimize_wall_s: `brace optimize sim.h5 --gradient adjoint` on S1 at the default settings
  (uncapped), wall time of the CLI process.
* newton_iter_slope: least-squares slope of log(Newton iteration time) against log(tets) over
  S1 meshes from the coarsest the mesh settings allow (~8k tets: the skin and bone samples set
  a floor) to ~100k.
* peak_rss_gb_100k: peak resident memory of the process doing one braced equilibrium (plus the
  timing factorisations) at ~100k tets.

Each engine measurement runs in its own subprocess (`--child`), so memory and timings of one
size do not leak into another. The machine may be shared with other jobs, so the ratios are
taken from the CPU time of the measuring process (`time.process_time`), with single-threaded
BLAS in the children (OPENBLAS_NUM_THREADS=1, so CPU time equals wall time on an idle
machine); the wall times are reported beside them, and the spread of repeated measurements
beside the medians. optimize_wall_s is the CLI's wall time (its CPU time beside it).
"""
import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from brace_cli.cli.testing import run_cli  # noqa: E402
from brace_cli.design.objective import ReducedObjective  # noqa: E402
from brace_cli.design.optimization import DesignProblem, optimize  # noqa: E402
from brace_cli.design.problem import adjoint_tolerance  # noqa: E402
from brace_cli.errors import BraceError  # noqa: E402
from brace_cli.mechanics import newton  # noqa: E402
from brace_cli.mechanics.hessian import Scatter  # noqa: E402
from brace_cli.stages.engine import model_of, optimizer_settings  # noqa: E402

# mesh.max_volume_m3 of the sweep (S1 tets: ~7.7k floor, 10.5k default, ~50k, ~97k)
# mesh levels: label, extra `brace mesh` arguments (~2k needs the coarse anatomy sampling too)
SWEEP = [("2k", ["--pipeline", str(ROOT / "pipelines/coarse.yaml")]),
         ("8k", ["--set", "mesh.max_volume_m3=1e-4"]), ("default", []),
         ("25k", ["--set", "mesh.max_volume_m3=1e-6"]), ("50k", ["--set", "mesh.max_volume_m3=4e-7"]),
         ("100k", ["--set", "mesh.max_volume_m3=2e-7"])]
GOALS = {"newton_iter_over_factor": ("<=", 2.0), "adjoint_over_forward": ("<=", 0.25),
         "fd_over_adjoint_K3": (">=", 9.2), "optimize_wall_s": ("<=", 60.0),
         "newton_iter_slope": ("<=", 1.3), "peak_rss_gb_100k": ("<=", 4.0)}


CHILD_ENV = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")


def cli(*args, cpu=False):
    """Run a `brace` stage in a subprocess (default environment); its wall time (s), and with
    `cpu` also its CPU time (user + system, s)."""
    r = run_cli("-q", *args, cwd=ROOT)
    if r.returncode:
        raise SystemExit(f"stage failed: {' '.join(map(str, args))}\n{r.stderr}")
    return (r.wall_s, r.cpu_s) if cpu else r.wall_s


def child(*args):
    """Run this script's `--child` measurement in a subprocess; its JSON (it reports its own
    peak RSS)."""
    p = subprocess.Popen([sys.executable, __file__, "--child", *map(str, args)], cwd=ROOT, env=CHILD_ENV,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    out, err = p.communicate()
    if p.returncode:
        raise SystemExit(f"benchmark child failed: {' '.join(map(str, args))}\n{err}")
    return json.loads(out.strip().splitlines()[-1])


# -- children: measurements inside one process ------------------------------------------------
def _load(path, overrides=()):
    return model_of(path, overrides=tuple(overrides))


class Clock:
    """CPU and wall time of a block: `with Clock() as c: ...; c.cpu, c.wall`."""

    def __enter__(self):
        self.c0, self.w0 = time.process_time(), time.perf_counter()
        return self

    def __exit__(self, *exc):
        self.cpu, self.wall = time.process_time() - self.c0, time.perf_counter() - self.w0


def child_engine(path, with_adjoint):
    """Cold braced equilibria; per-iteration time vs factorisation; optionally the adjoint.

    The factorisation time is the median of every numeric factorisation during the timed
    equilibria (CHOLMOD's symbolic analysis, done once, excluded) and 7 more of the exact
    Hessian at the equilibrium: measured in the same minutes as the iterations it divides."""
    fac_cpu, fac_wall = [], []
    factor = newton.Factorizer.factor

    def timed_factor(self, A):
        first = self.symbolic is None
        with Clock() as c:
            F = factor(self, A)
        if not first:
            fac_cpu.append(c.cpu)
            fac_wall.append(c.wall)
        return F

    newton.Factorizer.factor = timed_factor
    with Clock() as build:
        model = _load(path)
    tets = len(model.trunk.tets)
    runs = []
    for _ in range(3 if tets < 30000 else 1):  # cold from rest each time (the System is reused)
        rf = ReducedObjective(model)
        with Clock() as eq:
            state, info = rf.equilibrium.solve()
        runs.append((eq.cpu / info.iterations, eq.wall / info.iterations, info.iterations, eq.cpu,
                     rf.equilibrium.timing))
    sysm = model.system
    # one full Newton iteration at the equilibrium, piece by piece (as in the converged part of
    # every solve): exact Hessian from the state's evaluation, factorisation, back-substitution,
    # the line search's one trial, evaluated with its gradient (the next residual) as Newton
    # does with the exact Hessian (medians of 7; the factorisation: the median of all timed
    # ones, so the ratio is 1 + the rest / factorisation)
    ev0 = rf.equilibrium.evaluation(state)
    pieces = {k: [] for k in ("assembly", "factor", "solve", "line_search")}
    for _ in range(7):
        with Clock() as a:
            H = sysm.hessian(ev0, project=False)
        with Clock() as f:
            F = sysm.factorizer.factor(H)
        with Clock() as b:
            dx = -F(ev0.grad)
        with Clock() as ls:
            trial = sysm.apply(state, dx)
            sysm.evaluate(trial, gradient=True)
        for k, c in zip(pieces, (a, f, b, ls)):
            pieces[k].append(c.cpu)
    fac_cpu += pieces["factor"]
    terms = term_costs(sysm, state, model)
    steady = {k: float(np.median(v)) for k, v in pieces.items()}
    steady["factor"] = float(np.median(fac_cpu))  # the same sample as the ratio's denominator
    per_it = [r[0] for r in runs]
    k = int(np.argsort(per_it)[len(per_it) // 2])  # the median run
    it, tm = runs[k][2], runs[k][4]
    out = {"tets": int(tets), "dofs": int(model.layout.n), "nnz": int(sysm.pattern.nnz),
           "build_s": build.cpu, "equilibrium_s": runs[k][3], "iterations": it,
           "newton_iter_s": per_it[k], "newton_iter_runs_s": per_it, "newton_iter_wall_s": runs[k][1],
           "factor_s": float(np.median(fac_cpu)), "factor_min_s": min(fac_cpu), "factor_max_s": max(fac_cpu),
           "factorisations_timed": len(fac_cpu), "factor_wall_s": float(np.median(fac_wall)),
           "steady_iteration": steady, "steady_iter_s": sum(steady.values()), "terms_s": terms,
           "per_iteration_wall": {k: tm[k] / it for k in ("assembly", "factor", "solve", "line_search")}}
    if with_adjoint:
        m = rf.metrics(state)
        out["cobb_deg"], out["total_force_N"] = m["cobb_deg"], m["total_force_N"]
        p0 = model.system.parameters.copy()
        K = len(p0) // 2
        fwd, adj, its, fw, aw = [], [], [], [], []
        for k, dp in ((K, 1e-3), (K + 1, -1e-3), (1, 2e-3)):  # e_1, e_2 by 1 mm; s_2 by 0.2 %
            p = p0.copy()
            p[k] += dp
            with Clock() as f:
                state, info = rf.equilibrium.solve(p)
            with Clock() as a:
                rf.gradient(state)
            fwd.append(f.cpu), adj.append(a.cpu), fw.append(f.wall), aw.append(a.wall)
            its.append(info.iterations)
        r = [a / f for a, f in zip(adj, fwd)]
        out.update(forward_warm_s=float(np.median(fwd)), forward_warm_iterations=its,
                   adjoint_s=float(np.median(adj)), adjoint_over_forward=float(np.median(r)),
                   adjoint_over_forward_range=[min(r), max(r)], forward_warm_wall_s=float(np.median(fw)),
                   adjoint_wall_s=float(np.median(aw)))
    out["peak_rss_gb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 ** 2
    return out


def term_costs(sysm, state, model):
    """CPU seconds per energy term at the equilibrium (value+gradient, then the exact element
    Hessians: for a term whose blocks a compiled loop sums straight into the assembly, that loop,
    into a scratch buffer): the braced scene's contact cost shown beside the tissue's. Medians
    of 7."""
    A = sysm.assembler
    fr = sysm.Q.update(state)
    scratch = np.zeros(A._pair_size)
    out = {}
    for term in sysm.terms:
        g, h = [], []
        for _ in range(7):
            with Clock() as a:
                tev = term.evaluate(fr.Y, state, gradient=True)
            with Clock() as b:
                for H in term.hessian(tev, fr.Y, state, False):
                    if isinstance(H, Scatter):
                        H.add(scratch, A.plan(H.Q, H.key, (H.a, H.b)).flat, A.lower.trash)
            g.append(a.cpu), h.append(b.cpu)
        out[term.name] = {"gradient": float(np.median(g)), "hessian": float(np.median(h))}
    return out


def child_optimize(path, method, steps):
    """`optimize` as the CLI runs it (cold start from rest), capped at `steps` L-BFGS iterations.
    method: adjoint, fd (perturbed designs solved fresh, the default) or fdwarm (warm FD)."""
    fd_solve = "warm" if method == "fdwarm" else "fresh"
    method = "fd" if method == "fdwarm" else method
    # both gradients drive the same optimiser, the paper's L-BFGS-B on L (`auto` would give the
    # adjoint the epigraph form and FD L-BFGS-B: a comparison of optimisers, not of gradients)
    model = _load(path, ["optimizer.cobb=fixed_ends"] + ([f"optimizer.max_iterations={steps}"] if steps else []))
    cfg, b = model.cfg, model.brace
    rf = ReducedObjective(model, optimizer_settings(cfg))
    ev = rf.equilibrium
    clock = Clock()
    try:
        with clock:
            res = optimize(rf, b["design_initial"], b["design_bounds"], method, cfg["optimizer"],
                           cfg["gradient"]["fd_eps"], cfg["gradient"]["fd_scheme"], fd_solve=fd_solve)
    except BraceError as exc:  # reported, not hidden: the ratio is then missing
        return {"failed": str(exc), "cpu_s": clock.cpu, "wall_s": clock.wall, "solves": ev.solves,
                "newton_iterations": ev.newton_iterations}
    return {"cpu_s": clock.cpu, "wall_s": clock.wall, "steps": res["steps"], "evaluations": res["evaluations"],
            "solves": res["solves"], "newton_iterations": ev.newton_iterations, "message": res["message"],
            "objective": float(res["history"][-1, 0]), "design_size": int(len(b["design_initial"]))}


def child_per_evaluation(path, repeats=3):
    """One design evaluation with the adjoint and with fresh FD gradients, at designs a small
    step from the initial one (each warm from the previous equilibrium, as in the optimiser):
    median CPU seconds of `repeats` each (module doc)."""
    model = _load(path)
    cfg, b = model.cfg, model.brace
    g = cfg["gradient"]
    rf = ReducedObjective(model, optimizer_settings(cfg))
    p0 = np.asarray(b["design_initial"], float)
    span = b["design_bounds"][:, 1] - b["design_bounds"][:, 0]
    rf(p0)  # the start: not timed
    rng = np.random.default_rng(0)
    times = {"adjoint": [], "fd": []}
    for k in range(repeats):
        for method in ("adjoint", "fd"):
            p = p0 + 0.01 * span * rng.uniform(-1, 1, len(p0))
            start = rf.equilibrium.state
            with Clock() as c, adjoint_tolerance(rf, cfg["optimizer"], method):  # the optimiser's solves
                L = rf(p)
                state, ends = rf.point
                if method == "adjoint":
                    rf.gradient(state, ends, corrected=True)
                else:
                    DesignProblem(rf, "fd", g["fd_eps"], g["fd_scheme"], "fresh").fd_gradient(p, L, ends, state, start)
            times[method].append(c.cpu)
    med = {m: float(np.median(v)) for m, v in times.items()}
    return {"parameters": int(len(p0)), "adjoint_cpu_s": med["adjoint"], "fd_cpu_s": med["fd"],
            "ratio": med["fd"] / med["adjoint"], "runs_cpu_s": times}


def fd_per_parameter(args, tmp, out, absolute, t_all):
    """4. FD/adjoint per evaluation against the number of parameters (K = 3, 6, 12, 24)."""
    rows = []
    for K in (3, 6, 12, 24):
        bf = tmp / f"brace_K{K}.h5"
        if not bf.exists():
            cli("init-brace", tmp / "mesh_default.h5", "-o", bf, "--set", f"design.n_heights={K}")
        r = child("per_evaluation", bf)
        rows.append(r)
        out[f"fd_over_adjoint_per_evaluation_P{r['parameters']}"] = r["ratio"]
        print(f"[{time.perf_counter() - t_all:6.0f} s] P={r['parameters']:2d}: one evaluation adjoint "
              f"{r['adjoint_cpu_s']:.2f} s, fd {r['fd_cpu_s']:.2f} s CPU: {r['ratio']:.1f}x", flush=True)
    P = np.array([r["parameters"] for r in rows], float)
    y = np.array([r["ratio"] for r in rows])
    slope, icpt = np.polyfit(P, y, 1)
    out["fd_over_adjoint_per_parameter"] = float(slope)
    out["fd_over_adjoint_per_evaluation_linearity"] = float(1 - np.sum((y - (slope * P + icpt)) ** 2)
                                                            / np.sum((y - y.mean()) ** 2))
    absolute["fd_per_parameter"] = {"rows": rows, "intercept": float(icpt)}


# -- the benchmark ------------------------------------------------------------------------------
def fmt_goal(key, value):
    if key not in GOALS or value is None:
        return ""
    op, g = GOALS[key]
    ok = value <= g if op == "<=" else value >= g
    return f"goal {op} {g:g}: {'met' if ok else 'NOT met'}"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=str(ROOT / "results/bench.json"))
    ap.add_argument("--fd-steps", type=int, default=5, help="L-BFGS iterations of the FD/adjoint comparison")
    ap.add_argument("--quick", action="store_true", help="skip the 50k and 100k meshes and K=12")
    ap.add_argument("--only", choices=["newton", "per-parameter"],
                    help="newton: only the default mesh's Newton iteration keys; per-parameter: only the "
                         "FD/adjoint cost per evaluation against the number of parameters")
    ap.add_argument("--child", nargs="+", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        kind, *rest = args.child
        if kind == "engine":
            res = child_engine(rest[0], rest[1] == "1")
        elif kind == "per_evaluation":
            res = child_per_evaluation(rest[0])
        else:
            res = child_optimize(rest[0], rest[1], int(rest[2]))
        print(json.dumps(res))
        return
    out, absolute = {}, {}
    t_all = time.perf_counter()
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        if args.only == "per-parameter":
            cli("mesh", ROOT / "subjects/S1.yaml", "-o", tmp / "mesh_default.h5")
            fd_per_parameter(args, tmp, out, absolute, t_all)
            return finish(args, out, absolute, t_all)
        rows = mesh_sweep(args, tmp, out, absolute, t_all)
        if args.only == "newton":
            return finish(args, out, absolute, t_all)
        sweep_slopes(rows, out, absolute)
        optimize_cli(tmp, out, absolute, t_all)
        fd_against_adjoint(args, tmp, out, absolute, t_all)
        fd_per_parameter(args, tmp, out, absolute, t_all)
    return finish(args, out, absolute, t_all)


def mesh_sweep(args, tmp, out, absolute, t_all):
    """1. The mesh sweep: Newton iteration vs factorisation at every size (the default mesh's
    keys, and its adjoint unless --only newton); the sweep's rows."""
    subject = ROOT / "subjects/S1.yaml"
    sweep = [s for s in SWEEP if not (args.quick and s[0] in ("50k", "100k"))]
    if args.only == "newton":
        sweep = [s for s in SWEEP if s[0] == "default"]
    rows = []
    for label, extra in sweep:
        t_mesh = cli("mesh", subject, "-o", tmp / f"mesh_{label}.h5", *extra)
        cli("init-brace", tmp / f"mesh_{label}.h5", "-o", tmp / f"brace_{label}.h5")
        r = child("engine", tmp / f"brace_{label}.h5", int(label == "default" and args.only is None))
        r["label"], r["mesh_s"] = label, t_mesh
        rows.append(r)
        print(f"[{time.perf_counter() - t_all:6.0f} s] {label:>7s}: {r['tets']:6d} tets, {r['dofs']:6d} DoFs: "
              f"equilibrium {r['equilibrium_s']:.2f} s CPU / {r['iterations']} it = "
              f"{1e3 * r['newton_iter_s']:.1f} ms per "
              f"iteration (runs {', '.join(f'{1e3 * t:.1f}' for t in r['newton_iter_runs_s'])}; wall "
              f"{1e3 * r['newton_iter_wall_s']:.1f}); factorisation {1e3 * r['factor_s']:.1f} ms "
              f"({1e3 * r['factor_min_s']:.1f}-{1e3 * r['factor_max_s']:.1f}; "
              f"wall {1e3 * r['factor_wall_s']:.1f}); "
              f"peak RSS {r['peak_rss_gb']:.2f} GB",
              flush=True)
    absolute["sweep"] = rows
    dflt = next(r for r in rows if r["label"] == "default")
    terms = dflt["terms_s"]
    print("         default mesh, cost per term at the equilibrium (ms CPU, value+gradient / Hessian): "
          + "; ".join(f"{k} {1e3 * v['gradient']:.1f} / {1e3 * v['hessian']:.1f}" for k, v in terms.items()),
          flush=True)
    out["newton_iter_over_factor"] = dflt["steady_iter_s"] / dflt["factor_s"]
    out["newton_iter_over_factor_cold"] = dflt["newton_iter_s"] / dflt["factor_s"]
    absolute["steady_iteration_s"] = dflt["steady_iteration"]
    absolute["newton_iter_s"], absolute["factor_s"] = dflt["newton_iter_s"], dflt["factor_s"]
    absolute["newton_iter_wall_s"], absolute["factor_wall_s"] = dflt["newton_iter_wall_s"], dflt["factor_wall_s"]
    absolute["newton_iter_split_wall_s"] = dflt["per_iteration_wall"]
    absolute["tets"], absolute["dofs"], absolute["hessian_nnz"] = dflt["tets"], dflt["dofs"], dflt["nnz"]
    if args.only != "newton":
        out["adjoint_over_forward"] = dflt["adjoint_over_forward"]
        for k in ("adjoint_over_forward_range", "forward_warm_s", "forward_warm_iterations", "adjoint_s",
                  "forward_warm_wall_s", "adjoint_wall_s", "cobb_deg", "total_force_N"):
            absolute[k] = dflt[k]
    return rows


def sweep_slopes(rows, out, absolute):
    """The Newton iteration's (and the factorisation's) growth with the mesh; peak RSS at 100k."""
    x = np.log([r["tets"] for r in rows])
    y = np.log([r["newton_iter_s"] for r in rows])
    out["newton_iter_slope"] = float(np.polyfit(x, y, 1)[0])
    absolute["newton_iter_slope_tets"] = [rows[0]["tets"], rows[-1]["tets"]]
    absolute["factor_slope"] = float(np.polyfit(x, np.log([r["factor_s"] for r in rows]), 1)[0])
    big = [r for r in rows if r["label"] == "100k"]
    out["peak_rss_gb_100k"] = big[0]["peak_rss_gb"] if big else None
    if big:
        absolute["tets_100k"] = big[0]["tets"]


def optimize_cli(tmp, out, absolute, t_all):
    """2. Optimisation: adjoint at the default settings, via the CLI."""
    cli("simulate", tmp / "brace_default.h5", "-o", tmp / "sim.h5")
    out["optimize_wall_s"], opt_cpu = cli("optimize", tmp / "sim.h5", "-o", tmp / "opt.h5", "--gradient", "adjoint",
                                          cpu=True)
    with h5py.File(tmp / "opt.h5") as f:
        o = f["optimization"].attrs
        absolute["optimize"] = {"steps": int(o["steps"]), "evaluations": int(o["evaluations"]), "cpu_s": opt_cpu,
                                "cobb": str(o["cobb"]),
                                "message": str(o["message"]),
                                "in_process_wall_s": float(o["wall_s"]),
                                "cobb_deg": float(f["metrics"].attrs["cobb_deg"]),
                                "total_force_N": float(f["metrics"].attrs["total_force_N"])}
    print(f"[{time.perf_counter() - t_all:6.0f} s] optimize (adjoint, CLI): {out['optimize_wall_s']:.1f} s "
          f"({opt_cpu:.1f} s CPU), "
          f"{absolute['optimize']['steps']} steps, {absolute['optimize']['evaluations']} evaluations", flush=True)


def _describe_run(r):
    if "failed" in r:
        return f"FAILED after {r['cpu_s']:.1f} s: {r['failed']}"
    return f"{r['cpu_s']:.1f} s CPU, {r['wall_s']:.1f} wall ({r['evaluations']} evaluations, {r['solves']} solves)"


def fd_against_adjoint(args, tmp, out, absolute, t_all):
    """3. FD vs adjoint optimisation for K = 3, 6, 12 heights."""
    absolute["fd_vs_adjoint"] = {}
    for K in ((3, 6) if args.quick else (3, 6, 12)):
        bf = tmp / f"brace_K{K}.h5"
        cli("init-brace", tmp / "mesh_default.h5", "-o", bf, "--set", f"design.n_heights={K}")
        # the adjoint optimisation takes ~2 s, so one hiccup of a shared host (0.3 s) moves the
        # ratio by 15 %: it runs three times and the median run counts; FD (17-200 s) once
        runs = sorted((child("optimize", bf, "adjoint", args.fd_steps) for _ in range(3)),
                      key=lambda r: r["cpu_s"])
        a = runs[1]
        f_ = child("optimize", bf, "fd", args.fd_steps)
        w = child("optimize", bf, "fdwarm", args.fd_steps)
        absolute["fd_vs_adjoint"][f"K{K}"] = {"adjoint": a, "fd": f_, "fd_warm": w,
                                              "adjoint_runs_cpu_s": [r["cpu_s"] for r in runs]}
        for variant, r in (("fd", f_), ("fd_warm", w)):
            ok = "failed" not in a and "failed" not in r
            out[f"{variant}_over_adjoint_K{K}"] = r["cpu_s"] / a["cpu_s"] if ok else None
            if ok:  # the cost of one value-and-gradient, FD over adjoint (the K scaling itself)
                absolute["fd_vs_adjoint"][f"K{K}"][f"{variant}_per_evaluation_ratio"] = \
                    (r["cpu_s"] / r["evaluations"]) / (a["cpu_s"] / a["evaluations"])
        ratio = lambda key: f" = {out[key]:.2f}" if out[key] is not None else ""  # noqa: E731
        adjoint_runs = ", ".join(f"{r['cpu_s']:.2f}" for r in runs)
        print(f"[{time.perf_counter() - t_all:6.0f} s] K={K:2d}: adjoint {_describe_run(a)} (median of "
              f"{adjoint_runs} s); fd (fresh) {_describe_run(f_)}{ratio(f'fd_over_adjoint_K{K}')}; "
              f"fd (warm) {_describe_run(w)}{ratio(f'fd_warm_over_adjoint_K{K}')}", flush=True)


def finish(args, out, absolute, t_all):
    absolute["bench_wall_s"] = time.perf_counter() - t_all
    absolute["machine"] = {"cpus": os.cpu_count(), "loadavg_at_end": list(os.getloadavg())}
    result = dict(out)
    result["absolute"] = absolute
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    print()
    A = absolute
    st = A.get("steady_iteration_s", {})
    beside = {} if not st else {
        "newton_iter_over_factor": f"iteration at the equilibrium {1e3 * sum(st.values()):.1f} ms = "
                                   + " + ".join(f"{k} {1e3 * v:.1f}" for k, v in st.items())
                                   + f" / factorisation {1e3 * A['factor_s']:.1f} ms CPU ({A['tets']} tets, "
                                   f"{A['dofs']} DoFs)",
        "newton_iter_over_factor_cold": f"mean iteration of the braced solve from rest "
                                        f"{1e3 * A['newton_iter_s']:.1f} ms CPU "
                                        f"(PSD iterations included; wall "
                                        f"{1e3 * A['newton_iter_wall_s']:.1f} / {1e3 * A['factor_wall_s']:.1f})",
    }
    if args.only is None:
        beside.update({
            "adjoint_over_forward": f"adjoint {1e3 * A['adjoint_s']:.1f} ms / warm forward "
                                    f"{1e3 * A['forward_warm_s']:.0f} ms CPU "
                                    f"(range {A['adjoint_over_forward_range'][0]:.3f}-"
                                    f"{A['adjoint_over_forward_range'][1]:.3f}; "
                                    f"wall {1e3 * A['adjoint_wall_s']:.1f} / {1e3 * A['forward_warm_wall_s']:.0f})",
            "optimize_wall_s": f"{A['optimize']['steps']} steps ({A['optimize']['cobb']}), "
                               f"{A['optimize']['evaluations']} evaluations, "
                               f"{A['optimize']['cpu_s']:.1f} s CPU",
            "newton_iter_slope": f"tets {A['newton_iter_slope_tets'][0]}-{A['newton_iter_slope_tets'][1]}; "
                                 f"factorisation alone {A['factor_slope']:.2f}",
            "peak_rss_gb_100k": f"{A.get('tets_100k', '-')} tets",
        })
    for K, v in A.get("fd_vs_adjoint", {}).items():
        for variant in ("fd", "fd_warm"):
            r = v[variant]
            beside[f"{variant}_over_adjoint_{K}"] = (
                f"{variant} {r['cpu_s']:.1f} s / adjoint {v['adjoint']['cpu_s']:.1f} s CPU (at most {args.fd_steps} "
                f"L-BFGS iterations each; {r['solves']} / {v['adjoint']['solves']} equilibria; per evaluation "
                f"{v.get(variant + '_per_evaluation_ratio', float('nan')):.2f})")
    for k, v in out.items():
        val = "-" if v is None else f"{v:.3f}"
        print(f"{k:26s} {val:>9s}   {beside.get(k, '')}   {fmt_goal(k, v)}")
    print(f"\nwrote {args.out} ({A['bench_wall_s']:.0f} s)")


if __name__ == "__main__":
    main()
