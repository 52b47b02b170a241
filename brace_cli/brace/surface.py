r"""The brace's inner surface as a smooth gap field in a half's frame (docs/design.md 4.3).

Reference shell
---------------
S̄ (the offset skin, both halves) is written once as a radius about a vertical axis
(x = c, z = z0):

    a = x̄ − c,  b = z̄ − z0,  ρ = √(a² + b²),  θ = atan2(a, −b)      (θ = 0 at the back, +π/2 at
                                                                       the patient's left, ±π in front)
    S̄ = {ρ = R̄(θ, ȳ)},

R̄ a tensor-product B-spline of degree 5, periodic in θ (uniform knots on [−π, π)) and with
uniform simple knots in ȳ, fitted by least squares to S̄'s vertices with a small second-difference
(P-spline) penalty that also fills the front opening, where S̄ has no vertices
(``fit_reference_shell``).

Gap and distance
----------------
For a point ℓ in a half's frame, x̄(ℓ; p) is the inverse design map (``design_map``) and

    g(ℓ; p) = R̄(θ(x̄), ȳ) − ρ(x̄),      φ = g / ‖∇_ℓ g‖,

so φ > 0 is clearance (the point is inside the brace) and φ < 0 penetration (the skin point is
beyond the brace's inner surface); φ is the first-order signed distance in metres. With
G = ∇g, H = ∇²g, T = ∇³g, n = ‖G‖ (ℓ-derivatives) and ∂ one design parameter:

    ∇φ   = G/n − g HG/n³
    ∇²φ  = H/n − (G (HG)ᵀ + HG Gᵀ)/n³ − g (T·G + H²)/n³ + 3 g HG (HG)ᵀ/n⁵
    ∂φ   = ∂g/n − g (G·∂G)/n³
    ∂∇φ  = ∂G/n − G (G·∂G)/n³ − ∂g HG/n³ − g (∂H G + H ∂G)/n³ + 3 g HG (G·∂G)/n⁵

so ∇²φ needs third ℓ-derivatives of g: of R̄ and of s(ȳ), e(ȳ). All are C⁴ (degree 5), so
∇²φ is C¹ and the contact energy C² with a Lipschitz Hessian across every knot.

Window
------
Per half (side +1 left, x̄ > c, θ > 0; −1 right), a product of C³ smoothsteps S (degree 7)

    w = S((ȳ − y_b)/δ_r) S((y_t − ȳ)/δ_r) · S((θ_e(ȳ) − side θ)/Δ_f) · S((side θ + Δ_s)/(2Δ_s)),

fading contact to zero over δ_r at the bottom and top rims y_b, y_t, over an arc δ_f
(Δ_f = δ_f / R at the front edge) before the front edge angle θ_e(ȳ) (a degree-5 least-squares
spline through the edge vertices), and sharing the back seam between the halves over an arc of
±δ_s (the two seam factors sum to 1). Everything is a function of (θ, ȳ) of the reference
point, so the rims move with the design.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import NdBSpline, PPoly, make_lsq_spline
from scipy.sparse import csr_array

from brace_cli.brace.design_map import Jet, compose, inverse_design_map, pull_back, smoothstep
from brace_cli.brace.geometry import LEFT, RIGHT, brace_points
from brace_cli.brace.polar import UniformTensorSpline, polar_derivatives
from brace_cli.mechanics.energies.gap_contact import FieldJet, frame_coordinates, gap_contact_terms

__all__ = ["SURFACE_DEFAULTS", "BraceSurface", "UniformTensorSpline", "brace_contact", "fit_reference_shell",
           "half_frames", "normalized_gap", "polar_derivatives", "smoothstep"]

SURFACE_DEFAULTS = {
    "degree": 5,  # spline degree of R̄ (θ and ȳ) and of the front-edge curve
    "n_theta": 32,  # knot intervals of R̄ around the full circle
    "knot_spacing_y_m": 0.03,  # knot spacing of R̄ along the height (the brace range rounded up)
    "smoothing": 1e-4,  # P-spline penalty weight, relative to the mean diagonal of BᵀB
    "rim_fade_m": 0.01,  # δ_r
    "front_fade_m": 0.01,  # δ_f (arc length)
    "seam_blend_m": 0.01,  # δ_s (arc length, each side of the seam)
    "center_z_m": None,  # z0 of the axis; None: the mean over the rows of their z mid-range
}


@dataclass
class BraceSurface:
    """R̄(θ, ȳ) (an NdBSpline), the axis (c, z0), the rims and the front-edge curves of S̄."""

    radius: NdBSpline
    center_x: float
    center_z: float
    y_bottom: float
    y_top: float
    edge: tuple  # (left, right) make_lsq_spline of the front edge angle side·θ_e(ȳ) > 0
    fade: tuple  # (δ_r [m], Δ_f [rad], Δ_s [rad])

    def __post_init__(self):
        self._fast = UniformTensorSpline(self.radius)
        yy = np.linspace(self.y_bottom, self.y_top, 2001)  # a lower bound of θ_e on the brace
        self._edge_min = min(float(sp(yy).min()) for sp in self.edge) - 0.01
        # the edge curves as piecewise polynomials (breakpoints, coefficients) for surface_kernel
        pp = [PPoly.from_spline(sp) for sp in self.edge]
        self.edge_polynomials = tuple((np.ascontiguousarray(q.x, float), np.ascontiguousarray(q.c, float)) for q in pp)

    def radius_derivatives(self, theta, y, order=3):
        """{(i, j): ∂^(i+j) R̄/∂θ^i ∂ȳ^j (n,)} for i + j ≤ order (``UniformTensorSpline``)."""
        return self._fast.derivatives(theta, y, order)

    def fit_error(self, vertices):
        """Radial error R̄(θ, ȳ) − ρ at points of S̄ (n,) [m]."""
        f0 = polar_derivatives(np.asarray(vertices, float), self.center_x, self.center_z, 0)[0]
        return self.radius(f0[:, :2]) - f0[:, 2]

    # -- fields in (θ, ȳ, ρ) --------------------------------------------------------------------

    def _gap_polar(self, tyr, order):
        """g = R̄(θ, ȳ) − ρ as derivative arrays in (θ, ȳ, ρ), component axis of size 1."""
        R = self.radius_derivatives(tyr[:, 0], tyr[:, 1], order)
        n = len(tyr)
        out = [(R[0, 0] - tyr[:, 2])[:, None]]
        if order >= 1:
            out.append(np.stack([R[1, 0], R[0, 1], -np.ones(n)], axis=1)[:, None])
        if order >= 2:
            f2 = np.zeros((n, 1, 3, 3))
            f2[:, 0, 0, 0], f2[:, 0, 1, 1] = R[2, 0], R[0, 2]
            f2[:, 0, 0, 1] = f2[:, 0, 1, 0] = R[1, 1]
            out.append(f2)
        if order >= 3:
            f3 = np.zeros((n, 1, 3, 3, 3))
            for i in range(2):
                for j in range(2):
                    for k in range(2):
                        nt = 3 - (i + j + k)  # number of θ indices
                        f3[:, 0, i, j, k] = R[nt, 3 - nt]
            out.append(f3)
        return out

    def _window_polar(self, tyr, side, order):
        """w(θ, ȳ) of the module doc for one half, as derivative arrays in (θ, ȳ, ρ).

        Each factor S(u) is multiplied in only on the rows where u < 1 (elsewhere it is exactly 1
        with zero derivatives); the front edge curve is evaluated only where side·θ could be
        within the fade (above the curve's minimum over the brace minus the fade).
        """
        th, y = tyr[:, 0], tyr[:, 1]
        n = len(th)
        dr, df, ds = self.fade
        side = np.broadcast_to(np.asarray(side, float), th.shape)
        val, grad, hess = np.ones(n), np.zeros((n, 2)), np.zeros((n, 2, 2))

        def factor(i, u, ut, uy, uyy):
            """Multiply S(u) in on rows i; u affine in θ (slope ut), with ∂u/∂ȳ = uy, ∂²u/∂ȳ² = uyy."""
            S = smoothstep(u, order)
            v0, g0 = val[i], grad[i]
            if order >= 1:
                du = np.stack(np.broadcast_arrays(ut, uy, u)[:2], axis=1)
                fg = S[1][:, None] * du
            if order >= 2:
                fh = S[2][:, None, None] * du[:, :, None] * du[:, None, :]
                fh[:, 1, 1] += S[1] * uyy
                hess[i] = (hess[i] * S[0][:, None, None] + v0[:, None, None] * fh
                           + g0[:, :, None] * fg[:, None, :] + fg[:, :, None] * g0[:, None, :])
            if order >= 1:
                grad[i] = g0 * S[0][:, None] + v0[:, None] * fg
            val[i] = v0 * S[0]

        i = np.flatnonzero(y < self.y_bottom + dr)
        factor(i, (y[i] - self.y_bottom) / dr, 0.0, 1 / dr, 0.0)
        i = np.flatnonzero(y > self.y_top - dr)
        factor(i, (self.y_top - y[i]) / dr, 0.0, -1 / dr, 0.0)
        i = np.flatnonzero(side * th > self._edge_min - df)
        te = np.zeros((order + 1, len(i)))
        for b, sp in enumerate(self.edge):
            m = (side[i] > 0) if b == 0 else (side[i] < 0)
            for k in range(order + 1):
                te[k, m] = sp(y[i][m], nu=k)
        zero = np.zeros(len(i))
        factor(i, (te[0] - side[i] * th[i]) / df, -side[i] / df,
               te[1] / df if order >= 1 else zero, te[2] / df if order >= 2 else zero)
        i = np.flatnonzero(side * th < ds)
        factor(i, (side[i] * th[i] + ds) / (2 * ds), side[i] / (2 * ds), 0.0, 0.0)
        out = [val[:, None]]
        if order >= 1:
            g = np.zeros((n, 1, 3))
            g[:, 0, :2] = grad
            out.append(g)
        if order >= 2:
            h = np.zeros((n, 1, 3, 3))
            h[:, 0, :2, :2] = hess
            out.append(h)
        return out

    # -- gap field and window in a half's frame -------------------------------------------------

    def _in_xbar(self, field, xbar, order, *args):
        """[F0 (n,), F1 (n,3), …] of a field given in (θ, ȳ, ρ) as a function of x̄ (n,3)."""
        P = polar_derivatives(xbar, self.center_x, self.center_z, order)
        f = field(P[0], *args, order)
        if order == 0:
            return [f[0][:, 0]]
        j = compose(f, Jet(*P))
        return [a[:, 0] for a in (j.v, j.d1, j.d2, j.d3) if a is not None]

    def gap(self, ell, p, interp, order=3, design=True):
        """g(ℓ; p) = R̄ − ρ as a 1-component ``Jet`` (``design_map.pull_back``)."""
        xb = inverse_design_map(ell, p, interp, self.center_x, order, design, self.center_z)
        return pull_back(self._in_xbar(self._gap_polar, xb.v, order), xb)

    def window(self, ell, p, interp, side, order=2, design=True):
        """w(ℓ; p) of one half (module doc) as a 1-component ``Jet`` (ℓ-order ≤ 2)."""
        xb = inverse_design_map(ell, p, interp, self.center_x, order, design, self.center_z)
        return pull_back(self._in_xbar(self._window_polar, xb.v, order, side), xb)

    def fields(self, ell, p, interp, side, order=2, design=True, active_only=True):
        """(idx, φ, w) for ``gap_contact.gap_contact_terms``: the points of ell (n,3) in the
        frame of half ``side`` (+1 left, −1 right; scalar or (n,), one per point) with w > 0
        (and φ < 0 if active_only), and their φ and w as ``FieldJet``s with ℓ-derivatives up to
        ``order`` (0..2) and, if design, p-parts (p from order 1, pd1 at order 2).

        Staged, exactly: the window's value on the points inside the brace's height range (ȳ = ℓ_y)
        and on their half's side of the seam blend, g to first order on those with w > 0,
        everything on those also with φ < 0 (the others contribute exactly nothing).
        """
        ell = np.asarray(ell, float).reshape(-1, 3)
        side = np.broadcast_to(np.asarray(side, float), (len(ell),))
        idx = np.flatnonzero((ell[:, 1] > self.y_bottom) & (ell[:, 1] < self.y_top))
        xb = inverse_design_map(ell[idx], p, interp, self.center_x, 0, False, self.center_z).v
        th = np.arctan2(xb[:, 0] - self.center_x, self.center_z - xb[:, 2])
        keep = side[idx] * th > -self.fade[2]
        idx, xb = idx[keep], xb[keep]
        idx = idx[self._in_xbar(self._window_polar, xb, 0, side[idx])[0] > 0]
        if active_only and len(idx):
            idx = idx[self.gap(ell[idx], p, interp, 1, False).v[:, 0] < 0]  # φ has the sign of g
        design = design and order >= 1
        if len(idx) == 0:
            P, z = len(np.asarray(p)), lambda *s: np.zeros((0,) + s)  # noqa: E731
            parts = (((3,), order >= 1), ((3, 3), order >= 2), ((P,), design), ((P, 3), design and order >= 2))
            e = FieldJet(z(), *(z(*s) if ok else None for s, ok in parts))
            return idx, e, e
        xb = inverse_design_map(ell[idx], p, interp, self.center_x, order + 1, design, self.center_z)
        gj = pull_back(self._in_xbar(self._gap_polar, xb.v, order + 1), xb)
        low = lambda a, m: a if order >= m else None  # noqa: E731
        xbw = Jet(xb.v, low(xb.d1, 1), low(xb.d2, 2), None, xb.p, low(xb.pd1, 2), p_components=xb.p_components)
        wj = pull_back(self._in_xbar(self._window_polar, xb.v, order, side[idx]), xbw)
        w = FieldJet(*(None if a is None else a[:, 0] for a in (wj.v, wj.d1, wj.d2, wj.p, wj.pd1)))
        return idx, normalized_gap(gj, order, design), w


def normalized_gap(gj, order=2, design=True):
    """φ = g/‖∇g‖ (module doc) from a 1-component Jet of g, as a ``FieldJet`` with ℓ-derivatives
    up to ``order`` (g to order + 1) and, if design, p (order ≥ 1) and pd1 (order 2)."""
    g, G = gj.v[:, 0], gj.d1[:, 0]
    n = np.sqrt(np.einsum("ni,ni->n", G, G))
    i1 = 1 / n
    out = {"v": g * i1}
    if order >= 1:
        H = gj.d2[:, 0]
        HG = np.einsum("nij,nj->ni", H, G)
        i3, i5 = i1 ** 3, i1 ** 5
        out["d1"] = G * i1[:, None] - (g * i3)[:, None] * HG
    if order >= 2:
        T = gj.d3[:, 0]
        outer = lambda a, b: a[:, :, None] * b[:, None, :]  # noqa: E731
        c = lambda a: a[:, None, None]  # noqa: E731
        out["d2"] = (H * c(i1) - (outer(G, HG) + outer(HG, G)) * c(i3)
                     - (np.einsum("nijk,nk->nij", T, G) + H @ H) * c(g * i3) + outer(HG, HG) * c(3 * g * i5))
    if design and order >= 1:
        gp, Gp = gj.p[:, 0], gj.pd1[:, 0]  # (n,P), (n,P,3)
        GGp = np.einsum("ni,npi->np", G, Gp)
        out["p"] = gp * i1[:, None] - GGp * (g * i3)[:, None]
    if design and order >= 2:
        Hp = gj.pd2[:, 0]  # (n,P,3,3)
        dHG = np.einsum("npij,nj->npi", Hp, G) + np.einsum("nij,npj->npi", H, Gp)
        out["pd1"] = (Gp * i1[:, None, None] - G[:, None, :] * (GGp * i3[:, None])[:, :, None]
                      - (gp * i3[:, None])[:, :, None] * HG[:, None, :] - dHG * (g * i3)[:, None, None]
                      + HG[:, None, :] * (GGp * (3 * g * i5)[:, None])[:, :, None])
    return FieldJet(**out)


# ---------------------------------------------------------------------------------------------
# Fitting
# ---------------------------------------------------------------------------------------------


def _rows(V, mask):
    """Unique heights (rows) of the vertices V[mask] and, per row, the indices into V."""
    idx = np.flatnonzero(mask)
    y = np.round(V[idx, 1], 12)
    levels, inv = np.unique(y, return_inverse=True)
    return levels, [idx[inv == i] for i in range(len(levels))]


def _check_star_shaped(V, half, th, F):
    """Every row edge (both ends at one height, one half) joins θ-neighbours of its row."""
    key = half * 1e3 + np.round(V[:, 1], 9)
    order = np.lexsort((th, key))
    rank = np.empty(len(V), np.int64)
    rank[order] = np.arange(len(V))
    E = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    row = key[E[:, 0]] == key[E[:, 1]]
    bad = row & (np.abs(rank[E[:, 0]] - rank[E[:, 1]]) != 1)
    if np.any(bad):
        v = E[np.argmax(bad), 0]
        raise ValueError(f"the reference shell's row at y = {V[v, 1]:.4f} m (half {half[v]}) is not "
                         "star-shaped about the brace axis")


def fit_reference_shell(vertices, half, center_x, faces=None, cfg=None) -> BraceSurface:
    """R̄, the front edges and the window of S̄ (vertices (nv,3), half (nv,) 0 left / 1 right).

    S̄ is a structured grid: its vertices lie on horizontal rows (equal ȳ), each half's row
    running from the back seam to the front edge. The axis z0 is the mean over the rows of the
    middle of the row's z-extent. With ``faces`` (nf,3), each row must be star-shaped about the
    axis: every mesh edge within a row joins two vertices that are neighbours in the row's
    θ order (a ValueError names the first row that is not). ``cfg``: SURFACE_DEFAULTS keys.
    """
    c = dict(SURFACE_DEFAULTS, **(cfg or {}))
    unknown = set(c) - set(SURFACE_DEFAULTS)
    if unknown:
        raise ValueError(f"unknown surface configuration keys: {sorted(unknown)}")
    V = np.asarray(vertices, float)
    half = np.asarray(half)
    k = int(c["degree"])
    levels, rows = _rows(V, np.ones(len(V), bool))
    z0 = c["center_z_m"]
    z0 = float(np.mean([0.5 * (V[r, 2].min() + V[r, 2].max()) for r in rows]) if z0 is None else z0)
    f0 = polar_derivatives(V, center_x, z0, 0)[0]
    th, y, rho = f0[:, 0], f0[:, 1], f0[:, 2]
    yb, yt = float(levels[0]), float(levels[-1])
    if faces is not None:
        _check_star_shaped(V, half, th, np.asarray(faces, np.int64))

    # R̄: periodic in θ (n_theta intervals on [−π, π)), uniform in ȳ
    nth = int(c["n_theta"])
    t_th = -np.pi + 2 * np.pi / nth * np.arange(-k, nth + k + 1)
    ny = max(int(np.ceil((yt - yb) / float(c["knot_spacing_y_m"]))), 1)
    hy = (yt - yb) / ny
    t_y = yb + hy * np.arange(-k, ny + k + 1)
    nyc = ny + k
    Bm = NdBSpline.design_matrix(np.stack([th, y], 1), (t_th, t_y), (k, k))
    Bfull = csr_array((Bm.data, Bm.indices, Bm.indptr), shape=(len(V), (nth + k) * nyc))  # trailing empty columns
    wrap = np.zeros((nth + k, nth))
    wrap[np.arange(nth + k), np.arange(nth + k) % nth] = 1.0
    Wm = np.kron(wrap, np.eye(nyc))  # free (nth, nyc) -> full (nth + k, nyc) coefficients
    B = Bfull @ Wm
    Dth = np.roll(np.eye(nth), -1, 1) - 2 * np.eye(nth) + np.roll(np.eye(nth), 1, 1)
    Dy = np.diff(np.eye(nyc), 2, axis=0)
    D = np.vstack([np.kron(Dth, np.eye(nyc)), np.kron(np.eye(nth), Dy)])
    BtB = B.T @ B
    lam = float(c["smoothing"]) * np.mean(np.diag(BtB))
    coef = np.linalg.solve(BtB + lam * D.T @ D, B.T @ rho)
    radius = NdBSpline((t_th, t_y), (Wm @ coef).reshape(nth + k, nyc), (k, k))

    # front edges: per half and row the vertex farthest from the seam in angle
    edges, r_edge, r_seam = [], [], []
    for hf, side in ((0, 1.0), (1, -1.0)):
        lv, rws = _rows(V, half == hf)
        ang = [side * th[r] for r in rws]
        e = np.array([a.max() for a in ang])
        r_edge += [rho[r][np.argmax(a)] for r, a in zip(rws, ang)]
        r_seam += [rho[r][np.argmin(a)] for r, a in zip(rws, ang)]
        ne = max(min(ny, (len(lv) - 1) // 2), 1)
        te = np.r_[[lv[0]] * (k + 1), np.linspace(lv[0], lv[-1], ne + 1)[1:-1], [lv[-1]] * (k + 1)]
        edges.append(make_lsq_spline(lv, e, te, k))
    fade = (float(c["rim_fade_m"]), float(c["front_fade_m"]) / float(np.mean(r_edge)),
            float(c["seam_blend_m"]) / float(np.mean(r_seam)))
    return BraceSurface(radius, float(center_x), z0, yb, yt, tuple(edges), fade)


# ---------------------------------------------------------------------------------------------
# Both halves
# ---------------------------------------------------------------------------------------------


def half_frames(q, hinge_point):
    """[(side, o, u)] of the left (+1) and right (−1) half at the brace DoFs q (7,).

    o = h + t (the hinge point moved), u (3,3) with rows u_i = G e_i (``geometry.brace_points``
    of h + e_i, minus o), so that ℓ = h + u (x − o) is the half-frame position of x.
    """
    h = np.asarray(hinge_point, float)
    out = []
    for side, hf in ((1.0, LEFT), (-1.0, RIGHT)):
        X = brace_points(q, h + np.eye(3), np.full(3, hf), h)
        o = h + np.asarray(q, float)[:3]
        out.append((side, o, X - o))
    return out


def brace_contact(x, kappa, q, p, surface, interp, hinge_point, k_c, delta, order=2, design=True):
    """``gap_contact_terms`` of the points x (n,3) against both halves: [result per half] with
    the half's ``side``, ``o`` and ``u`` added (kappa (n,) = k_c a_k). The fields of both halves
    are evaluated in one call (points of the left half first)."""
    frames = half_frames(q, hinge_point)
    n = len(x)
    ell = np.concatenate([frame_coordinates(x, o, u, hinge_point) for _, o, u in frames])
    idx, phi, w = surface.fields(ell, p, interp, np.repeat([f[0] for f in frames], n), order, design)
    out = []
    for b, (side, o, u) in enumerate(frames):
        m = (idx >= b * n) & (idx < (b + 1) * n)
        take = lambda j: FieldJet(*(None if a is None else a[m] for a in j))  # noqa: E731
        r = gap_contact_terms(x, o, u, idx[m] - b * n, take(phi), take(w), kappa, k_c, delta, order, design)
        r.update(side=side, o=o, u=u)
        out.append(r)
    return out
