"""Smoothness of L(p) and of the contact force (docs/contact.md "Smoothness"), measured through
complete equilibria.

    .venv/bin/python benchmarks/smoothness.py fd   --work DIR [--subjects S1 S2 ...] [--jobs 2]
    .venv/bin/python benchmarks/smoothness.py scan --work DIR [--subjects S1 ...]

`fd`: on every subject (its brace.h5 made in DIR/<S>/ by `brace mesh` + `brace init-brace` if
missing), at p0 and at one random interior design, dL/dp of `brace simulate --gradient` against
central differences of fresh, independent `brace simulate` runs (one process each) at steps
1e-3, 1e-4, 1e-5 (scale) paired with 1e-4, 1e-5, 1e-6 m (eccentricity); all at
`solver.tolerance_N=1e-8`. Reports per step the relative error ‖fd − adjoint‖ / ‖adjoint‖ and
the largest component error over ‖adjoint‖_∞; goals: ≤ 1e-4 at the best step, ≤ 1e-3 at every
step.

`scan`: 21 designs 0.2 mm apart in each e_k (0.002 in each s_k) about p0, full equilibria (warm,
in one process, 1e-8 N), total force and L: the largest second difference of the force (goal
≤ 1e-3 N) and of L, and the number of sign changes of the first differences (a monotone
stretch has none; an extremum inside the scan is one).

Both write JSON to DIR/smoothness_<mode>.json.
"""
import argparse
import json
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import h5py
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
BRACE = str(ROOT / ".venv/bin/brace")
TIGHT = ["--set", "solver.tolerance_N=1e-8"]
STEPS = [(1e-3, 1e-4), (1e-4, 1e-5), (1e-5, 1e-6)]  # (scale, eccentricity)


def run(*args):
    r = subprocess.run([BRACE, "-q", *map(str, args)], capture_output=True, text=True, cwd=ROOT)
    if r.returncode:
        raise SystemExit(f"brace {' '.join(map(str, args))} failed: {r.stderr}")


def brace_file(work, subject):
    d = Path(work) / subject
    d.mkdir(parents=True, exist_ok=True)
    if not (d / "brace.h5").exists():
        run("mesh", ROOT / f"subjects/{subject}.yaml", "-o", d / "mesh.h5")
        run("init-brace", d / "mesh.h5", "-o", d / "brace.h5")
    return d / "brace.h5"


def simulate(brace, p, out, gradient=False):
    run("simulate", brace, "-o", out, f"--design={','.join(f'{v:.17g}' for v in p)}", *TIGHT,
        *(["--gradient"] if gradient else []))
    with h5py.File(out) as f:
        L = float(f["metrics"].attrs["objective"])
        g = f["state/gradient"][()] if gradient else None
    Path(out).unlink()
    return L, g


def interior_design(brace, seed):
    with h5py.File(brace) as f:
        b = f["brace/design_bounds"][()]
    rng = np.random.default_rng(seed)
    return b[:, 0] + (b[:, 1] - b[:, 0]) * rng.uniform(0.3, 0.7, len(b))


def fd_check(work, subject, jobs):
    brace = brace_file(work, subject)
    with h5py.File(brace) as f:
        p0 = f["brace/design_initial"][()]
    K = len(p0) // 2
    rows = []
    for name, p in (("p0", p0), ("interior", interior_design(brace, sum(map(ord, subject))))):
        tmp = Path(work) / subject / "fd"
        tmp.mkdir(exist_ok=True)
        t0 = time.perf_counter()
        L0, g = simulate(brace, p, tmp / "grad.h5", gradient=True)
        jobs_list = []
        for si, (hs, he) in enumerate(STEPS):
            for k in range(2 * K):
                h = hs if k < K else he
                for sign in (1, -1):
                    q = p.copy()
                    q[k] += sign * h
                    jobs_list.append((si, k, sign, h, q, tmp / f"s{si}_{k}_{'p' if sign > 0 else 'm'}.h5"))
        with ThreadPoolExecutor(jobs) as ex:
            Ls = list(ex.map(lambda j: simulate(brace, j[4], j[5])[0], jobs_list))
        fd = np.zeros((len(STEPS), 2 * K))
        for (si, k, sign, h, _, _), L in zip(jobs_list, Ls):
            fd[si, k] += sign * L / (2 * h)
        err = np.linalg.norm(fd - g, axis=1) / np.linalg.norm(g)
        comp = np.abs(fd - g).max(axis=1) / np.abs(g).max()
        rows.append({"subject": subject, "design": name, "p": p.tolist(), "L": L0, "adjoint": g.tolist(),
                     "fd": fd.tolist(), "steps": STEPS, "relative_error": err.tolist(),
                     "component_error": comp.tolist(), "wall_s": time.perf_counter() - t0})
        print(f"{subject} {name:8s} L={L0:.6f} |g|={np.linalg.norm(g):.3g}  rel. error per step "
              + "  ".join(f"{e:.1e}" for e in err) + "  (component/‖g‖∞: " + "  ".join(f"{e:.1e}" for e in comp)
              + f")  best {err.min():.1e} {'ok' if err.min() <= 1e-4 and err.max() <= 1e-3 else 'NOT met'}",
              flush=True)
    return rows


def scan(work, subject, n=21):
    from brace_cli.design.objective import ReducedObjective  # noqa: PLC0415 (only the scan needs the engine: ~1 s)
    from brace_cli.stages.engine import model_of  # noqa: PLC0415 (as above)

    brace = brace_file(work, subject)
    model = model_of(brace, overrides={"solver.tolerance_N": 1e-8})
    rf = ReducedObjective(model)
    p0 = model.brace["design_initial"].astype(float)
    K = len(p0) // 2
    out = []
    for k in range(2 * K):
        h = 0.002 if k < K else 2e-4
        F, L = [], []
        for j in range(n):
            p = p0.copy()
            p[k] += (j - n // 2) * h
            L.append(rf(p))
            F.append(rf.metrics(rf.point[0])["total_force_N"])
        F, L = np.array(F), np.array(L)
        dF, dL = np.diff(F), np.diff(L)
        flips = lambda d: int(np.sum(np.sign(d[1:]) != np.sign(d[:-1])))  # noqa: E731
        row = {"subject": subject, "parameter": k, "step": h, "force_N": F.tolist(), "L": L.tolist(),
               "max_d2_force_N": float(np.abs(np.diff(F, 2)).max()), "max_d2_L": float(np.abs(np.diff(L, 2)).max()),
               "max_d1_force_N": float(np.abs(dF).max()), "force_flips": flips(dF), "L_flips": flips(dL),
               "d2_force_sign_changes": flips(np.diff(F, 2))}
        out.append(row)
        name = f"s{k + 1}" if k < K else f"e{k - K + 1}"
        print(f"{subject} {name}: force {F.min():.2f}-{F.max():.2f} N, max|Δ²F| {row['max_d2_force_N']:.1e} N "
              f"(max|ΔF| {row['max_d1_force_N']:.2f}), sign changes of ΔF {row['force_flips']}, "
              f"of ΔL {row['L_flips']}; max|Δ²L| {row['max_d2_L']:.1e}", flush=True)
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("mode", choices=["fd", "scan"])
    ap.add_argument("--work", required=True)
    ap.add_argument("--subjects", nargs="+", default=["S1", "S2", "S3", "S4", "S5"])
    ap.add_argument("--jobs", type=int, default=2)
    a = ap.parse_args()
    rows = []
    for s in a.subjects:
        rows += fd_check(a.work, s, a.jobs) if a.mode == "fd" else scan(a.work, s)
    path = Path(a.work) / f"smoothness_{a.mode}.json"
    path.write_text(json.dumps(rows, indent=1))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
