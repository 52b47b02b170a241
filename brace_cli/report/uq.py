"""The uncertainty study in the cohort report: the /uq group read back, the 5-95 % interval per
subject (docs/uncertainty.md). The figure is `report/uq_figure.py` (matplotlib)."""
import csv
from pathlib import Path

from brace_cli.io.schema import read_group
from brace_cli.io.stagefile import open_stage


def read_uq(path):
    """The /uq group of a uq file as a dict (datasets, `attrs`); StageFileError if it has none."""
    with open_stage(path, ("opt",)) as f:
        g = read_group(f, "uq", {})
    g["parameter_names"] = list(g["parameter_names"])
    return g


def uq_intervals(opt_paths, name="uq.h5"):
    """{subject: (Cobb 5 %, 95 % deg, force 5 %, 95 % N)} of the opt files whose directory holds
    a uq file `name` (WORK/ID/opt.h5 beside WORK/ID/uq.h5; the subject is the directory's name)."""
    out = {}
    for opt in opt_paths:
        p = Path(opt).parent / name
        if p.exists():
            a = read_uq(p)["attrs"]
            out[Path(opt).parent.name] = (a["cobb_p05_deg"], a["cobb_p95_deg"], a["force_p05_N"], a["force_p95_N"])
    return out


def write_intervals(path, intervals):
    """results/uq_intervals.csv: subject, Cobb 5-95 % (deg), force 5-95 % (N); returns the path."""
    with open(path, "w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(["subject", "cobb_p05_deg", "cobb_p95_deg", "force_p05_N", "force_p95_N"])
        for sid in sorted(intervals):
            w.writerow([sid, *(f"{v:.3f}" for v in intervals[sid])])
    return Path(path)
