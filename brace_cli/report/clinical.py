"""The report's clinical parts (docs/outputs.md): the sagittal profile figure, and the Pareto
front of a subject when its `pareto.h5` sits beside its `opt.h5`.

* `<id>_sagittal.png` — the spine seen from the patient's left (z anterior to the right, y up):
  vertebral centres and endplate lines (the anterior direction of each endplate,
  anatomy/spine_metrics.endplate_frames), at rest and braced, with the kyphosis T4–T12 and
  lordosis L1–L5 of /metrics.
* `pareto.csv` (+ `.md`) — one row per point of every subject's front: subject, kind (`lambda`,
  `force_max`, `cobb_max`), lambda, bound, cobb_deg, force_N, objective, peak_pressure_kPa,
  kyphosis_deg, steps, seconds, default (1 on the row of the configuration's λ).
* `<id>_pareto.png` — Cobb angle against total force along the front, the default-λ point marked,
  the opt file's optimum and the ε-constraint points.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from brace_cli.anatomy.spine_metrics import endplate_frames
from brace_cli.errors import InputError
from brace_cli.io.stagefile import open_stage, read
from brace_cli.report.render import save_figure

PARETO_COLUMNS = ("subject", "kind", "lambda", "bound", "cobb_deg", "force_N", "objective", "peak_pressure_kPa",
                  "kyphosis_deg", "steps", "seconds", "default")
#: the /metrics attributes Table 2 adds (report/tables.py)
CLINICAL_METRICS = ("apical_rotation_rest_deg", "apical_rotation_deg", "kyphosis_rest_deg", "kyphosis_deg",
                    "lordosis_rest_deg", "lordosis_deg", "trunk_shift_rest_mm", "trunk_shift_mm")
REST_COLOR, BRACED_COLOR = "#8c96a8", "#2f7d4f"


_save = save_figure


def pareto_sibling(path):
    """The `pareto.h5` beside an `opt.h5` (None if there is none)."""
    p = Path(path).with_name("pareto.h5")
    return p if p.exists() else None


def load_front(path, subject_id):
    """The /pareto datasets of a pareto file of subject `subject_id` (a dict, `attrs` included)."""
    with open_stage(path, ("pareto",)) as f:
        sid = f["subject"].attrs["id"]
        sid = sid.decode() if isinstance(sid, bytes) else str(sid)
        if sid != subject_id:
            raise InputError(path, "/subject@id", f"expected subject {subject_id!r} like its opt.h5, got {sid!r}")
        if "pareto" not in f:
            raise InputError(path, "/pareto", "missing group")
        out = {k: np.asarray(read(f, f"pareto/{k}", path)) for k in f["pareto"]}
        out["attrs"] = dict(f["pareto"].attrs)
    out["kind"] = np.array([k.decode() if isinstance(k, bytes) else str(k) for k in out["kind"]])
    return out


def pareto_rows(subject_id, front):
    """The rows of `pareto.csv` of one subject's front."""
    k0 = int(front["attrs"]["default_index"])
    rows = []
    for i in range(len(front["kind"])):
        val = lambda name: float(front[name][i]) if np.isfinite(front[name][i]) else None  # noqa: E731
        rows.append([subject_id, str(front["kind"][i]), val("lambda"), val("bound"), val("cobb_deg"), val("force_N"),
                     val("objective"), val("peak_pressure_kPa"), val("kyphosis_deg"), int(front["steps"][i]),
                     val("seconds"), int(i == k0)])
    return rows


def pareto_figure(subject_id, front, opt_metrics=None, path=None, dpi=110):
    """Cobb against force along the front (module doc)."""
    fig = Figure(figsize=(7.2, 5.0))
    fig.subplots_adjust(left=0.11, right=0.97, top=0.88, bottom=0.12)
    ax = fig.add_subplot(1, 1, 1)
    lam = front["kind"] == "lambda"
    F, C = front["force_N"][lam], front["cobb_deg"][lam]
    order = np.argsort(F)
    ax.plot(F[order], C[order], "-o", color="#1f5fa8", ms=5, lw=1.6, label="front (continuation in λ)")
    k0 = int(front["attrs"]["default_index"])
    ax.plot([front["force_N"][k0]], [front["cobb_deg"][k0]], "*", ms=16, color="#d9731a",
            label=f"default λ = {front['attrs']['lambda_default']:.2g} (Pa² m²)⁻¹")
    if opt_metrics is not None:
        ax.plot([opt_metrics["total_force_N"]], [opt_metrics["cobb_deg"]], "x", ms=10, mew=2, color="k",
                label="brace optimize (default λ)")
    for kind, mk, text in (("force_max", "s", "least Cobb, F ≤ {:g} N"), ("cobb_max", "D", "least F, Cobb ≤ {:g}°")):
        for i in np.flatnonzero(front["kind"] == kind):
            ax.plot([front["force_N"][i]], [front["cobb_deg"][i]], mk, ms=8, mfc="none", mew=1.8, color="#7a4fb3",
                    label=text.format(front["bound"][i]))
    ax.set_xlabel("total contact force (N)")
    ax.set_ylabel("in-brace Cobb angle (deg)")
    ax.set_title(f"{subject_id}: Cobb angle against force", fontsize=12)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8.5)
    return _save(fig, path, dpi) if path is not None else fig


def sagittal_profile(a, braced):
    """(centres (17,2), endplate segments (17,2,2,2)) in the (z, y) plane: per vertebra its
    superior and inferior endplate lines, each through the centre ± half the vertebral spacing
    along the body's y axis, along the endplate's anterior direction."""
    b = a["spine/bone_index"]
    t = a["state/bones/translation"][b] if braced else a["bones/rest_translation"][b]
    R = a["state/bones/rotation"][b] if braced else a["bones/rest_rotation"][b]
    h = 0.5 * np.median(np.linalg.norm(np.diff(a["bones/rest_translation"][b], axis=0), axis=1))
    segs = []
    for which, sign in (("spine/endplate_sup", 0.35), ("spine/endplate_inf", -0.35)):
        ant, _ = endplate_frames(a[which])
        d = np.einsum("nij,nj->ni", R, ant)
        up = R[:, :, 1]
        c = t + sign * 2 * h * up
        segs.append(np.stack([c - 0.9 * h * d, c + 0.9 * h * d], axis=1))
    segs = np.stack(segs, axis=1)[..., [2, 1]]
    return t[:, [2, 1]], segs


def sagittal_figure(r, path=None, dpi=110):
    """The sagittal profile at rest and braced (module doc)."""
    a, m = r.arrays, r.metrics
    fig = Figure(figsize=(6.4, 7.6))
    fig.subplots_adjust(left=0.13, right=0.97, top=0.86, bottom=0.08)
    ax = fig.add_subplot(1, 1, 1)
    for braced, color, name in ((False, REST_COLOR, "rest"), (True, BRACED_COLOR, "braced")):
        c, segs = sagittal_profile(a, braced)
        ax.plot(c[:, 0] * 100, c[:, 1] * 100, "-o", ms=3, color=color, lw=1.4, label=name)
        for s in segs.reshape(-1, 2, 2):
            ax.plot(s[:, 0] * 100, s[:, 1] * 100, "-", color=color, lw=1.1)
    names = list(a["spine/names"])
    c, _ = sagittal_profile(a, False)
    for n in ("T1", "T4", "T12", "L1", "L5"):
        if n in names:
            i = names.index(n)
            ax.annotate(n, (c[i, 0] * 100, c[i, 1] * 100), xytext=(-22, 0), textcoords="offset points", fontsize=8)
    fmt = lambda k: f"{m[k]:.1f}°" if m.get(k) is not None else "—"  # noqa: E731
    fig.suptitle(f"{r.id}: sagittal profile (seen from the left)\nkyphosis T4–T12 {fmt('kyphosis_rest_deg')} → "
                 f"{fmt('kyphosis_deg')}, lordosis L1–L5 {fmt('lordosis_rest_deg')} → {fmt('lordosis_deg')}",
                 fontsize=11)
    ax.set_xlabel("z, anterior → (cm)")
    ax.set_ylabel("y, up (cm)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=9)
    return _save(fig, path, dpi) if path is not None else fig
