"""Mutation check: deliberate bugs that a wrong answer would look like, each applied to a copy of
the tree, and the test suite (`make test`'s pytest) must fail on every one.

    python benchmarks/mutants.py [--jobs 2] [--only NAME ...] [--list] [--out FILE.json]
    make mutants                      # the same, two at a time

A mutant is (file, exact snippet, replacement): the snippet must occur exactly once in the file,
or the run stops with an error naming it (tests/test_mutants.py checks this on every `make
test`, so the list cannot rot silently). Each mutant runs in its own copy of the repository
(without .venv, work, results and caches; the copy's .venv is a link to this one's), with
PYTHONPATH at the copy, as `python -m pytest -q -x`: the first failing test is the one that
caught it. The test files a mutant names in `first` run first (only to stop early: the rest of
the suite follows, so a mutant they miss is still caught by any other test). Exit status 1 if
any mutant survives. Not part of `make test` (about half an hour on 2 cores).
"""
import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
IGNORE = shutil.ignore_patterns(".venv", "work", "results", "__pycache__", ".pytest_cache", "*.egg-info",
                                ".ruff_cache", ".import_linter_cache", ".snakemake", "*.nbi", "*.nbc")


@dataclass(frozen=True)
class Mutant:
    name: str
    file: str         # relative to the repository
    snippet: str      # exact text, once in the file
    replacement: str
    why: str          # the wrong answer it stands for
    first: tuple = ()  # test files to run first (to stop early)


MUTANTS = [
    Mutant("lambda_doubled", "brace_cli/design/objective.py",
           'return o["reference_cobb_fraction"] ** 2 * o["reference_area_m2"] / o["reference_force_N"] ** 2',
           'return 2 * o["reference_cobb_fraction"] ** 2 * o["reference_area_m2"] / o["reference_force_N"] ** 2',
           "λ twice the rule's: the objective weighs the contact twice", ("tests/test_objective_check.py",)),
    Mutant("report_force_halved", "brace_cli/report/tables.py",
           '                     force, _div(force, red)',
           '                     force / 2, _div(force, red)',
           "Table 2's force half the file's", ("tests/test_end_to_end.py",)),
    Mutant("joint_hessian_block_sign", "brace_cli/mechanics/energies/joints.py",
           "        H[:, 0:3, u:u + 3] += w\n        H[:, u:u + 3, 0:3] += w\n",
           "        H[:, 0:3, u:u + 3] -= w\n        H[:, u:u + 3, 0:3] -= w\n",
           "the joints' exact Hessian: the anchor-axis coupling block of the wrong sign", ("tests/test_joints.py",)),
    Mutant("strap_force_sign", "brace_cli/mechanics/energies/strap.py",
           "grad = np.stack([k[:, None] * delta, -k[:, None] * delta], axis=1)",
           "grad = np.stack([-k[:, None] * delta, k[:, None] * delta], axis=1)",
           "the straps push the halves apart instead of pulling them together", ("tests/test_brace_energies.py",)),
    Mutant("cobb_end_vertebra_off_by_one", "brace_cli/anatomy/cobb.py",
           "    i, j = divmod(k, n)\n", "    i, j = divmod(k + 1, n)\n",
           "the lower end vertebra one below the maximising pair", ("tests/test_cobb.py",)),
    Mutant("design_bounds_ignored", "brace_cli/design/optimization.py",
           "bounds=ubounds, callback=", "bounds=None, callback=",
           "L-BFGS-B unconstrained: designs outside the brace's bounds", ("tests/test_end_to_end.py",)),
    Mutant("hdf5_attribute_misnamed", "brace_cli/stages/engine.py",
           '"solves": res["solves"], "wall_s": res["wall_s"],',
           '"solves": res["solves"], "wall_time_s": res["wall_s"],',
           "/optimization@wall_s written as wall_time_s", ("tests/test_pipeline.py",)),
    Mutant("atomic_write_leaves_partial_file", "brace_cli/io/atomic.py",
           "        yield tmps\n        for t in tmps:  # the data is on disk before the names appear\n"
           "            _fsync(t)\n        for t, p in zip(tmps, finals):\n            os.replace(t, p)\n",
           "        yield finals\n",
           "outputs written in place: a failed or killed writer leaves a partial NAME", ("tests/test_faults.py",)),
    Mutant("adjoint_with_projected_hessian", "brace_cli/mechanics/sensitivity.py",
           "    H = ev.exact_hessian\n    if H is None:\n        H = system.hessian(ev, project=False)\n",
           "    H = system.hessian(ev, project=True)\n",
           "the adjoint solved with Newton's PSD-projected Hessian instead of the exact one",
           ("tests/test_objective_check.py",)),
    Mutant("user_data_mm_slip", "brace_cli/anatomy/userdata.py",
           'UNIT_SCALE = {"m": 1.0, "mm": 1.0e-3}', 'UNIT_SCALE = {"m": 1.0, "mm": 1.0e-2}',
           "millimetres read as centimetres", ("tests/test_user_data.py",)),
    Mutant("rest_cobb_for_the_braced", "brace_cli/report/figures.py",
           '("in the optimised brace", True, m["cobb_deg"], ends1)',
           '("in the optimised brace", True, m["cobb_rest_deg"], ends1)',
           "the spine figure prints the rest Cobb angle on the braced spine", ("tests/test_end_to_end.py",)),
    Mutant("report_mean_over_the_wrong_axis", "brace_cli/report/tables.py",
           "v = np.array([r[j] for r in self.rows if r[j] is not None], float)",
           "v = np.array([x for x in self.rows[min(j, len(self.rows) - 1)][1:] if isinstance(x, (int, float))], float)",
           "the avg row's mean taken along a subject's row instead of down a column", ("tests/test_report.py",)),
    Mutant("report_std_population", "brace_cli/report/tables.py",
           "float(v.std(ddof=1))", "float(v.std(ddof=0))",
           "mean ± std with the population standard deviation (n) instead of the sample one (n - 1)",
           ("tests/test_report.py",)),
    Mutant("report_reads_the_root_wall_time", "brace_cli/report/tables.py",
           '"wall_s": _attr(f, "optimization", "wall_s", float, path)}',
           '"wall_s": float(f.attrs["wall_s"])}',
           "Table 3's times from the stage's wall time instead of the optimisation's", ("tests/test_end_to_end.py",)),
    Mutant("pressure_figure_units", "brace_cli/report/figures.py",
           'P = a["state/brace/vertex_pressure_Pa"] / 1e3  # kPa',
           'P = a["state/brace/vertex_pressure_Pa"] / 1e2  # kPa',
           "the pressure map in the wrong unit (hPa labelled kPa)", ("tests/test_end_to_end.py",)),
    Mutant("lateral_bending_stiffness_from_full_range", "brace_cli/anatomy/joints.py",
           'M / (jc["thoracic_upper_lateral_bending_rom_deg"] * deg) * red,',
           'M / (2 * jc["thoracic_upper_lateral_bending_rom_deg"] * deg) * red,',
           "the upper thoracic lateral-bending stiffness from the full instead of the half range",
           ("tests/test_anatomy.py",)),
]


def check_snippets(root=ROOT, mutants=MUTANTS):
    """Every mutant's snippet exactly once in its file, and a real change: the list of problems."""
    problems = []
    for m in mutants:
        path = Path(root) / m.file
        if not path.exists():
            problems.append(f"{m.name}: {m.file} does not exist")
            continue
        n = path.read_text().count(m.snippet)
        if n != 1:
            problems.append(f"{m.name}: the snippet occurs {n} times in {m.file} (expected once)")
        if m.snippet == m.replacement:
            problems.append(f"{m.name}: the replacement is the snippet")
    names = [m.name for m in mutants]
    problems += [f"{n}: two mutants of this name" for n in sorted({n for n in names if names.count(n) > 1})]
    return problems


def copy_tree(dest):
    """The repository at `dest`, without the virtualenv, outputs and caches; .venv linked."""
    shutil.copytree(ROOT, dest, ignore=IGNORE, symlinks=True)
    if (ROOT / ".venv").exists():
        os.symlink(ROOT / ".venv", dest / ".venv")


def apply(m, root):
    path = Path(root) / m.file
    text = path.read_text()
    if text.count(m.snippet) != 1:
        raise SystemExit(f"mutant {m.name}: the snippet is not exactly once in {m.file}")
    path.write_text(text.replace(m.snippet, m.replacement))


def test_files(root, first):
    rest = sorted(str(p.relative_to(root)) for p in Path(root).glob("tests/test_*.py"))
    return list(first) + [f for f in rest if f not in first]


def run_mutant(m, python=sys.executable):
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix=f"mutant-{m.name}-") as tmp:
        root = Path(tmp) / "tree"
        copy_tree(root)
        apply(m, root)
        env = dict(os.environ, PYTHONPATH=str(root), PYTHONDONTWRITEBYTECODE="1")
        r = subprocess.run([python, "-m", "pytest", "-q", "-x", "-rfE", "-p", "no:cacheprovider",
                            *test_files(root, m.first)], cwd=root, env=env, capture_output=True, text=True)
        imported = subprocess.run([python, "-c", "import brace_cli; print(brace_cli.__file__)"], cwd=tmp, env=env,
                                  capture_output=True, text=True).stdout.strip()
    caught = re.findall(r"^(?:FAILED|ERROR) (\S+)", r.stdout, re.M)
    summary = (r.stdout.strip().splitlines() or [""])[-1]
    return {"name": m.name, "file": m.file, "why": m.why, "caught": r.returncode != 0 and bool(caught),
            "by": caught[0] if caught else None, "pytest": summary, "returncode": r.returncode,
            "wall_s": round(time.perf_counter() - t0, 1), "tree": imported.startswith(tmp)}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=2, help="mutants run at a time")
    ap.add_argument("--only", nargs="*", default=None, help="mutant names")
    ap.add_argument("--list", action="store_true", help="list the mutants and exit")
    ap.add_argument("--out", default=None, help="write the results as JSON")
    args = ap.parse_args(argv)
    problems = check_snippets()
    if problems:
        raise SystemExit("mutants out of date:\n  " + "\n  ".join(problems))
    chosen = [m for m in MUTANTS if args.only is None or m.name in args.only]
    if args.list:
        for m in chosen:
            print(f"{m.name:44s} {m.file}: {m.why}")
        return 0
    t0 = time.perf_counter()
    with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        results = list(pool.map(run_mutant, chosen))
    wall = time.perf_counter() - t0
    for r in results:
        status = "caught" if r["caught"] else "SURVIVED"
        print(f"{r['name']:44s} {status:8s} {r['wall_s']:7.1f} s  {r['by'] or r['pytest']}"
              + ("" if r["tree"] else "  (WARNING: the copy's package was not the one imported)"))
    survived = [r["name"] for r in results if not r["caught"] or not r["tree"]]
    print(f"{len(results) - len(survived)}/{len(results)} mutants caught; wall time {wall:.0f} s, {args.jobs} jobs")
    if args.out:
        Path(args.out).write_text(json.dumps({"wall_s": round(wall, 1), "jobs": args.jobs, "mutants": results},
                                             indent=1) + "\n")
    return 1 if survived else 0


if __name__ == "__main__":
    sys.exit(main())
