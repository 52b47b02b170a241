"""A small painter's-algorithm renderer for the report figures: orthographic projection,
depth-sorted triangles, Lambert shading, drawn into 2D matplotlib axes (so opaque and
translucent surfaces sort together). Coordinates as everywhere (docs/design.md 3.2): x lateral
(+x = patient's left), y up, z anterior.
"""
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import PolyCollection

from brace_cli.io.atomic import atomic_path


def save_figure(fig, path, dpi):
    """Write a matplotlib Figure as a PNG, atomically (Agg canvas); returns path."""
    FigureCanvasAgg(fig)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=dpi, facecolor=fig.get_facecolor())
    return path


def view_basis(azim_deg, elev_deg=0.0):
    """Rows (u right, v up, w toward the viewer) of an orthographic camera.

    azim 0 = frontal view from the front (anterior; the patient's left is on the viewer's
    right); azim > 0 moves the camera toward the patient's left, 180 = posterior view.
    """
    a, e = np.radians(azim_deg), np.radians(elev_deg)
    w = np.array([np.sin(a) * np.cos(e), np.sin(e), np.cos(a) * np.cos(e)])
    u = np.cross([0.0, 1.0, 0.0], w)
    u /= np.linalg.norm(u)
    v = np.cross(w, u)
    return np.stack([u, v, w])


class Layer:
    """A triangle mesh to render: base colour (3,) or per-face (m,3), alpha, shading."""

    def __init__(self, V, F, color, alpha=1.0, shade=True):
        self.V, self.F = np.asarray(V, float), np.asarray(F, np.int64)
        self.color = np.broadcast_to(np.asarray(color, float), (len(self.F), 3))
        self.alpha, self.shade = float(alpha), shade


def _shade(L, tri, light):
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    k = 0.38 + 0.62 * np.abs(n @ light) if L.shade else np.full(len(tri), 1.0)
    rgb = np.clip(L.color * k[:, None], 0, 1)
    return np.concatenate([rgb, np.full((len(tri), 1), L.alpha)], 1)


def depth_at(points_2d, tri):
    """Largest depth (nearest to the viewer) of the projected triangles `tri` (m,3,3) covering
    each 2D point, −inf where none does (a point-sampled depth buffer)."""
    out = np.full(len(points_2d), -np.inf)
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    e1, e2 = b[:, :2] - a[:, :2], c[:, :2] - a[:, :2]
    det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    ok = np.abs(det) > 1e-14
    a, b, c, e1, e2, det = a[ok], b[ok], c[ok], e1[ok], e2[ok], det[ok]
    for s in range(0, len(points_2d), 512):
        p = points_2d[s:s + 512, None, :] - a[None, :, :2]
        l1 = (p[..., 0] * e2[:, 1] - p[..., 1] * e2[:, 0]) / det
        l2 = (e1[:, 0] * p[..., 1] - e1[:, 1] * p[..., 0]) / det
        inside = (l1 >= -1e-9) & (l2 >= -1e-9) & (l1 + l2 <= 1 + 1e-9)
        z = a[:, 2] + l1 * (b[:, 2] - a[:, 2]) + l2 * (c[:, 2] - a[:, 2])
        out[s:s + 512] = np.where(inside, z, -np.inf).max(1, initial=-np.inf)
    return out


def render(ax, layers, basis, overlays=(), tolerance=0.02):
    """Draw opaque `layers` (depth-sorted together, painter's algorithm), then `overlays` on top:
    only the overlay triangles not hidden behind the opaque layers (depth test at the triangle
    centroid, `tolerance` metres), depth-sorted among themselves. Overlays are meshes that lie
    on or just outside the opaque ones (the brace over the skin), whose triangles are much smaller
    or larger than the skin's, so one painter's sort of both would mix them up."""
    light = np.array([-0.35, 0.45, 1.0])
    light /= np.linalg.norm(light)
    base_tri = []
    for group, is_overlay in ((layers, False), (overlays, True)):
        polys, fcs, depth, lws = [], [], [], []
        for L in group:
            if len(L.F) == 0:
                continue
            tri = (L.V @ basis.T)[L.F]
            fc = _shade(L, tri, light)
            d = tri[..., 2].mean(1)
            if is_overlay and base_tri:
                keep = d >= depth_at(tri.mean(1)[:, :2], np.concatenate(base_tri)) - tolerance
                tri, fc, d = tri[keep], fc[keep], d[keep]
            if not is_overlay:
                base_tri.append(tri)
            polys.append(tri[..., :2])
            fcs.append(fc)
            depth.append(d)
            lws.append(np.full(len(tri), 0.25 if L.alpha >= 1 else 0.0))
        if not polys:
            continue
        polys, fcs, depth, lws = (np.concatenate(x) for x in (polys, fcs, depth, lws))
        order = np.argsort(depth, kind="stable")
        ax.add_collection(PolyCollection(polys[order], facecolors=fcs[order], edgecolors=fcs[order],
                                         linewidths=lws[order], antialiaseds=True))


def frame(ax, points_2d, pad=0.04):
    """Equal-aspect limits around the projected points, no axes."""
    lo, hi = points_2d.min(0), points_2d.max(0)
    span = (hi - lo).max()
    c = 0.5 * (lo + hi)
    ax.set_xlim(c[0] - 0.5 * span - pad * span, c[0] + 0.5 * span + pad * span)
    ax.set_ylim(lo[1] - pad * span, hi[1] + pad * span)
    ax.set_aspect("equal")
    ax.set_axis_off()
