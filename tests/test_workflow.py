"""The Snakemake workflow (workflow/Snakefile) runs the same `brace` commands as `make cohort`:
both dry runs list their commands for the same settings, and the lists are equal after making
absolute paths under the repository relative. Also workflow/compare_tables.py, which the slow
checks (workflow/check_local.sh, make test-slurm) use to compare results directories."""
import importlib.util
import os
import shlex
import shutil
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest
import tomllib

ROOT = Path(__file__).resolve().parent.parent
BRACE = ".venv/bin/brace"  # the Makefile's $(BRACE) with VENV=.venv, and the workflow config's default



def test_snakemake_comes_with_the_test_extra():
    """The `test` extra pulls in the `cluster` extra (snakemake): the workflow tests below run,
    they are never skipped for a missing module."""
    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    assert "brace-design[cluster]" in extras["test"]
    assert any(r.startswith("snakemake") for r in extras["cluster"])
    assert importlib.util.find_spec("snakemake") is not None, "pip install -e '.[test]'"


def normalised(line):
    """A command line as a tuple of words, absolute paths under the repository made relative."""
    words = []
    for w in shlex.split(line):
        p = Path(w)
        words.append(str(p.relative_to(ROOT)) if p.is_absolute() and p.is_relative_to(ROOT) else w)
    return tuple(words)


def make_commands(work, results, subjects, pipeline, fd, setflags):
    args = [f"WORK={work}", f"RESULTS={results}", f"PIPELINE={pipeline}", f"FD={fd}", f"SETFLAGS={setflags}"]
    if subjects is not None:
        args.append(f"SUBJECTS={subjects}")
    out = subprocess.run(["make", "-n", "--no-print-directory", "cohort", "VENV=.venv", *args],
                         cwd=ROOT, capture_output=True, text=True, check=True).stdout
    return [normalised(line) for line in out.splitlines() if line.startswith(BRACE + " ")]


def snakemake_commands(work, results, subjects, pipeline, fd, setflags):
    config = [f"work={work}", f"results={results}", f"pipeline={pipeline}", f"fd={fd}", f"setflags={setflags}"]
    if subjects is not None:
        config.append(f"subjects={subjects}")
    out = subprocess.run(
        [sys.executable, "-m", "snakemake", "--dry-run", "--printshellcmds", "--nolock", "--cores", "2",
         "--config", *config],
        cwd=ROOT, capture_output=True, text=True, check=True).stdout
    prefix = "Shell command: "
    return [normalised(line[len(prefix):]) for line in out.splitlines()
            if line.startswith(prefix) and line != prefix + "None"]


CASES = {
    # every subjects/*.yaml (make's wildcard, the config's blank), the default pipeline, FD on
    "default": dict(subjects=None, pipeline="pipelines/default.yaml", fd=1, setflags=""),
    # a chosen order, the coarse pipeline, FD off, extra mesh flags
    "coarse-fd0": dict(subjects="S2 S1", pipeline="pipelines/coarse.yaml", fd=0,
                       setflags="--set mesh.max_volume_m3=2e-3"),
}


@pytest.mark.parametrize("case", CASES)
def test_dry_runs_list_the_same_brace_commands(case, tmp_path):
    kw = CASES[case]
    made = make_commands(tmp_path / "work", tmp_path / "results", **kw)
    snake = snakemake_commands(tmp_path / "work", tmp_path / "results", **kw)
    subjects = (kw["subjects"] or "").split() or sorted(p.stem for p in (ROOT / "subjects").glob("*.yaml"))
    per_subject = 6 if kw["fd"] else 4  # mesh, init-brace, simulate, optimize (+ fd, fdwarm)
    reports = 2 if kw["fd"] else 1
    assert len(made) == len(subjects) * (per_subject + 1) + reports  # + one export per subject
    assert len(set(made)) == len(made)
    assert Counter(snake) == Counter(made)
    # the report lists the subjects in the given order (blank: sorted subject files, as make's wildcard)
    report = next(c for c in made if c[1] == "report")
    assert [Path(p).parent.name for p in report[2:-2]] == subjects
    if kw["setflags"]:
        mesh = [c for c in made if c[1] == "mesh"]
        assert len(mesh) == len(subjects) and all(c[-2:] == tuple(shlex.split(kw["setflags"])) for c in mesh)


def _compare_tables():
    spec = importlib.util.spec_from_file_location("compare_tables", ROOT / "workflow" / "compare_tables.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_compare_tables_ignores_only_timing_columns(tmp_path):
    ct = _compare_tables()
    header = "subject,steps,time_min,speedup_total\n"
    rows = {"a": "S1,9,0.34,1.67\navg,9,0.34,1.67\n", "b": "S1,9,0.52,2.01\navg,9,0.52,2.01\n"}
    for name, body in rows.items():
        (tmp_path / name).mkdir()
        (tmp_path / name / "timing.csv").write_text(header + body)
    names, diffs = ct.compare_dirs(tmp_path / "a", tmp_path / "b")
    assert names == ["timing.csv"] and diffs == []
    (tmp_path / "b" / "timing.csv").write_text(header + "S1,10,0.52,2.01\navg,9,,2.01\n")
    _, diffs = ct.compare_dirs(tmp_path / "a", tmp_path / "b")
    assert diffs == ["timing.csv: row S1, steps: '9' != '10'", "timing.csv: row avg, time_min: '0.34' != ''"]
    (tmp_path / "b" / "cobb.csv").write_text("subject\n")
    _, diffs = ct.compare_dirs(tmp_path / "a", tmp_path / "b")
    assert f"cobb.csv: only in {tmp_path / 'b'}" in diffs


def test_chunked_uq_study_gathers_into_the_direct_csv(coarse_pipeline_cli, tmp_path):
    """The workflow's uq study (rules uq_chunk, uq_gather) on a coarse opt.h5: 5 samples in 2
    chunks, gathered into one CSV byte-equal to `brace uq --csv` run directly with the seed."""
    work, results = tmp_path / "work", tmp_path / "results"
    (work / "S1").mkdir(parents=True)
    shutil.copy(coarse_pipeline_cli / "opt.h5", work / "S1" / "opt.h5")
    target = results / "S1_uq.csv"
    subprocess.run(
        [sys.executable, "-m", "snakemake", "--cores", "2", "--nolock", "--config", f"work={work}",
         f"results={results}", "subjects=S1", "uq_subjects=S1", "uq_samples=5", "uq_seed=3", "uq_chunks=2",
         f"brace={ROOT / BRACE}", "--", str(target)],
        cwd=ROOT, capture_output=True, text=True, check=True)
    assert sorted(p.name for p in (work / "S1" / "uq").glob("*.csv")) == ["chunk0.csv", "chunk1.csv"]
    direct = tmp_path / "direct.csv"
    # snakemake runs a job with its threads (1) in every BLAS/OpenMP thread variable; the
    # round-off of a threaded BLAS differs, so the direct run gets the same settings
    one = dict.fromkeys(("OMP_NUM_THREADS", "GOTO_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
                         "VECLIB_MAXIMUM_THREADS", "NUMEXPR_NUM_THREADS"), "1")
    subprocess.run([str(ROOT / BRACE), "-q", "uq", str(coarse_pipeline_cli / "opt.h5"), "-o", str(tmp_path / "d.h5"),
                    "--samples", "5", "--seed", "3", "--csv", str(direct)], check=True, env=os.environ | one)
    assert target.read_bytes() == direct.read_bytes()
    assert len(direct.read_text().splitlines()) == 6
