"""The uncertainty study's figure and the cohort report's interval column (docs/uncertainty.md)."""
import csv
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from brace_cli.io.schema import read_group
from brace_cli.io.stagefile import open_stage


def read_uq(path):
    """The /uq group of a uq file as a dict (datasets, `attrs`); StageFileError if it has none."""
    with open_stage(path, ("opt",)) as f:
        g = read_group(f, "uq", {})
    g["names"] = list(g["names"])
    return g


def uq_figure(path, group, subject_id=""):
    """Histograms of the sampled in-brace Cobb angle and force (nominal and first-order mean ± std
    marked) and the sensitivity bars dCobb/dθ, dF/dθ; PNG at `path`."""
    names = list(group["names"])
    a = group["attrs"]
    ok = np.asarray(group["converged"], bool)
    fig = Figure(figsize=(10, 7))
    FigureCanvasAgg(fig)
    ax = fig.subplots(2, 2)
    for col, (key, unit, nom, pm, ps, label) in enumerate((
            ("cobb_deg", "deg", "cobb_nominal_deg", "cobb_first_order_mean_deg", "cobb_first_order_std_deg", "Cobb"),
            ("force_N", "N", "force_nominal_N", "force_first_order_mean_N", "force_first_order_std_N", "force"))):
        v = np.asarray(group[key])[ok]
        h = ax[0, col]
        h.hist(v, bins=max(5, min(30, len(v) // 5)), color="0.6")
        h.axvline(a[nom], color="k", label="nominal")
        h.axvspan(a[pm] - a[ps], a[pm] + a[ps], color="C0", alpha=0.2, label="first order ±1 std")
        h.set_xlabel(f"in-brace {label} ({unit})")
        h.set_ylabel("samples")
        h.legend(fontsize=8)
        grad = np.asarray(group["dcobb_dtheta_deg" if col == 0 else "dforce_dtheta_N"])
        b = ax[1, col]
        b.barh(range(len(names)), grad, color="C1")
        b.set_yticks(range(len(names)), names, fontsize=8)
        b.axvline(0, color="k", lw=0.5)
        b.set_xlabel(f"d{label}/dθ ({unit} per unit scale)")
    fig.suptitle(f"{subject_id}: {int(ok.sum())} of {len(ok)} samples ({a['distribution']}, seed {a['seed']})")
    fig.tight_layout()
    fig.savefig(path, dpi=100)


def uq_intervals(work, subjects, name="uq.h5"):
    """{subject: (Cobb 5 %, 95 %, force 5 %, 95 %)} of the subjects whose WORK/ID/uq.h5 exists."""
    out = {}
    for sid in subjects:
        p = Path(work) / sid / name
        if p.exists():
            a = read_uq(p)["attrs"]
            out[sid] = (a["cobb_p05_deg"], a["cobb_p95_deg"], a["force_p05_N"], a["force_p95_N"])
    return out


def write_intervals(path, intervals):
    """results/uq_intervals.csv: subject, Cobb 5-95 % (deg), force 5-95 % (N)."""
    with open(path, "w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(["subject", "cobb_p05_deg", "cobb_p95_deg", "force_p05_N", "force_p95_N"])
        for sid in sorted(intervals):
            w.writerow([sid, *(f"{v:.3f}" for v in intervals[sid])])
