"""`brace uq` (docs/uncertainty.md): adjoint scale sensitivities of the braced equilibrium against
central differences, reproducibility for any number of processes, the first-order prediction
for narrow ranges, the CSV, the figure and the cohort report's intervals."""
import csv
import shutil
from pathlib import Path

import numpy as np
import pytest

import brace_cli as bc
from brace_cli.design.parameters import PARAMETERS
from brace_cli.design.uncertainty import latin_hypercube, moments
from brace_cli.report.uq import read_uq, uq_intervals
from brace_cli.report.uq_figure import uq_figure
from brace_cli.stages.objects import stage_config
from brace_cli.stages.uq import _setup, _solve, nominal_sensitivities, write_csv


@pytest.fixture(scope="module")
def opt(coarse_pipeline_cli):
    return coarse_pipeline_cli / "opt.h5"


def test_sensitivities_match_central_differences(opt):
    """dCobb/dθ (adjoint) and dF/dθ (direct) at θ = 1 against central differences of full
    braced equilibria (each from the stored state), every parameter."""
    st = bc.load(opt)
    cfg = stage_config(st, None, {"solver.tolerance_N": 1e-10})
    model, base, start = _setup(st, cfg)
    names = list(PARAMETERS)
    c0, f0, dc, df = nominal_sensitivities(model, base, start, names)
    h = 1e-4
    for k, name in enumerate(names):
        up = _solve(model, base, start, names, [1 + h if j == k else 1.0 for j in range(len(names))])
        dn = _solve(model, base, start, names, [1 - h if j == k else 1.0 for j in range(len(names))])
        fd_c, fd_f = (up[0] - dn[0]) / (2 * h), (up[1] - dn[1]) / (2 * h)
        assert abs(dc[k] - fd_c) <= 1e-4 * max(abs(fd_c), 1e-2), (name, dc[k], fd_c)
        assert abs(df[k] - fd_f) <= 1e-4 * max(abs(fd_f), 1e-1), (name, df[k], fd_f)
    assert abs(df[names.index("strap")]) > 1.0  # the strap pre-load drives the force


def test_same_seed_same_arrays_for_any_jobs(opt, tmp_path):
    """jobs 1 and 2 with the same seed: every /uq dataset bitwise equal, the CSVs byte-equal
    (wall times are attributes only); another seed gives other samples."""
    a = bc.uq(opt, samples=6, seed=3, jobs=1).save(tmp_path / "a.h5")
    b = bc.uq(opt, samples=6, seed=3, jobs=2).save(tmp_path / "b.h5")
    ga, gb = read_uq(tmp_path / "a.h5"), read_uq(tmp_path / "b.h5")
    for key in ("ranges", "samples", "cobb_deg", "force_N", "converged", "sensitivity"):
        assert ga[key].tobytes() == gb[key].tobytes(), key
    write_csv(tmp_path / "a.csv", a.uq)
    write_csv(tmp_path / "b.csv", b.uq)
    assert (tmp_path / "a.csv").read_bytes() == (tmp_path / "b.csv").read_bytes()
    assert ga["converged"].all()
    other = bc.uq(opt, samples=2, seed=4, jobs=1)
    assert not np.array_equal(other.uq["samples"], a.uq["samples"][:2])


def test_chunks_gather_into_the_whole_study(opt, tmp_path):
    """--chunk I/N runs rows [I n/N, (I+1) n/N) of the same hypercube: the chunks' rows in order
    are the whole run's."""
    whole = bc.uq(opt, samples=5, seed=2).uq
    parts = [bc.uq(opt, samples=5, seed=2, chunk=(k, 2)).uq for k in range(2)]
    assert [p["attrs"]["first_sample"] for p in parts] == [0, 2]
    assert np.array_equal(np.concatenate([p["cobb_deg"] for p in parts]), whole["cobb_deg"])
    assert np.array_equal(np.concatenate([p["samples"] for p in parts]), whole["samples"])


def test_narrow_ranges_match_the_first_order_prediction(opt):
    """±2 %: the sampled mean and std of the Cobb angle and the force within 10 % of the
    first-order model's on the same samples (Q0 + dQ/dθ·(θ − 1); with 16 samples the sampling
    error of a std is itself ~20 %, so the population prediction is checked on the 200-sample
    S1 run, docs/uncertainty.md), and each sample within 10 % of the std from its prediction (16 samples)."""
    out = bc.uq(opt, samples=16, seed=5, jobs=2, overrides={"uq.relative_width": 0.02}).uq
    a, dt = out["attrs"], out["samples"] - 1.0
    for q, key, col, nominal in (("cobb", "cobb_deg", 0, "cobb_nominal_deg"),
                                 ("force", "force_N", 1, "force_nominal_N")):
        lin = a[nominal] + dt @ out["sensitivity"][:, col]
        got = out[key]
        assert abs(got.std(ddof=1) - lin.std(ddof=1)) <= 0.1 * lin.std(ddof=1), q
        assert abs(got.mean() - lin.mean()) <= 0.1 * lin.std(ddof=1), q
        assert np.max(np.abs(got - lin)) <= 0.1 * lin.std(ddof=1), q
    assert a["cobb_std_deg"] > 0 and a["cobb_first_order_std_deg"] > 0


def test_hypercube_is_stratified_and_moments_are_right():
    """Each column of the Latin hypercube has one sample per stratum; the moments of the
    log-uniform and uniform distributions agree with a large sample."""
    r = np.array([[0.5, 2.0], [0.98, 1.02]])
    x = latin_hypercube(50, r, 0, "log-uniform")
    u = (np.log(x) - np.log(r[:, 0])) / (np.log(r[:, 1]) - np.log(r[:, 0]))
    for j in range(2):
        assert sorted(np.floor(u[:, j] * 50).astype(int)) == list(range(50))
    big = latin_hypercube(200000, r, 1, "log-uniform")
    m, v = moments(r, "log-uniform")
    assert np.allclose(big.mean(0), m, rtol=1e-4) and np.allclose(big.var(0), v, rtol=1e-2)
    m, v = moments(r, "uniform")
    assert np.allclose(m, [1.25, 1.0]) and np.allclose(v, [1.5 ** 2 / 12, 0.04 ** 2 / 12])


def test_csv_figure_and_report_intervals(opt, tmp_path):
    out = bc.uq(opt, samples=4, seed=1).save(tmp_path / "S1" / "uq.h5")
    write_csv(tmp_path / "uq.csv", out.uq)
    rows = list(csv.DictReader(open(tmp_path / "uq.csv")))
    assert [int(r["sample"]) for r in rows] == [0, 1, 2, 3]
    assert [float(r["cobb_deg"]) for r in rows] == list(out.uq["cobb_deg"])
    uq_figure(tmp_path / "uq.png", out.uq, "S1")
    assert (tmp_path / "uq.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    (tmp_path / "S2").mkdir()
    iv = uq_intervals([tmp_path / "S1" / "opt.h5", tmp_path / "S2" / "opt.h5"])
    assert list(iv) == ["S1"]
    lo, hi = iv["S1"][:2]
    assert lo <= float(np.median(out.uq["cobb_deg"])) <= hi


def test_cohort_report_writes_the_intervals_when_uq_files_exist(opt, tmp_path):
    """`brace report` on opt files: uq_intervals.csv only when WORK/ID/uq.h5 exists beside one."""
    d = tmp_path / "work" / "S1"
    d.mkdir(parents=True)
    shutil.copy(opt, d / "opt.h5")
    written = bc.build_report([d / "opt.h5"], tmp_path / "r0", figures=False)
    assert not any(Path(p).name == "uq_intervals.csv" for p in written)
    bc.uq(d / "opt.h5", samples=3, seed=0).save(d / "uq.h5")
    written = bc.build_report([d / "opt.h5"], tmp_path / "r1", figures=False)
    rows = list(csv.DictReader(open(tmp_path / "r1" / "uq_intervals.csv")))
    assert [r["subject"] for r in rows] == ["S1"]
    assert float(rows[0]["cobb_p05_deg"]) <= float(rows[0]["cobb_p95_deg"])
