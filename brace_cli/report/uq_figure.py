"""The uncertainty study's figure (docs/uncertainty.md): distributions and sensitivity bars."""
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure


def uq_figure(path, group, subject_id=""):
    """Histograms of the sampled in-brace Cobb angle and force (nominal and first-order mean ± std
    marked) and the sensitivity bars dCobb/dθ, dF/dθ; PNG at `path`."""
    names = list(group["parameter_names"])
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
        grad = np.asarray(group["sensitivity"])[:, col]  # dCobb/dθ, dF/dθ
        b = ax[1, col]
        b.barh(range(len(names)), grad, color="C1")
        b.set_yticks(range(len(names)), names, fontsize=8)
        b.axvline(0, color="k", lw=0.5)
        b.set_xlabel(f"d{label}/dθ ({unit} per unit scale)")
    fig.suptitle(f"{subject_id}: {int(ok.sum())} of {len(ok)} samples ({a['distribution']}, seed {a['seed']})")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
