"""Report figures (headless matplotlib, Agg canvas; no pyplot global state).

Per subject (`subject_figures`):
* `<id>_trunk.png`       — like the paper's Figure 2: rest trunk with the initial brace
  (semi-transparent purple), deformed trunk with the optimised brace, and the trunk's
  displacement magnitude; frontal and oblique views.
* `<id>_spine.png`       — frontal "radiograph": bones, vertebral bodies drawn from the endplate
  lines, the end-vertebra endplates extended (Cobb lines) and the Cobb angle, at rest and braced.
* `<id>_pressure.png`    — contact pressure on the brace (the skin points' pressure mapped onto the
  brace's vertices, /state/brace/vertex_pressure_Pa): unrolled map (angle around the trunk,
  height) and posterior/anterior 3D views coloured by pressure.
* `<id>_convergence.png` — objective, Cobb angle and force per optimisation step, and objective
  against wall time; adjoint and finite differences overlaid.
* `<id>_sagittal.png`    — the sagittal profile at rest and braced (report/clinical.py); with a
  pareto file also `<id>_pareto.png` (`pareto_figure`, called by report/tables.py).
And `cohort.png` (`cohort_figure`): Cobb before/after and force per subject, and run times.
Each function writes the PNG to `path` and returns the path; with `path=None` it returns the
matplotlib Figure instead, whose artists hold the numbers drawn (tests/test_end_to_end.py).

Coordinates (docs/design.md 3.2): x lateral (+x = patient's left), y up, z anterior. Views are
rendered by report/render.py (painter's algorithm into 2D axes).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib import cm, colormaps, colors
from matplotlib.collections import LineCollection, PolyCollection
from matplotlib.figure import Figure

from brace_cli.anatomy.cobb import cobb_angle
from brace_cli.brace.geometry import design_transform
from brace_cli.report.clinical import pareto_figure, sagittal_figure
from brace_cli.report.render import Layer, frame, render, save_figure, view_basis

SKIN = np.array([0.93, 0.78, 0.66])
BRACE = np.array([0.50, 0.30, 0.78])
ADJ_COLOR, FD_COLOR = "#1f5fa8", "#d9731a"
BEFORE_COLOR, AFTER_COLOR = "#8c96a8", "#2f7d4f"


_save = save_figure


def _initial_brace(a):
    """Initial design applied to the reference brace (before any strap/contact motion)."""
    cx = float(a["brace/center_x_m"]) if "brace/center_x_m" in a else 0.0
    # an [x, z] design's initial part is the identity too, whatever its axis z
    d, _ = design_transform(a["brace/vertices"], a["brace/design_initial"], a["brace/heights_m"], cx,
                            center_z=float(np.mean(a["brace/vertices"][:, 2])))
    return d


def _deformed_skin(a):
    n = len(a["skin/vertices"])
    X = a["state/tissue/nodes"]
    return X[:n] if len(X) >= n else a["skin/vertices"]


def _bone_points(a, deformed):
    """Bone sample points (rest or moved rigidly with their bones) and their bone index."""
    if "bones/sample_points" not in a:
        return np.zeros((0, 3)), np.zeros(0, np.int64)
    P, b = a["bones/sample_points"], a["bones/sample_bone"].astype(np.int64)
    if not deformed:
        return P, b
    t0, R0 = a["bones/rest_translation"], a["bones/rest_rotation"]
    t, R = a["state/bones/translation"], a["state/bones/rotation"]
    local = np.einsum("nji,nj->ni", R0[b], P - t0[b])
    return t[b] + np.einsum("nij,nj->ni", R[b], local), b


# ---------------------------------------------------------------------------------------------
# Trunk (Figure 2)
# ---------------------------------------------------------------------------------------------

def trunk_figure(r, path=None, dpi=110):
    a = r.arrays
    skin0, F = a["skin/vertices"], a["skin/faces"]
    skin1 = _deformed_skin(a)
    b0, b1, BF = _initial_brace(a), a["state/brace/vertices"], a["brace/faces"]
    disp = np.linalg.norm(skin1 - skin0, axis=1) * 1e3  # mm, per skin vertex
    dmax = max(float(disp.max()), 1e-6)
    norm = colors.Normalize(0.0, dmax)
    cmap = colormaps["inferno"]
    face_disp = disp[F].mean(1)
    disp_rgb = cmap(0.12 + 0.8 * norm(face_disp))[:, :3]

    views = [("frontal", view_basis(0, 0)), ("oblique (front right)", view_basis(-42, 14))]
    cols = [("before: rest trunk, initial brace", [Layer(skin0, F, SKIN)], [Layer(b0, BF, BRACE, 0.45)]),
            ("after: deformed trunk, optimised brace", [Layer(skin1, F, SKIN)], [Layer(b1, BF, BRACE, 0.45)]),
            ("after: trunk displacement |u|", [Layer(skin1, F, disp_rgb)], [])]
    fig = Figure(figsize=(11.5, 9.4))
    fig.subplots_adjust(left=0.02, right=0.90, top=0.90, bottom=0.03, wspace=0.02, hspace=0.08)
    m = r.metrics
    fig.suptitle(f"{r.id}: brace before and after optimisation — Cobb {m['cobb_rest_deg']:.1f}° → "
                 f"{m['cobb_deg']:.1f}°, total contact force {m['total_force_N']:.0f} N", fontsize=13)
    allpts = np.concatenate([skin0, skin1, b0, b1])
    for i, (vname, B) in enumerate(views):
        pts2 = (allpts @ B.T)[:, :2]
        for j, (title, layers, overlays) in enumerate(cols):
            ax = fig.add_subplot(2, 3, 3 * i + j + 1)
            render(ax, layers, B, overlays)
            frame(ax, pts2)
            if i == 0:
                ax.set_title(title, fontsize=10.5)
            if j == 0:
                ax.text(-0.02, 0.5, vname, transform=ax.transAxes, rotation=90, va="center", ha="right", fontsize=10.5)
            if i == 0:  # patient's sides in the frontal view
                ax.text(0.03, 0.02, "R", transform=ax.transAxes, fontsize=11, color="0.35", weight="bold")
                ax.text(0.95, 0.02, "L", transform=ax.transAxes, fontsize=11, color="0.35", weight="bold")
    cax = fig.add_axes([0.915, 0.25, 0.014, 0.5])
    sm = cm.ScalarMappable(norm=colors.Normalize(0.0, dmax), cmap=colors.ListedColormap(
        cmap(np.linspace(0.12, 0.92, 256))))
    fig.colorbar(sm, cax=cax, label="skin displacement |u| (mm)")
    fig.text(0.02, 0.005, "frontal view from the front: the patient's right (R) is on the viewer's left. "
             "Purple: brace (semi-transparent).", fontsize=8.5, color="0.3")
    return _save(fig, path, dpi) if path is not None else fig


# ---------------------------------------------------------------------------------------------
# Spine (frontal radiograph)
# ---------------------------------------------------------------------------------------------

def _perp_up(d):
    """Unit normal to a 2D direction, pointing up (+y)."""
    n = np.stack([-d[:, 1], d[:, 0]], 1)
    return n * np.where(n[:, 1] < 0, -1.0, 1.0)[:, None]


def _unit2(v):
    v = v[:, :2]
    v = v * np.where(v[:, 0] < 0, -1.0, 1.0)[:, None]
    return v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-300)


def spine_geometry(a, deformed):
    """Frontal-plane vertebra centres (n,2), endplate directions and body corners."""
    idx = a["spine/bone_index"].astype(np.int64)
    t = a["state/bones/translation" if deformed else "bones/rest_translation"][idx]
    R = a["state/bones/rotation" if deformed else "bones/rest_rotation"][idx]
    ds = _unit2(np.einsum("nij,nj->ni", R, a["spine/endplate_sup"]))
    di = _unit2(np.einsum("nij,nj->ni", R, a["spine/endplate_inf"]))
    c = t[:, :2]
    y0 = a["bones/rest_translation"][idx][:, :2]
    gap = np.linalg.norm(np.diff(y0, axis=0), axis=1)
    sp = np.empty(len(c))
    sp[0], sp[-1] = gap[0], gap[-1]
    sp[1:-1] = 0.5 * (gap[:-1] + gap[1:])
    h, w = 0.36 * sp, 0.72 * sp * np.linspace(1.25, 1.7, len(c))  # half height, half width
    sup_mid = c + h[:, None] * _perp_up(ds)
    inf_mid = c - h[:, None] * _perp_up(di)
    corners = np.stack([sup_mid - w[:, None] * ds, sup_mid + w[:, None] * ds,
                        inf_mid + w[:, None] * di, inf_mid - w[:, None] * di], 1)
    return {"c": c, "ds": ds, "di": di, "sup_mid": sup_mid, "inf_mid": inf_mid, "w": w, "corners": corners}


def _skin_outline(V, nbins=40, y_rest=None):
    """Frontal outline (y, x_min, x_max) per height band. Bands are taken on the rest heights
    of the vertices (y_rest) so a deformed skin keeps whole rings in one band."""
    y = V[:, 1]
    yb = y if y_rest is None else y_rest
    edges = np.linspace(yb.min(), yb.max(), nbins + 1)
    k = np.clip(np.digitize(yb, edges) - 1, 0, nbins - 1)
    ys, lo, hi = [], [], []
    for i in range(nbins):
        s = k == i
        if s.any():
            ys.append(y[s].mean())
            lo.append(V[s, 0].min())
            hi.append(V[s, 0].max())
    return np.array(ys), np.array(lo), np.array(hi)


def _draw_spine(ax, a, names, deformed, cobb_deg, ends, ref=None):
    bg = "#0d1117"
    ax.set_facecolor(bg)
    skin = _deformed_skin(a) if deformed else a["skin/vertices"]
    ys, lo, hi = _skin_outline(skin, y_rest=a["skin/vertices"][:, 1])
    ax.fill_betweenx(ys, lo, hi, color="#1f2733", lw=0)
    P, b = _bone_points(a, deformed)
    if len(P):
        vert = np.isin(b, a["spine/bone_index"])
        ax.scatter(P[~vert, 0], P[~vert, 1], s=2.5, c="#7d8896", alpha=0.55, lw=0)
    g = spine_geometry(a, deformed)
    ax.add_collection(PolyCollection(g["corners"], facecolors="#d5dbe3", edgecolors="#f5f7fa", linewidths=0.6,
                                     alpha=0.92))
    if ref is not None:
        ax.plot(ref["c"][:, 0], ref["c"][:, 1], ls="--", color="#6fa8dc", lw=1.1, label="rest centre line")
    ax.plot(g["c"][:, 0], g["c"][:, 1], "-o", color="#ff6b6b", ms=2.5, lw=1.2,
            label="braced centre line" if deformed else "centre line")
    iu, il = ends
    L = 3.2 * g["w"].max()
    segs = [np.stack([g["sup_mid"][iu] - L * g["ds"][iu], g["sup_mid"][iu] + L * g["ds"][iu]]),
            np.stack([g["inf_mid"][il] - L * g["di"][il], g["inf_mid"][il] + L * g["di"][il]])]
    ax.add_collection(LineCollection(segs, colors="#ffd43b", linewidths=1.6))
    for k, (seg, lab) in enumerate(zip(segs, (f"{names[iu]} superior endplate", f"{names[il]} inferior endplate"))):
        left = seg[np.argmin(seg[:, 0])]
        ax.annotate(lab, xy=left, xytext=(2, 5 if k == 0 else -12), textcoords="offset points", color="#ffd43b",
                    fontsize=8.5)
    for i in range(len(names)):
        if i % 2 == 0 or i in ends:
            ax.text(g["c"][i, 0] - 1.9 * g["w"][i], g["c"][i, 1], names[i], color="#aab4c0", fontsize=7,
                    ha="right", va="center")
    ax.text(0.5, 0.985, f"Cobb {cobb_deg:.1f}°  ({names[iu]}–{names[il]})", transform=ax.transAxes,
            ha="center", va="top", color="#ffd43b", fontsize=12, weight="bold",
            bbox=dict(facecolor=bg, edgecolor="#ffd43b", boxstyle="round,pad=0.3", alpha=0.9))
    return g


def spine_figure(r, path=None, dpi=110):
    a = r.arrays
    names = [str(n) for n in a["spine/names"]]
    idx = a["spine/bone_index"].astype(np.int64)
    _, iu0, il0 = cobb_angle(a["bones/rest_rotation"][idx], a["spine/endplate_sup"], a["spine/endplate_inf"])
    psi1, iu1, il1 = cobb_angle(a["state/bones/rotation"][idx], a["spine/endplate_sup"], a["spine/endplate_inf"])
    m = r.metrics
    ends1 = (iu1, il1)
    if m.get("cobb_upper_end") in names and m.get("cobb_lower_end") in names:
        ends1 = (names.index(m["cobb_upper_end"]), names.index(m["cobb_lower_end"]))
    fig = Figure(figsize=(10.5, 8.6), facecolor="white")
    fig.subplots_adjust(left=0.03, right=0.97, top=0.9, bottom=0.07, wspace=0.05)
    fig.suptitle(f"{r.id}: frontal radiograph of the simulated spine (viewed from the front)", fontsize=13)
    skin_all = np.concatenate([a["skin/vertices"], _deformed_skin(a)])
    ref = None
    axes = []
    for k, (title, deformed, psi, ends) in enumerate((
            ("rest (no brace)", False, m["cobb_rest_deg"], (iu0, il0)),
            ("in the optimised brace", True, m["cobb_deg"], ends1))):
        ax = fig.add_subplot(1, 2, k + 1)
        g = _draw_spine(ax, a, names, deformed, psi, ends, ref=ref)
        if not deformed:
            ref = g
        ax.set_title(title, fontsize=11)
        # frame: the thorax/abdomen around the spine
        x = skin_all[:, 0]
        y = spine_geometry(a, False)["c"][:, 1]
        span_y = y.max() - y.min()
        ax.set_xlim(x.min() - 0.01, x.max() + 0.01)
        ax.set_ylim(y.min() - 0.12 * span_y, y.max() + 0.16 * span_y)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
        ax.text(0.02, 0.015, "R", transform=ax.transAxes, color="white", fontsize=12, weight="bold")
        ax.text(0.95, 0.015, "L", transform=ax.transAxes, color="white", fontsize=12, weight="bold")
        axes.append(ax)
    axes[1].legend(loc="lower center", fontsize=8, facecolor="#0d1117", edgecolor="#555", labelcolor="white",
                   framealpha=0.9)
    red = m["cobb_rest_deg"] - m["cobb_deg"]
    pct = 100 * red / m["cobb_rest_deg"] if m["cobb_rest_deg"] else float("nan")
    fig.text(0.5, 0.02, f"in-brace correction {red:.1f}° ({pct:.0f} %); yellow: the endplates of the end "
             "vertebrae (Cobb lines); grey dots: ribs, sternum and pelvis sample points",
             ha="center", fontsize=9, color="0.25")
    return _save(fig, path, dpi) if path is not None else fig


# ---------------------------------------------------------------------------------------------
# Pressure
# ---------------------------------------------------------------------------------------------

def unrolled_coordinates(points, center):
    """(angle_deg, height_m): angle around the vertical axis through `center` (x, z), 0 at the
    back, positive toward the patient's right, ±180 at the front; as seen from behind."""
    dx = points[:, 0] - center[0]
    dz = points[:, 2] - center[1]
    return np.degrees(np.arctan2(-dx, -dz)), points[:, 1]


def pressure_figure(r, path=None, dpi=110):
    a = r.arrays
    P = a["state/brace/vertex_pressure_Pa"] / 1e3  # kPa, per brace vertex
    Vref, BF = a["brace/vertices"], a["brace/faces"]
    Q = Vref
    cx = float(a["brace/center_x_m"]) if "brace/center_x_m" in a else 0.0
    center = (cx, float(Vref[:, 2].mean()))
    ang, hgt = unrolled_coordinates(Q, center)
    pmax = max(float(P.max()), 1e-9)
    norm = colors.Normalize(0.0, pmax)
    cmap = colormaps["viridis"]
    fig = Figure(figsize=(13, 6.2))
    gs = fig.add_gridspec(1, 4, width_ratios=[2.3, 1.25, 1.25, 0.06], left=0.05, right=0.94, top=0.86,
                          bottom=0.11, wspace=0.06)
    m = r.metrics
    w, ps = a.get("state/contact/area_m2"), a.get("state/contact/pressure_Pa")
    area_c = float(w[ps > 0].sum()) * 1e4 if w is not None else None
    peak = m.get("peak_pressure_kPa", pmax)
    fig.suptitle(f"{r.id}: contact pressure on the optimised brace — total force {m['total_force_N']:.0f} N, "
                 f"peak {peak:.1f} kPa" + (f", contact area {area_c:.0f} cm²" if area_c is not None else ""),
                 fontsize=13)
    ax = fig.add_subplot(gs[0])
    on = P > 0
    ax.scatter(ang[~on], hgt[~on] * 100, s=4, c="#d9d9d9", lw=0, label="no contact")
    order = np.argsort(P[on])
    ax.scatter(ang[on][order], hgt[on][order] * 100, s=9, c=P[on][order], cmap=cmap, norm=norm, lw=0)
    for k, y in enumerate(a["brace/heights_m"]):
        ax.axhline(y * 100, color="0.45", ls=":", lw=0.9)
        ax.text(183, y * 100, f"ȳ{k + 1}", va="center", fontsize=8.5, color="0.3")
    ax.set_xlim(-182, 182)
    ax.set_xticks([-180, -90, 0, 90, 180])
    ax.set_xticklabels(["front\n(left edge)", "patient's\nleft side", "back\n(hinge)", "patient's\nright side",
                        "front\n(right edge)"], fontsize=8.5)
    ax.set_ylabel("height above S1 (cm)")
    ax.set_title("unrolled brace (seen from behind; vertices of the reference brace)", fontsize=10)
    ax.grid(alpha=0.25)
    fp = P[BF].mean(1)  # per-face pressure for the 3D views
    fc = np.where((fp > 0)[:, None], cmap(norm(fp))[:, :3], np.array([0.86, 0.86, 0.86]))
    V1 = a["state/brace/vertices"]
    skin1, SF = _deformed_skin(a), a["skin/faces"]
    pts = np.concatenate([V1])
    for k, (title, B) in enumerate((("posterior view", view_basis(180, 8)), ("anterior view", view_basis(0, 8)))):
        ax3 = fig.add_subplot(gs[k + 1])
        ymask = (skin1[SF, 1].mean(1) > V1[:, 1].min() - 0.05) & (skin1[SF, 1].mean(1) < V1[:, 1].max() + 0.05)
        render(ax3, [Layer(skin1, SF[ymask], SKIN * 0.9, 1.0)], B, [Layer(V1, BF, fc, 1.0, shade=True)])
        frame(ax3, (pts @ B.T)[:, :2])
        ax3.set_title(title, fontsize=10)
        sides = ("L", "R") if k == 0 else ("R", "L")
        ax3.text(0.02, 0.01, sides[0], transform=ax3.transAxes, fontsize=11, weight="bold", color="0.35")
        ax3.text(0.92, 0.01, sides[1], transform=ax3.transAxes, fontsize=11, weight="bold", color="0.35")
    cax = fig.add_subplot(gs[3])
    fig.colorbar(cm.ScalarMappable(norm=norm, cmap=cmap), cax=cax, label="contact pressure (kPa)")
    return _save(fig, path, dpi) if path is not None else fig


# ---------------------------------------------------------------------------------------------
# Convergence
# ---------------------------------------------------------------------------------------------

def convergence_figure(r, rf, path=None, dpi=110):
    fig = Figure(figsize=(11, 7.6))
    fig.subplots_adjust(left=0.08, right=0.98, top=0.9, bottom=0.08, hspace=0.32, wspace=0.22)
    title = f"{r.id}: brace optimisation (L-BFGS-B) — adjoint"
    if rf is not None:
        title += " vs finite-difference gradients"
    fig.suptitle(title, fontsize=13)
    panels = (("objective", "objective L", False), ("cobb_deg", "Cobb angle (deg)", False),
              ("force_N", "total contact force (N)", False), ("objective", "objective L", True))
    runs = [(r, "adjoint", ADJ_COLOR, "-", "o")] + ([(rf, "finite differences", FD_COLOR, "--", "s")] if rf else [])
    for k, (col, label, vs_time) in enumerate(panels):
        ax = fig.add_subplot(2, 2, k + 1)
        for run, name, color, ls, mk in runs:
            y = run.col(col)
            if y is None:
                continue
            if vs_time:
                t = run.col("seconds")
                if t is None:
                    continue
                longest = max(r.optimization["wall_s"], rf.optimization["wall_s"] if rf else 0)
                x, unit = (t / 60.0, "min") if longest > 300 else (t, "s")
                ax.set_xlabel(f"wall time ({unit})")
                lab = f"{name}: {run.optimization['wall_s'] / 60:.2f} min"
            else:
                x = np.arange(len(y))
                ax.set_xlabel("step (0 = initial design)")
                lab = f"{name} ({run.optimization['steps']} steps)"
            ax.plot(x, y, ls=ls, marker=mk, ms=3.5, color=color, lw=1.6, label=lab)
        if col == "cobb_deg":
            ax.axhline(r.metrics["cobb_rest_deg"], color="0.5", ls=":", lw=1)
            ax.text(0.99, r.metrics["cobb_rest_deg"], "rest (no brace) ", transform=ax.get_yaxis_transform(),
                    ha="right", va="top", fontsize=8, color="0.4")
        ax.set_ylabel(label)
        ax.set_title(label + (" vs wall time" if vs_time else " per step"), fontsize=10.5)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8.5)
    return _save(fig, path, dpi) if path is not None else fig


# ---------------------------------------------------------------------------------------------
# Cohort
# ---------------------------------------------------------------------------------------------

def cohort_figure(cohort, path=None, dpi=110):
    ids = [r.id for r, _ in cohort]
    x = np.arange(len(ids))
    before = np.array([r.metrics["cobb_rest_deg"] for r, _ in cohort])
    after = np.array([r.metrics["cobb_deg"] for r, _ in cohort])
    force = np.array([r.metrics["total_force_N"] for r, _ in cohort])
    t_adj = np.array([r.optimization["wall_s"] / 60 for r, _ in cohort])
    t_fd = np.array([rf.optimization["wall_s"] / 60 if rf else np.nan for _, rf in cohort])
    has_fd = bool(np.isfinite(t_fd).any())
    fig = Figure(figsize=(13, 4.8))
    fig.subplots_adjust(left=0.06, right=0.985, top=0.83, bottom=0.12, wspace=0.28)
    red = before - after
    fig.suptitle(f"cohort ({len(ids)} subjects): Cobb {before.mean():.1f}° → {after.mean():.1f}° "
                 f"(−{red.mean():.1f}°), force {force.mean():.0f} N on average", fontsize=13)
    bw = 0.38
    ax = fig.add_subplot(1, 3, 1)
    ax.bar(x - bw / 2, before, bw, color=BEFORE_COLOR, label="before (rest)")
    ax.bar(x + bw / 2, after, bw, color=AFTER_COLOR, label="after (in brace)")
    for i in range(len(ids)):
        pct = 100 * red[i] / before[i] if before[i] else float("nan")
        ax.text(x[i], max(before[i], after[i]) + 0.02 * before.max(), f"−{red[i]:.1f}°\n({pct:.0f} %)",
                ha="center", va="bottom", fontsize=8)
    ax.set_xticks(x, ids)
    ax.set_ylabel("Cobb angle (deg)")
    ax.set_ylim(0, before.max() * 1.42 if before.max() > 0 else 1)
    ax.set_title("Cobb angle before / after", fontsize=10.5)
    ax.legend(fontsize=8.5, loc="upper center", ncol=2)
    ax.grid(axis="y", alpha=0.3)
    ax = fig.add_subplot(1, 3, 2)
    ax.bar(x, force, 0.6, color="#7a4fb3")
    for i in range(len(ids)):
        ax.text(x[i], force[i], f"{force[i]:.0f}", ha="center", va="bottom", fontsize=8.5)
    ax.set_xticks(x, ids)
    ax.set_ylabel("total contact force (N)")
    ax.set_ylim(0, force.max() * 1.18 if force.max() > 0 else 1)
    ax.set_title("contact force of the optimised brace", fontsize=10.5)
    ax.grid(axis="y", alpha=0.3)
    ax = fig.add_subplot(1, 3, 3)
    if has_fd:
        ax.bar(x - bw / 2, t_adj, bw, color=ADJ_COLOR, label="adjoint")
        ax.bar(x + bw / 2, np.nan_to_num(t_fd), bw, color=FD_COLOR, label="finite differences")
        for i in range(len(ids)):
            if np.isfinite(t_fd[i]) and t_adj[i] > 0:
                ax.text(x[i], max(t_adj[i], t_fd[i]), f"{t_fd[i] / t_adj[i]:.1f}×", ha="center", va="bottom",
                        fontsize=8.5)
        ax.legend(fontsize=8.5, loc="upper center", ncol=2)
        for i in range(len(ids)):
            if not np.isfinite(t_fd[i]):
                ax.text(x[i] + bw / 2, 0, "no fd", ha="center", va="bottom", fontsize=7.5, color="0.4", rotation=90)
    else:
        ax.bar(x, t_adj, 0.6, color=ADJ_COLOR, label="adjoint")
    top = np.nanmax(np.concatenate([t_adj, t_fd])) if len(ids) else 1
    ax.set_ylim(0, top * 1.32 if top > 0 else 1)
    ax.set_xticks(x, ids)
    ax.set_ylabel("optimisation time (min)")
    ax.set_title("run time" + (" and speed-up (fd / adjoint)" if has_fd else ""), fontsize=10.5)
    ax.grid(axis="y", alpha=0.3)
    return _save(fig, path, dpi) if path is not None else fig


def subject_figures(r, rf, outdir, dpi=110):
    outdir = Path(outdir)
    return [trunk_figure(r, outdir / f"{r.id}_trunk.png", dpi),
            spine_figure(r, outdir / f"{r.id}_spine.png", dpi),
            pressure_figure(r, outdir / f"{r.id}_pressure.png", dpi),
            convergence_figure(r, rf, outdir / f"{r.id}_convergence.png", dpi),
            sagittal_figure(r, outdir / f"{r.id}_sagittal.png", dpi)]


__all__ = ["trunk_figure", "spine_figure", "pressure_figure", "convergence_figure", "cohort_figure",
           "subject_figures", "pareto_figure", "sagittal_figure"]
