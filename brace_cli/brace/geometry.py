"""Brace geometry, design transform and brace kinematics (docs/design.md 4.4, paper Sec. 3.2).

Three layers, each a plain function of arrays:

1. ``build_brace``: the reference surface S̄ (the skin between the waist and the armpits,
   offset outward), split into a left and a right half with a front opening, plus the hinge
   point and the strap end points.
2. ``design_transform``: d(x̄; p) = (s(ȳ)(x̄ − c) + c + e(ȳ), ȳ, z̄), s and e interpolated in ȳ
   over K heights (brace/design_map.py: piecewise linear, the paper's, or smooth). Linear in p.
3. ``brace_points`` / ``brace_point_derivatives``: the 7 brace DoFs
   q = (tx, ty, tz, θx, θy, θz, α),

       X = R(θ) Ry(σ α/2) (d − h) + h + t,   R(θ) = Rz(θz) Ry(θy) Rx(θx),

   σ = −1 on the left half (index 0, x > c) and +1 on the right half (index 1), so α > 0
   closes the front opening. Exact first and second derivatives in q, and in p through d.

Conventions: metres; x lateral (+x = patient's left), y up, z anterior.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from brace_cli.geometry.rotations import axis_rotation
from brace_cli.geometry.triangles import vertex_normals
from brace_cli.io.config import pipeline_defaults

LEFT, RIGHT = 0, 1

#: The `brace` section of pipelines/default.yaml, read from there (the one source of the
#: defaults and of their reasons; docs/parameters.md, docs/brace.md).
BRACE_DEFAULTS = pipeline_defaults()["brace"]


def resolve_brace_config(cfg: dict | None = None) -> dict:
    """BRACE_DEFAULTS updated with ``cfg``; an unknown key is a ValueError (typos must not pass)."""
    out = dict(BRACE_DEFAULTS)
    if cfg:
        unknown = sorted(set(cfg) - set(BRACE_DEFAULTS))
        if unknown:
            raise ValueError(f"unknown brace configuration keys: {unknown}; known: {sorted(BRACE_DEFAULTS)}")
        out.update(cfg)
    if int(out["n_heights"]) < 2 or int(out["n_around"]) < 3:
        raise ValueError("brace resolution needs n_heights >= 2 and n_around >= 3")
    if int(out["n_straps"]) < 1:
        raise ValueError("n_straps must be >= 1")
    if not out["gap_m"] > 0 or not out["offset_m"] >= 0:
        raise ValueError("gap_m must be > 0 and offset_m >= 0")
    return out


def regularization_stiffness(cfg: dict | None = None) -> np.ndarray:
    """k (7,) = (k_t, k_t, k_t, k_r, k_r, k_r, k_hinge) for energies.regularization."""
    c = resolve_brace_config(cfg)
    kt, kr, kh = c["k_reg_translation_N_per_m"], c["k_reg_rotation_Nm_per_rad"], c["k_reg_hinge_Nm_per_rad"]
    return np.array([kt, kt, kt, kr, kr, kr, kh], dtype=float)


@dataclass
class BraceGeometry:
    """Reference brace S̄ and its design space. Index 0 = left half (x > c), 1 = right half."""

    vertices: np.ndarray  # (nv,3) reference surface S̄ (offset skin), both halves
    faces: np.ndarray  # (nf,3) int, outward oriented
    vertex_half: np.ndarray  # (nv,) int, 0 left / 1 right
    face_half: np.ndarray  # (nf,) int
    hinge_point: np.ndarray  # (3,) on the back seam at mid height; hinge axis is +y
    center_x: float  # frontal centre line c of the design transform (m)
    heights: np.ndarray  # (K,) design heights ȳ_k (m), strictly increasing
    design_initial: np.ndarray  # (2K,) = (1,…,1, 0,…,0); [x, z]: (4K,), the same twice
    design_bounds: np.ndarray  # (2K,2) rows: s_1..s_K then e_1..e_K ([x, z]: then t_1..t_K, f_1..f_K)
    strap_left: np.ndarray  # (ns,3) strap ends on the left half's front edge (reference)
    strap_right: np.ndarray  # (ns,3) strap ends on the right half's front edge (reference)
    levels: np.ndarray  # (n_heights,) y of the grid rows (levels[0] = y_bottom, levels[-1] = y_top)
    front_edge: np.ndarray  # (2, n_heights) int vertex indices of each half's front edge
    back_seam: np.ndarray  # (2, n_heights) int vertex indices of each half's back seam column

    @property
    def n_design(self) -> int:
        return 2 * len(self.heights)


# ---------------------------------------------------------------------------------------------
# Geometry
# ---------------------------------------------------------------------------------------------


def clamp_brace_range(skin_vertices, y_bottom, y_top, cfg=None):
    """(y_bottom, y_top) clamped into [y_min + bottom_margin, y_max − top_margin] of the skin.

    For callers that pick the waist/armpit levels from anatomy: the brace must stay on the
    trunk's side wall, away from the caps where cross-sections degenerate.
    """
    c = resolve_brace_config(cfg)
    y = np.asarray(skin_vertices, float)[:, 1]
    lo, hi = y.min() + c["bottom_margin_m"], y.max() - c["top_margin_m"]
    yb, yt = float(np.clip(y_bottom, lo, hi)), float(np.clip(y_top, lo, hi))
    if not yb < yt:
        raise ValueError(f"empty brace range after clamping to the skin: [{yb}, {yt}]")
    return yb, yt


def clamp_design_heights(heights, y_bottom, y_top, cfg=None):
    """Design heights clamped into [y_bottom + m, y_top − m] and made strictly increasing.

    docs/design.md 4.4: default heights are the end-vertebra and apex levels "clamped inside the
    brace"; two clamped heights that coincide are spread by 1 mm so the hat functions exist.
    """
    c = resolve_brace_config(cfg)
    m = c["height_margin_m"]
    h = np.clip(np.sort(np.asarray(heights, float)), y_bottom + m, y_top - m)
    for k in range(1, len(h)):  # keep strictly increasing after clamping
        h[k] = max(h[k], h[k - 1] + 1e-3)
    if h[-1] > y_top:
        raise ValueError("brace too short for the requested number of design heights")
    return h


def _section(V, F, VN, y):
    """Skin ∩ plane {y}: segments (s,2,·) with endpoints in (x,z) and interpolated normals (3D).

    A face spans the plane when its vertices are not all on the same side (side = y_v ≥ y);
    exactly two of its edges then cross, at t = (y − y_a)/(y_b − y_a), y_a ≠ y_b guaranteed.
    Vertex normals are interpolated linearly, which equals barycentric interpolation on the
    face: the offset surface is then continuous across faces (no facet jumps).
    """
    side = V[F, 1] >= y  # (m,3)
    span = side.any(1) & ~side.all(1)
    Fs = F[span]
    if len(Fs) == 0:
        raise ValueError(f"the skin has no cross-section at y = {y:.4f} m")
    ea = Fs[:, [0, 1, 2]]
    eb = Fs[:, [1, 2, 0]]
    cross = side[span][:, [0, 1, 2]] != side[span][:, [1, 2, 0]]
    rows, cols = np.nonzero(cross)
    cols = cols.reshape(-1, 2)  # exactly two crossing edges per spanning face
    a = np.take_along_axis(ea, cols, 1)
    b = np.take_along_axis(eb, cols, 1)
    t = (y - V[a, 1]) / (V[b, 1] - V[a, 1])
    P = V[a] + t[..., None] * (V[b] - V[a])  # (s,2,3)
    N = VN[a] + t[..., None] * (VN[b] - VN[a])
    return P[..., [0, 2]], N


def _cast(seg_xz, seg_n, origin, dirs, offset):
    """Offset points (m,2) in (x,z): farthest ray hit on the section, moved along the normal.

    Ray o + t d against segment a + u (b − a): with e = b − a and × the 2D cross product,
    t = ((a − o) × e)/(d × e), u = ((a − o) × d)/(d × e). The farthest hit (largest t) is taken
    so that a non-star-shaped section is still wrapped from outside.
    """
    a, b = seg_xz[:, 0], seg_xz[:, 1]
    e = b - a
    ao = a - origin
    cr = lambda v, w: v[..., 0] * w[..., 1] - v[..., 1] * w[..., 0]  # noqa: E731
    den = cr(dirs[:, None, :], e[None])  # (m,s)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = cr(ao[None], e[None]) / den
        u = cr(ao[None], dirs[:, None, :]) / den
    ok = (np.abs(den) > 1e-14) & (t > 0) & (u >= -1e-12) & (u <= 1 + 1e-12)
    if not ok.any(1).all():
        raise ValueError("a horizontal ray from the brace centre line misses the skin "
                         "(is center_x inside the trunk at every level?)")
    t = np.where(ok, t, -np.inf)
    j = np.argmax(t, 1)
    r = np.arange(len(dirs))
    tj, uj = t[r, j], np.clip(u[r, j], 0.0, 1.0)
    hit = origin + tj[:, None] * dirs
    n3 = seg_n[j, 0] + uj[:, None] * (seg_n[j, 1] - seg_n[j, 0])
    n = n3[:, [0, 2]]  # horizontal part of the skin normal
    nn = np.linalg.norm(n, axis=1, keepdims=True)
    # Fallback (flat, nearly horizontal skin): the segment's own outward perpendicular.
    ep = e[j][:, ::-1] * np.array([1.0, -1.0])
    ep /= np.linalg.norm(ep, axis=1, keepdims=True)
    n = np.where(nn > 1e-6, n / np.maximum(nn, 1e-300), ep)
    n *= np.where(np.sum(n * dirs, 1) < 0, -1.0, 1.0)[:, None]  # outward even if the skin winding is inward
    return hit + offset * n


def _half_row(seg_xz, seg_n, origin, mirror, cx, gap, offset, n_around):
    """One grid row of one half: n_around offset points from the back seam to the front edge.

    Ray angle φ from the back (−z) towards the half's side: d = (mirror·sin φ, −cos φ) in (x,z).
    The front edge angle φ_e solves mirror·(x_off(φ) − c) = gap/2 (bisection, bracketed on a
    dense fan after the lateral maximum); columns are then spaced uniformly in arc length.
    """
    dirs = lambda ph: np.stack([mirror * np.sin(ph), -np.cos(ph)], 1)  # noqa: E731
    f = lambda ph: mirror * (_cast(seg_xz, seg_n, origin, dirs(ph), offset)[:, 0] - cx) - 0.5 * gap  # noqa: E731
    fan = np.linspace(0.0, np.pi, 361)
    fv = f(fan)
    imax = int(np.argmax(fv))
    if fv[imax] <= 0:
        raise ValueError("the trunk cross-section is narrower than the front opening gap_m")
    after = np.nonzero(fv[imax:] <= 0)[0]
    if len(after) == 0:
        raise ValueError("could not find the front edge of the brace (section not closed in front?)")
    lo, hi = fan[imax + after[0] - 1], fan[imax + after[0]]
    for _ in range(60):  # bisection to ~1e-16 rad; each step one ray
        mid = 0.5 * (lo + hi)
        if f(np.array([mid]))[0] > 0:
            lo = mid
        else:
            hi = mid
    ph_e = 0.5 * (lo + hi)
    # Uniform arc length: dense fan on [0, φ_e], cumulative chord length, invert.
    ph = np.linspace(0.0, ph_e, 257)
    pts = _cast(seg_xz, seg_n, origin, dirs(ph), offset)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    ph_u = np.interp(np.linspace(0.0, s[-1], n_around), s, ph)
    ph_u[0], ph_u[-1] = 0.0, ph_e
    return _cast(seg_xz, seg_n, origin, dirs(ph_u), offset)


def _grid_faces(n_h, n_a, base):
    """Two triangles per grid quad (i, j) with vertex index base + i·n_a + j."""
    i, j = np.meshgrid(np.arange(n_h - 1), np.arange(n_a - 1), indexing="ij")
    v00 = base + i * n_a + j
    v01, v10, v11 = v00 + 1, v00 + n_a, v00 + n_a + 1
    f = np.concatenate([np.stack([v00, v10, v01], -1).reshape(-1, 3),
                        np.stack([v01, v10, v11], -1).reshape(-1, 3)])
    return f


def build_brace(skin_vertices, skin_faces, y_bottom, y_top, heights, center_x, cfg=None,
                design_axes=("x",)) -> BraceGeometry:
    """Reference brace S̄ from the skin (docs/design.md 4.4); its design space of `design_axes` [x]
    (s, e per height) or [x, z] (also t, f: the anterior–posterior scale and eccentricity).

    Structured grid per half: rows at n_heights levels y ∈ [y_bottom, y_top]; at each level a
    horizontal ray from (center_x, z_c(y)) — z_c the middle of the section's z-extent — hits the
    skin, and the hit moves outward by offset_m along the horizontal skin normal. The left half
    (x > c) and the right half (x < c) have their own vertices (the back seam column is
    duplicated) and each ends in front at |x − c| = gap_m/2.
    """
    c = resolve_brace_config(cfg)
    V = np.asarray(skin_vertices, float)
    F = np.asarray(skin_faces, np.int64)
    cx = float(center_x)
    yb, yt = float(y_bottom), float(y_top)
    if not yb < yt:
        raise ValueError(f"y_bottom ({yb}) must be below y_top ({yt})")
    if yb <= V[:, 1].min() or yt >= V[:, 1].max():
        raise ValueError(f"brace range [{yb}, {yt}] m must lie strictly inside the skin's "
                         f"y range [{V[:, 1].min()}, {V[:, 1].max()}] m")
    h = np.asarray(heights, float).ravel()
    if len(h) < 3:
        raise ValueError(f"need at least 3 design heights, got {len(h)}")
    if np.any(np.diff(h) <= 0):
        raise ValueError(f"design heights must be strictly increasing, got {h}")
    if h[0] < yb or h[-1] > yt:
        raise ValueError(f"design heights {h} must lie inside the brace [{yb}, {yt}] m")

    n_h, n_a = int(c["n_heights"]), int(c["n_around"])
    VN = vertex_normals(V, F)
    levels = np.linspace(yb, yt, n_h)
    rows = np.empty((2, n_h, n_a, 3))
    for i, y in enumerate(levels):
        seg_xz, seg_n = _section(V, F, VN, y)
        z = seg_xz[..., 1]
        origin = np.array([cx, 0.5 * (z.min() + z.max())])
        for half, mirror in ((LEFT, 1.0), (RIGHT, -1.0)):
            xz = _half_row(seg_xz, seg_n, origin, mirror, cx, c["gap_m"], c["offset_m"], n_a)
            rows[half, i, :, 0], rows[half, i, :, 1], rows[half, i, :, 2] = xz[:, 0], y, xz[:, 1]

    nper = n_h * n_a
    vertices = rows.reshape(2 * nper, 3)
    vertex_half = np.repeat([LEFT, RIGHT], nper)
    faces, face_half = [], []
    for half in (LEFT, RIGHT):
        f = _grid_faces(n_h, n_a, half * nper)
        # Orient outward: the summed normal must point away from the centre line.
        tri = vertices[f]
        fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        radial = tri.mean(1) - np.array([cx, 0.0, 0.0])
        radial[:, 1] = 0.0
        if np.sum(fn * radial) < 0:
            f = f[:, ::-1]
        faces.append(f)
        face_half.append(np.full(len(f), half))
    faces = np.concatenate(faces)
    face_half = np.concatenate(face_half)
    idx = np.arange(n_h)[None, :] * n_a + np.array([0, nper])[:, None]
    back_seam = idx
    front_edge = idx + n_a - 1

    # Hinge: on the back seam at mid height (z of the seam interpolated at y_mid), axis +y.
    ymid = 0.5 * (yb + yt)
    zseam = 0.5 * (vertices[back_seam[0], 2] + vertices[back_seam[1], 2])
    hinge = np.array([cx, ymid, np.interp(ymid, levels, zseam)])

    # Straps at the middles of n_straps equal bands of the brace height, on the front-edge
    # polylines (linear interpolation between rows lies exactly on the brace edge).
    ns = int(c["n_straps"])
    ys = yb + (np.arange(ns) + 0.5) / ns * (yt - yb)
    strap = [np.stack([np.interp(ys, levels, vertices[front_edge[hf], k]) for k in range(3)], 1)
             for hf in (LEFT, RIGHT)]

    K = len(h)
    keys = [("scale_bounds", "eccentricity_bounds_m")] + ([("scale_z_bounds", "eccentricity_z_bounds_m")]
                                                          if tuple(design_axes) == ("x", "z") else [])
    bounds = np.array([list(map(float, c[k])) for pair in keys for k in pair for _ in range(K)])
    return BraceGeometry(
        vertices=vertices, faces=faces, vertex_half=vertex_half, face_half=face_half,
        hinge_point=hinge, center_x=cx, heights=h,
        design_initial=np.concatenate([np.ones(K), np.zeros(K)] * len(keys)), design_bounds=bounds,
        strap_left=strap[LEFT], strap_right=strap[RIGHT],
        levels=levels, front_edge=front_edge, back_seam=back_seam,
    )


# ---------------------------------------------------------------------------------------------
# Design transform
# ---------------------------------------------------------------------------------------------


def hat_functions(y, heights):
    """N (n,K): piecewise-linear hat functions of ȳ over the K heights, constant outside.

    s(ȳ) = Σ_k N_k(ȳ) s_k; Σ_k N_k = 1 everywhere (partition of unity, so p0 is the identity).
    """
    h = np.asarray(heights, float)
    return np.stack([np.interp(y, h, np.eye(len(h))[k]) for k in range(len(h))], axis=-1)


def design_transform(points, p, heights, center_x, interpolation=None, center_z=None):
    """d = (s(ȳ)(x̄ − c) + c + e(ȳ), ȳ, z̄) and dd/dp; with an [x, z] design also
    d_z = t(ȳ)(z̄ − c_z) + c_z + f(ȳ).

    points (n,3) reference points, p (2K,) = (s_1..s_K, e_1..e_K) or (4K,) = (s, e, t, f),
    heights (K,); interpolation: a `design_map.DesignInterpolation` over these heights (its
    cardinal basis N), or None for the paper's hat functions; center_z: c_z ([x, z] only).
    Returns d (n,3) and dd_dp (n,3,P): ∂d_x/∂s_k = N_k(ȳ)(x̄ − c), ∂d_x/∂e_k = N_k(ȳ) (and the
    z row alike), the y row is zero. d is linear in p, so dd_dp does not depend on p.
    """
    P = np.asarray(points, float)
    p = np.asarray(p, float)
    K = len(heights)
    if p.shape not in ((2 * K,), (4 * K,)):
        raise ValueError(f"design vector must have shape ({2 * K},) or ({4 * K},), got {p.shape}")
    N = hat_functions(P[:, 1], heights) if interpolation is None else interpolation.basis(P[:, 1])[0]  # (n,K)
    axes = [(0, center_x)] + ([(2, center_z)] if len(p) == 4 * K else [])
    dd = np.zeros((len(P), 3, len(p)))
    d = P.copy()
    for j, (a, c) in enumerate(axes):
        if c is None:
            raise ValueError("an [x, z] design needs the brace's centre z")
        dx = P[:, a] - c
        s0, e0 = 2 * j * K, (2 * j + 1) * K
        dd[:, a, s0:s0 + K] = N * dx[:, None]
        dd[:, a, e0:e0 + K] = N
        d[:, a] = (N @ p[s0:s0 + K]) * dx + c + N @ p[e0:e0 + K]
    return d, dd


# ---------------------------------------------------------------------------------------------
# Kinematics
# ---------------------------------------------------------------------------------------------


def _derivative_orders():
    """Factor orders (z, y, x, hinge) of G, ∂G/∂v_k and ∂²G/∂v_k∂v_l for v = (θx, θy, θz, α)."""
    factor_of_var = [2, 1, 0, 3]  # θx -> Rx (third factor), θy -> Ry, θz -> Rz, α -> hinge
    o1 = np.zeros((4, 4), int)
    o1[np.arange(4), factor_of_var] = 1
    o2 = o1[:, None, :] + o1[None, :, :]
    return o1, o2


_ORDERS1, _ORDERS2 = _derivative_orders()


def _half_rotations(theta, alpha, sigma):
    """G[k] and its derivatives for one half: G(θ, α) = Rz(θz) Ry(θy) Rx(θx) Ry(σα/2).

    Returns G0 (3,3), G1 (4,3,3), G2 (4,4,3,3) with the 4 variables (θx, θy, θz, α).
    Each factor depends on one variable, so a mixed derivative is the product with the
    differentiated factors in place: ∂^m(ABCD) = A^(m_a) B^(m_b) C^(m_c) D^(m_d); the hinge
    factor picks up (σ/2)^m by the chain rule. All products (A^(i) B^(j)) (C^(k) D^(l)) of
    orders ≤ 2 are formed at once (81 small products: cheaper than picking the 15 needed).
    """
    Rz, Ry, Rx = (axis_rotation(ax, theta[ax], order=2) for ax in (2, 1, 0))
    Rh = axis_rotation(1, 0.5 * sigma * alpha, order=2, scale=0.5 * sigma)
    P = np.einsum("aij,bjk->abik", Rz, Ry).reshape(9, 3, 3) @ np.einsum("aij,bjk->abik", Rx, Rh).reshape(9, 1, 3, 3)
    P = P.reshape(3, 3, 3, 3, 3, 3).transpose(2, 3, 0, 1, 4, 5)  # P[oz, oy, ox, oh]
    G1 = P[_ORDERS1[:, 0], _ORDERS1[:, 1], _ORDERS1[:, 2], _ORDERS1[:, 3]]
    G2 = P[_ORDERS2[..., 0], _ORDERS2[..., 1], _ORDERS2[..., 2], _ORDERS2[..., 3]]
    return P[0, 0, 0, 0], G1, G2


def _sigma(half):
    """σ = −1 on the left half (0), +1 on the right half (1): α > 0 closes the front."""
    return np.where(np.asarray(half) == LEFT, -1.0, 1.0)


def brace_points(q, d, half, hinge_point):
    """X (n,3) = R(θ) Ry(σα/2)(d − h) + h + t for q = (tx,ty,tz, θx,θy,θz, α)."""
    q = np.asarray(q, float)
    r = np.asarray(d, float) - hinge_point
    half = np.asarray(half)
    X = np.empty_like(r)
    for hf in (LEFT, RIGHT):
        m = half == hf
        G0 = _half_rotations(q[3:6], q[6], -1.0 if hf == LEFT else 1.0)[0]
        X[m] = r[m] @ G0.T
    return X + hinge_point + q[:3]


def brace_point_derivatives(q, d, dd_dp, half, hinge_point):
    """X and its exact derivatives in q (7 DoFs) and p (through d = d(p), dd_dp (n,3,P)).

    With G(θ, α) = R(θ) Ry(σα/2) and r = d − h:
      X = G r + h + t;  ∂X/∂t = I;  ∂X/∂v = (∂_v G) r,  v ∈ (θx, θy, θz, α);
      ∂²X/∂v∂w = (∂_vw G) r  (translations have zero second derivatives);
      ∂X/∂p = G dd_dp;  ∂²X/∂t∂p = 0;  ∂²X/∂v∂p = (∂_v G) dd_dp.
    Only two distinct G exist (one per half), so they are computed once per half.
    Returns dict X (n,3), dX_dq (n,3,7), d2X_dq2 (n,3,7,7), dX_dp (n,3,P), d2X_dqdp (n,3,7,P).
    """
    q = np.asarray(q, float)
    r = np.asarray(d, float) - hinge_point
    dd = np.asarray(dd_dp, float)
    half = np.asarray(half)
    n, P = len(r), dd.shape[2]
    X = np.empty((n, 3))
    J = np.zeros((n, 3, 7))
    J[:, [0, 1, 2], [0, 1, 2]] = 1.0
    H = np.zeros((n, 3, 7, 7))
    Jp = np.empty((n, 3, P))
    Hqp = np.zeros((n, 3, 7, P))
    for hf in (LEFT, RIGHT):
        m = half == hf
        G0, G1, G2 = _half_rotations(q[3:6], q[6], -1.0 if hf == LEFT else 1.0)
        rm, ddm = r[m], dd[m]
        X[m] = rm @ G0.T
        J[m, :, 3:] = np.einsum("kij,nj->nik", G1, rm)
        H[m, :, 3:, 3:] = np.einsum("klij,nj->nikl", G2, rm)
        Jp[m] = np.einsum("ij,njp->nip", G0, ddm)
        Hqp[m, :, 3:] = np.einsum("kij,njp->nikp", G1, ddm)
    X += hinge_point + q[:3]
    return {"X": X, "dX_dq": J, "d2X_dq2": H, "dX_dp": Jp, "d2X_dqdp": Hqp}
