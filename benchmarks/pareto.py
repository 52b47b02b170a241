"""The Pareto front's claims on the shipped subjects (docs/objective.md, "The Pareto front"):

per subject, from its sim.h5: one adjoint optimisation at the default λ (`bc.optimize`, timed),
then `bc.pareto` (9 points, timed; written to WORK/<id>/pareto.h5), back to back on the same
machine. Reports per subject: the time ratio front / one optimisation (wall and CPU time of
this process; on a shared machine the CPU ratio is the one to read), whether the Cobb angle is
non-increasing as the total force rises along the front and as L's contact measure L_contact
(= ∫p² dS, what the front trades) rises (each with the largest rise), and where the
default-λ optimum lies against the front (its L at λ0 against the front's point at λ0, and its
Cobb angle against the front's piecewise-linear Cobb(force) at its force).

    python benchmarks/pareto.py --work work --out results/pareto_bench.json [--set pareto.gtol=5e-3]
"""
import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

import brace_cli as bc


def front_checks(front, opt):
    """Monotonicity and the default-λ optimum against the front (module doc)."""
    lam_rows = np.array([k == "lambda" for k in front["kind"]])
    F, C = np.asarray(front["force_N"])[lam_rows], np.asarray(front["cobb_deg"])[lam_rows]
    order = np.argsort(F)
    rises = np.diff(C[order])
    m = opt.metrics
    k = int(front["attrs"]["default_index"])
    cobb_on_front = float(np.interp(m["total_force_N"], F[order], C[order]))
    # the front trades Ψ against L's own contact measure, L_contact = ∫p² dS (docs/objective.md):
    # with the paper's L, L_contact = (L − (Ψ/Ψ0)²)/λ, and Ψ is non-increasing in it at exact optima;
    # the total force, a different measure, can dip where the pressure concentrates
    lam = np.asarray(front["lambda"])[lam_rows]
    Lc = (np.asarray(front["objective"])[lam_rows] - (C / m["cobb_rest_deg"]) ** 2) / lam
    rises_c = np.diff(C[np.argsort(Lc)])
    # non-increasing to a micro-degree (the optimiser's round-off)
    return {"cobb_non_increasing": bool(np.all(rises <= 1e-6)), "largest_cobb_rise_deg": float(max(rises.max(), 0.0)),
            "cobb_non_increasing_in_L_contact": bool(np.all(rises_c <= 1e-6)),
            "largest_cobb_rise_in_L_contact_deg": float(max(rises_c.max(), 0.0)), "front_L_contact": Lc.tolist(),
            "front_force_N": F.tolist(), "front_cobb_deg": C.tolist(),
            "opt_cobb_deg": m["cobb_deg"], "opt_force_N": m["total_force_N"], "opt_L": m["objective"],
            "front_L_at_lambda0": float(front["objective"][k]),
            "L_relative_difference": float((m["objective"] - front["objective"][k]) / front["objective"][k]),
            "cobb_above_front_deg": float(m["cobb_deg"] - cobb_on_front)}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", default="work")
    ap.add_argument("--out", default="results/pareto_bench.json")
    ap.add_argument("--subjects", default="S1,S2,S3,S4,S5")
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    ap.add_argument("--suffix", default="")
    a = ap.parse_args(argv)
    out = {}
    # warm-up, not timed: the compiled kernels load from numba's cache once per process (~1-2 s)
    bc.optimize(Path(a.work) / a.subjects.split(",")[0] / "sim.h5", overrides=["optimizer.max_iterations=1"])
    for sid in a.subjects.split(","):
        sim = Path(a.work) / sid / "sim.h5"
        t0, c0 = time.perf_counter(), time.process_time()
        opt = bc.optimize(sim)
        t_opt, c_opt = time.perf_counter() - t0, time.process_time() - c0
        t0, c0 = time.perf_counter(), time.process_time()
        pf = bc.pareto(sim, overrides=a.overrides)
        t_front, c_front = time.perf_counter() - t0, time.process_time() - c0
        pf.save(Path(a.work) / sid / f"pareto{a.suffix}.h5")
        r = {"optimize_s": t_opt, "optimize_steps": int(opt.optimization["attrs"]["steps"]), "pareto_s": t_front,
             "ratio": t_front / t_opt, "optimize_cpu_s": c_opt, "pareto_cpu_s": c_front,
             "ratio_cpu": c_front / c_opt, "points": len(pf.pareto["kind"]),
             "steps": [int(s) for s in pf.pareto["steps"]]} | front_checks(pf.pareto, opt)
        out[sid] = r
        print(f"{sid}: optimize {t_opt:.1f} s, front {t_front:.1f} s ({r['ratio']:.2f}x wall, "
              f"{r['ratio_cpu']:.2f}x CPU), Cobb non-increasing in the force "
              f"{r['cobb_non_increasing']} (largest rise {r['largest_cobb_rise_deg']:.3f} deg), in L_contact "
              f"{r['cobb_non_increasing_in_L_contact']} ({r['largest_cobb_rise_in_L_contact_deg']:.3f} deg), "
              f"L(opt)/L(front at "
              f"lambda0) - 1 = {r['L_relative_difference']:.2e}, Cobb above front {r['cobb_above_front_deg']:.3f} deg",
              flush=True)
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
