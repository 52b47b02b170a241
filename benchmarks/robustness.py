"""Numerical extremes (issue 8.2): run mesh -> init-brace -> simulate for each case, write a table.

    .venv/bin/python benchmarks/robustness.py [--out docs/robustness.md] [--only NAME ...] [--timeout S]

Every case is the real CLI in a subprocess (`python -m brace_cli.cli`), so an exit code, a
one-line error and a wall time are exactly what a user sees. A case *passes* when it either
converges (exit 0, residual <= solver.tolerance_N, no NaN/inf in any dataset or attribute of
the output) or stops with the non-convergence error (exit 5, one line naming the iteration
count or the failed line search, no output file). Anything else (another exit code, a
traceback, NaN in an output, a hang past --timeout) is a failure and is marked as such.

The cases change one thing of the default S1 scene at a time, through `--set` overrides
(the material and contact stiffness apply at `simulate`, the bounds of the tight brace at
`init-brace`, the mesh size at `mesh`), or a temporary subject YAML derived from
subjects/S1.yaml (5 and 60 degree curves). The table goes to docs/robustness.md together
with the notes on faults (SIGKILL, resumption, determinism) that this script also writes, so
the file is regenerated whole.
"""
import argparse
import math
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np
import yaml

from brace_cli.cli.testing import run_cli

ROOT = Path(__file__).resolve().parent.parent

FINE = ["--set", "mesh.max_volume_m3=3.5e-7"]          # ~57k tetrahedra on S1
COARSE = ["--set", "mesh.max_volume_m3=1e-3", "--set", "mesh.radius_edge_ratio=20",
          "--set", "mesh.min_dihedral_deg=0",
          "--set", "anatomy.skin.n_around=12", "--set", "anatomy.skin.n_levels=10",
          "--set", "anatomy.samples.vertebra_ring_points=3",
          "--set", "anatomy.ribs.sample_spacing_over_height=0.04",
          "--set", "anatomy.sternum.sample_spacing_over_height=0.04"]  # ~1.9k tetrahedra
TIGHT = "0.8,0.8,0.8,0,0,0"

REGIONS = ("outer_layer", "thoracic_cavity", "abdominal_cavity")
NEAR_INCOMPRESSIBLE = ("outer_layer", "abdominal_cavity")  # and `trunk`; the lungs keep their 0.34


def everywhere(key, value, regions=REGIONS):
    """--set pairs giving the `trunk` region and each of `regions` the material value `key`."""
    out = ["--set", f"tissue.{key}={value}"]
    for r in regions:
        out += ["--set", f"tissue.{r}.{key}={value}"]
    return out


# name: (settings shown in the table, subject edits, mesh args, init-brace args, simulate args)
CASES = [
    ("baseline", "default pipeline (calibrated regions)", {}, [], [], []),
    ("one region", "tissue.regions=[] (mesh), tissue.young_Pa=1e4: one homogenised material", {},
     ["--set", "tissue.regions=[]", "--set", "tissue.young_Pa=1e4"], [], []),
    ("soft lung region", "tissue.thoracic_cavity.young_Pa=300", {}, [], [],
     ["--set", "tissue.thoracic_cavity.young_Pa=300"]),
    ("soft lung, tight brace", "lungs 300 Pa + tight s=0.80 (below)", {}, [],
     ["--set", "brace.scale_bounds=[0.8,1.1]"], [f"--design={TIGHT}", "--set", "tissue.thoracic_cavity.young_Pa=300"]),
    ("thick outer layer", "tissue.outer_layer.thickness_m=0.04 (mesh)", {},
     ["--set", "tissue.outer_layer.thickness_m=0.04"], [], []),
    ("E=1kPa", "young_Pa=1e3 in every region", {}, [], [], everywhere("young_Pa", "1e3")),
    ("E=1MPa", "young_Pa=1e6 in every region", {}, [], [], everywhere("young_Pa", "1e6")),
    ("nu=0.30", "poisson=0.30 in the near-incompressible regions", {}, [], [],
     everywhere("poisson", "0.30", NEAR_INCOMPRESSIBLE)),
    ("nu=0.499", "poisson=0.499 in every region", {}, [], [], everywhere("poisson", "0.499")),
    ("k_c=1e5", "contact.k_contact_N_per_m3=1e5", {}, [], [], ["--set", "contact.k_contact_N_per_m3=1e5"]),
    ("k_c=1e6", "contact.k_contact_N_per_m3=1e6", {}, [], [], ["--set", "contact.k_contact_N_per_m3=1e6"]),
    ("k_c=1e8", "contact.k_contact_N_per_m3=1e8", {}, [], [], ["--set", "contact.k_contact_N_per_m3=1e8"]),
    ("k_c=1e9", "contact.k_contact_N_per_m3=1e9", {}, [], [], ["--set", "contact.k_contact_N_per_m3=1e9"]),
    ("tight s=0.80", f"brace.scale_bounds=[0.8,1.1] (init-brace), --design={TIGHT}", {}, [],
     ["--set", "brace.scale_bounds=[0.8,1.1]"], [f"--design={TIGHT}"]),
    ("touches nothing", "brace.k_strap_N_per_m=0 (no strap pre-load)", {}, [], [],
     ["--set", "brace.k_strap_N_per_m=0"]),
    ("tight on soft", "tight s=0.80 as above + young_Pa=1e3 in every region", {}, [],
     ["--set", "brace.scale_bounds=[0.8,1.1]"], [f"--design={TIGHT}", *everywhere("young_Pa", "1e3")]),
    ("soft, incompressible, stiff contact", "young_Pa=1e3 and poisson=0.499 in every region, "
     "contact.k_contact_N_per_m3=1e9", {}, [], [],
     [*everywhere("young_Pa", "1e3"), *everywhere("poisson", "0.499"), "--set", "contact.k_contact_N_per_m3=1e9"]),
    ("iteration cap", "solver.max_iterations=3 (control: must stop with exit 5)", {}, [], [],
     ["--set", "solver.max_iterations=3"]),
    ("coarse mesh", "mesh.max_volume_m3=1e-3, radius_edge_ratio=20, min_dihedral_deg=0, skin 12x10, "
     "fewer bone samples", {}, COARSE, [], []),
    ("fine mesh", "mesh.max_volume_m3=3.5e-7", {}, FINE, [], []),
    ("Cobb 5 deg", "subject S1 with curve.cobb_deg=5", {"cobb_deg": 5.0}, [], [], []),
    ("Cobb 60 deg", "subject S1 with curve.cobb_deg=60", {"cobb_deg": 60.0}, [], [], []),
]


def run(args, timeout):
    """(exit code or "timeout", stderr, wall time) of the real CLI."""
    r = run_cli(*args, cwd=ROOT, timeout=timeout)
    return ("timeout" if r.timed_out else r.returncode), r.stderr, r.wall_s


def non_finite(path):
    """Names of datasets/attributes with NaN or inf (float data only), in the whole file."""
    bad = []

    def check(name, value):
        a = np.asarray(value)
        if a.dtype.kind in "fc" and not np.all(np.isfinite(a)):
            bad.append(name)

    with h5py.File(path) as f:
        objs = [("/", f)]
        f.visititems(lambda n, o: objs.append(("/" + n, o)))
        for name, obj in objs:
            if isinstance(obj, h5py.Dataset):
                check(name, obj[()])
            for k, v in obj.attrs.items():
                if k == "age_years":  # documented: NaN when the subject file gives no age
                    continue
                check(f"{name}@{k}", v)
    return bad


def subject_file(tmp, edits):
    if not edits:
        return ROOT / "subjects" / "S1.yaml"
    data = yaml.safe_load((ROOT / "subjects" / "S1.yaml").read_text())
    data["curve"].update(edits)
    data["id"] = "S1c%g" % edits["cobb_deg"]
    path = tmp / f"{data['id']}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def one_case(tmp, name, subj_edits, mesh_args, brace_args, sim_args, timeout, cache):
    """Runs the three stages (reusing the mesh/brace of identical earlier settings)."""
    row = {"case": name}
    key_mesh = (tuple(sorted(subj_edits.items())), tuple(mesh_args))
    key_brace = key_mesh + (tuple(brace_args),)
    d = tmp / "".join(c if c.isalnum() or c in "._-" else "_" for c in name)
    d.mkdir(parents=True, exist_ok=True)
    if key_mesh not in cache:
        mesh = d / "mesh.h5"
        code, err, wall = run(["-q", "mesh", subject_file(tmp, subj_edits), "-o", mesh, *mesh_args], timeout)
        if code != 0:
            return row | {"outcome": f"FAIL: mesh exit {code}: {last_line(err)}", "ok": False, "wall_s": wall}
        cache[key_mesh] = (mesh, wall)
    mesh, mesh_wall = cache[key_mesh]
    if key_brace not in cache:
        braced = d / "brace.h5"
        code, err, wall = run(["-q", "init-brace", mesh, "-o", braced, *brace_args], timeout)
        if code != 0:
            return row | {"outcome": f"FAIL: init-brace exit {code}: {last_line(err)}", "ok": False,
                          "wall_s": wall}
        cache[key_brace] = (braced, wall)
    braced, _ = cache[key_brace]
    with h5py.File(mesh) as f:
        row["tets"] = len(f["tissue/tets"])
    sim = d / "sim.h5"
    code, err, wall = run(["-q", "simulate", braced, "-o", sim, *sim_args], timeout)
    row["wall_s"] = wall
    lines = [l for l in err.strip().splitlines() if l]
    if code == 0:
        with h5py.File(sim) as f:
            m = dict(f["metrics"].attrs)
            tol = yaml.safe_load(f.attrs["config_yaml"])["solver"]["tolerance_N"]
        bad = non_finite(sim)
        row.update(iterations=int(m["newton_iterations"]), residual=float(m["residual_N"]),
                   cobb=f"{m['cobb_rest_deg']:.2f} -> {m['cobb_deg']:.2f}", force=float(m["total_force_N"]),
                   finite="yes" if not bad else "NO: " + ", ".join(bad[:3]))
        ok = float(m["residual_N"]) <= tol and not bad and not lines
        row["outcome"] = "converged" if ok else ("FAIL: " + ("residual above tolerance" if not bad else "NaN/inf")
                                                 + (f"; stderr: {lines[0]}" if lines else ""))
        row["ok"] = ok
    elif code == 5:
        one = len(lines) == 1 and "Traceback" not in err
        row["outcome"] = f"not converged (exit 5): {lines[-1] if lines else ''}" + ("" if one else " [NOT ONE LINE]")
        row["ok"] = one and not sim.exists()
        row["finite"] = "no output" if not sim.exists() else "OUTPUT WRITTEN"
    else:
        row["outcome"] = f"FAIL: exit {code}: {last_line(err)}"
        row["ok"] = False
    return row


def last_line(err):
    lines = [l for l in (err or "").strip().splitlines() if l]
    return lines[-1] if lines else ""


def fmt(v, spec):
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "–"
    return format(v, spec)


FAULT_NOTES = """\
## Faults: killed stages, resumption, determinism

* **Atomic stage files.** Every stage writes `NAME.h5.tmp`, flushes it to disk (`fsync`) and
  renames it to `NAME.h5` only when the whole stage succeeded (`io/atomic.py`); on any
  Python-level failure the `.tmp` is deleted. A stage killed with SIGKILL cannot clean up, so it
  may leave a stale `NAME.h5.tmp`, but never a `NAME.h5`. The next run opens the `.tmp` with
  mode `"w"` (truncate), so a stale or half-written `.tmp` does not disturb it (tested in
  `tests/test_faults.py`, which kills a real `brace` process and a writer in the middle of
  writing).
* **`make cohort` resumes.** `make` decides what to redo from the files that exist: since a
  killed stage leaves no target, the rerun redoes exactly that stage and everything after it,
  and keeps the finished stage files of earlier stages and other subjects. `.DELETE_ON_ERROR`
  in the Makefile additionally deletes a target whose recipe failed; with the atomic rename it
  never has to (there is no partial target), but it protects against a future recipe that
  writes its target directly. `tests/test_faults.py` kills `make` (the whole process group,
  SIGKILL) while `brace simulate` is in its Newton loop and checks that the rerun of the same
  `make` command runs only `simulate` and produces a readable `sim.h5`.
* **Integrity.** Each stage file carries `/@content_sha256`, a digest of all its datasets and
  attributes; reading a stage file recomputes it, so a file truncated or corrupted on disk is
  refused with exit code 4 (`content checksum mismatch` / `not a readable HDF5 file`) instead of
  being read as valid data. HDF5 itself does not checksum raw data, so without the digest a
  corrupted dataset was read silently.
* **Determinism.** The same input run twice gives bitwise identical datasets for `mesh`,
  `init-brace` and `simulate --gradient` (`tests/test_pipeline.py::test_mesh_is_deterministic`,
  `::test_init_brace_and_simulate_are_deterministic`). Only timing differs by nature: the root
  attribute `wall_s`, the attributes of `/timing`, and `content_sha256` (which covers those
  attributes); for `opt` files also `/optimization/history` column `seconds` and
  `/optimization@wall_s`.
"""


def write_markdown(path, rows, command, total_s):
    head = ["# Robustness: numerical extremes", "",
            f"Generated by `{command}` — do not edit by hand; rerun the script.", "",
            f"Machine: {platform.machine()}, {os.cpu_count()} CPUs, Python {platform.python_version()}; "
            f"total wall time {total_s:.0f} s ({total_s / 60:.1f} min). Date: {time.strftime('%Y-%m-%d %H:%M')}.", "",
            "Subject S1 (28.9° main curve), default pipeline, one change per case. Each case runs `brace mesh` → "
            "`brace init-brace` → `brace simulate` at the initial design p0 = (1,1,1,0,0,0) unless given. "
            "*Converged*: exit 0, residual max-norm ≤ `solver.tolerance_N` (1 mN), no NaN/inf in any dataset "
            "or attribute of `sim.h5`. *Not converged*: exit 5 with a one-line message and no output file. "
            "Iterations are Newton iterations summed over the contact re-assignment passes; wall time is "
            "that of `brace simulate` (a fresh process: imports, model build, solve, write) on a shared machine.", "",
            "| case | settings | tets | outcome | Newton it. | residual (N) | Cobb rest → braced (°) | force (N) "
            "| NaN/inf-free | simulate wall (s) |",
            "| --- | --- | ---: | --- | ---: | ---: | --- | ---: | --- | ---: |"]
    for r in rows:
        row = "| {case} | {settings} | {tets} | {outcome} | {it} | {res} | {cobb} | {force} | {fin} | {wall} |"
        head.append(row.format(
            case=r["case"], settings=r["settings"], tets=r.get("tets", "–"), outcome=r["outcome"].replace("|", "/"),
            it=r.get("iterations", "–"), res=fmt(r.get("residual"), ".2e"), cobb=r.get("cobb", "–"),
            force=fmt(r.get("force"), ".1f"), fin=r.get("finite", "–"), wall=fmt(r.get("wall_s"), ".1f")))
    failed = [r["case"] for r in rows if not r["ok"]]
    head += ["", f"**{len(rows) - len(failed)} of {len(rows)} cases behave as required**"
             + (f"; failing: {', '.join(failed)}." if failed else "."), ""]
    Path(path).write_text("\n".join(head) + "\n" + FAULT_NOTES)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "docs" / "robustness.md"))
    ap.add_argument("--only", nargs="*", help="run only these case names")
    ap.add_argument("--timeout", type=float, default=3600.0, help="per stage, seconds (a hang is a failure)")
    ap.add_argument("--keep", default=None, help="keep the stage files in this directory")
    a = ap.parse_args()
    command = "python benchmarks/robustness.py" + (f" --only {' '.join(repr(o) for o in a.only)}" if a.only else "")
    cases = [c for c in CASES if not a.only or c[0] in a.only]
    t0 = time.perf_counter()
    rows, cache = [], {}
    with tempfile.TemporaryDirectory(prefix="robustness_") as td:
        tmp = Path(a.keep) if a.keep else Path(td)
        tmp.mkdir(parents=True, exist_ok=True)
        for name, settings, subj, mesh_args, brace_args, sim_args in cases:
            row = one_case(tmp, name, subj, mesh_args, brace_args, sim_args, a.timeout, cache)
            row["settings"] = settings
            rows.append(row)
            print(f"{name:16s} {row['outcome'][:110]}  it={row.get('iterations', '-')} "
                  f"res={row.get('residual', float('nan')):.2e} wall={row.get('wall_s', 0):.1f}s", flush=True)
    total = time.perf_counter() - t0
    write_markdown(a.out, rows, command, total)
    print(f"wrote {a.out} ({total:.0f} s)")
    return 0 if all(r["ok"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
