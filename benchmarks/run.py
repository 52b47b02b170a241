"""Benchmarks (not tests): ratios measured in one run, absolute figures beside them.

    .venv/bin/python benchmarks/run.py --out results/bench.json [--quick]

* mesh: wall time and peak memory of `brace mesh` on S1 at the default and a fine setting
  (each in a subprocess, so peak RSS is the stage's own).
* engine: one Newton iteration of the braced S1 scene at the default mesh, split into
  assembly / factorisation / solve, and its ratio to one CHOLMOD numeric factorisation
  (`newton_iter_over_factor`); the contact term's share of assembly.
* adjoint: adjoint gradient time / a warm-started forward solve after a small design change
  (`adjoint_over_forward`).
"""
import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def run_stage(args):
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-c", "from brace_cli.cli import main; main()", "-q", *map(str, args)],
                       cwd=ROOT, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if r.returncode:
        raise SystemExit(f"stage failed: {' '.join(map(str, args))}\n{r.stderr}")
    peak_gb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024 ** 2
    return wall, peak_gb


def bench_mesh(tmp, out, fine_volume):
    import h5py
    for label, extra in (("default", []), ("fine", ["--set", f"mesh.max_volume_m3={fine_volume}"])):
        path = tmp / f"mesh_{label}.h5"
        wall, peak = run_stage(["mesh", ROOT / "subjects/S1.yaml", "-o", path, *extra])
        with h5py.File(path) as f:
            nt = len(f["tissue/tets"])
        out[f"mesh_{label}_tets"] = nt
        out[f"mesh_{label}_wall_s"] = round(wall, 3)
        out[f"mesh_{label}_peak_rss_gb_upto"] = round(peak, 3)  # max over children so far
        print(f"mesh {label}: {nt} tets, {wall:.2f} s, peak RSS <= {peak:.2f} GB")
    return tmp / "mesh_default.h5"


def bench_engine(tmp, out, mesh):
    from brace_cli.commands.common import resolve_config
    from brace_cli.newton import Factorizer
    from brace_cli.objective import Evaluator
    from brace_cli.simulation import model_from_file
    from brace_cli.stagefile import open_stage
    run_stage(["init-brace", mesh, "-o", tmp / "brace.h5"])
    with open_stage(tmp / "brace.h5", ("brace",)) as f:
        cfg = resolve_config(None, (), f.attrs["config_yaml"])
        model = model_from_file(f, cfg)
    ev = Evaluator(model)
    state, info = ev.equilibrium()
    sysm = model.system
    # one Newton iteration at the equilibrium, timed piece by piece (median of 5)
    t_asm, t_fac, t_sol, t_grad, t_contact = [], [], [], [], []
    for _ in range(5):
        t0 = time.perf_counter()
        e = sysm.evaluate(state, gradient=True, hessian=True, project=False)
        t1 = time.perf_counter()
        F = sysm.factorizer.factor(e["hessian"])
        t2 = time.perf_counter()
        F(e["grad"])
        t3 = time.perf_counter()
        sysm.evaluate(state, gradient=True)  # one line-search trial
        t4 = time.perf_counter()
        Y = sysm.Q.update(state)[0]
        model.contact.evaluate(Y, state, True, True, False)
        t5 = time.perf_counter()
        t_asm.append(t1 - t0); t_fac.append(t2 - t1); t_sol.append(t3 - t2); t_grad.append(t4 - t3)
        t_contact.append(t5 - t4)
    med = lambda a: float(np.median(a))
    it = med(t_asm) + med(t_fac) + med(t_sol) + med(t_grad)
    out.update(newton_iter_s=round(it, 4), assembly_s=round(med(t_asm), 4), factor_s=round(med(t_fac), 4),
               solve_s=round(med(t_sol), 4), line_search_eval_s=round(med(t_grad), 4),
               contact_assembly_s=round(med(t_contact), 4), newton_iter_over_factor=round(it / med(t_fac), 2),
               dofs=int(model.layout.n), hessian_nnz=int(sysm.pattern.nnz), tets=int(len(model.trunk.tets)))
    print(f"Newton iteration {it:.3f} s = assembly {med(t_asm):.3f} (contact {med(t_contact):.3f}) + factor "
          f"{med(t_fac):.3f} + solve {med(t_sol):.4f} + one line-search evaluation {med(t_grad):.3f}; "
          f"ratio to factorisation {it / med(t_fac):.2f} ({model.layout.n} DoFs, nnz {sysm.pattern.nnz})")
    # adjoint vs warm-started forward after a small design change
    p = model.brace_map.p.copy()
    p[len(p) // 2 + 1] += 1e-3
    t0 = time.perf_counter()
    state, info = ev.equilibrium(p)
    t_fwd = time.perf_counter() - t0
    t0 = time.perf_counter()
    ev.gradient(state)
    t_adj = time.perf_counter() - t0
    out.update(forward_warm_s=round(t_fwd, 3), forward_warm_iterations=int(info.iterations),
               adjoint_s=round(t_adj, 3), adjoint_over_forward=round(t_adj / t_fwd, 3))
    print(f"warm forward solve {t_fwd:.2f} s ({info.iterations} iterations), adjoint {t_adj:.2f} s: "
          f"ratio {t_adj / t_fwd:.3f}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=str(ROOT / "results/bench.json"))
    ap.add_argument("--fine-volume", default="4e-7", help="mesh.max_volume_m3 of the fine mesh (~50k tets)")
    args = ap.parse_args()
    out = {}
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        mesh = bench_mesh(tmp, out, args.fine_volume)
        bench_engine(tmp, out, mesh)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=2) + "\n")
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
