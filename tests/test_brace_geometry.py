"""Brace geometry (build_brace), design transform and brace kinematics (brace/geometry.py)."""
import numpy as np
import pytest
import trimesh
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from taylor import assert_taylor, taylor_rates, taylor_rates_vector

from brace_cli.brace.geometry import (
    BRACE_DEFAULTS,
    LEFT,
    RIGHT,
    brace_point_derivatives,
    brace_points,
    build_brace,
    clamp_brace_range,
    clamp_design_heights,
    design_transform,
    hat_functions,
    regularization_stiffness,
    resolve_brace_config,
)

# --------------------------------------------------------------------------------------------
# Test skin: elliptic tube with caps, ~600 triangles, outward winding
# --------------------------------------------------------------------------------------------

def make_tube(nt=24, ny=12, a=0.13, b=0.09, zc=0.05, y0=-0.05, y1=0.45, shift=0.0):
    """Closed elliptic tube x = a cos t + shift·y, z = zc + b sin t, y ∈ [y0, y1], fan caps."""
    th = np.linspace(0, 2 * np.pi, nt, endpoint=False)
    ys = np.linspace(y0, y1, ny)
    V = np.array([[a * np.cos(t) + shift * y, y, zc + b * np.sin(t)] for y in ys for t in th]
                 + [[shift * y0, y0, zc], [shift * y1, y1, zc]])
    F = []
    for i in range(ny - 1):
        for j in range(nt):
            v00, v01 = i * nt + j, i * nt + (j + 1) % nt
            F += [[v00, v01, v00 + nt], [v01, v01 + nt, v00 + nt]]
    bc, tc = ny * nt, ny * nt + 1
    for j in range(nt):
        F += [[bc, (j + 1) % nt, j], [tc, (ny - 1) * nt + j, (ny - 1) * nt + (j + 1) % nt]]
    m = trimesh.Trimesh(V, np.array(F), process=True)
    trimesh.repair.fix_normals(m)
    assert m.is_watertight and m.volume > 0
    return m


def point_triangle_distance(P, T):
    """Unsigned distance (n,) from points P (n,3) to the nearest triangle of T (m,3,3).

    Closest point on a triangle by Voronoi regions (Ericson, Real-Time Collision Detection
    5.1.5), vectorised over all (point, triangle) pairs — no rtree needed.
    """
    out = np.empty(len(P))
    a, b, c = T[:, 0], T[:, 1], T[:, 2]
    ab, ac = b - a, c - a
    for s in range(0, len(P), 256):
        p = P[s:s + 256, None, :]
        ap, bp, cp = p - a, p - b, p - c
        d1, d2 = (ab * ap).sum(-1), (ac * ap).sum(-1)
        d3, d4 = (ab * bp).sum(-1), (ac * bp).sum(-1)
        d5, d6 = (ab * cp).sum(-1), (ac * cp).sum(-1)
        va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
        den = np.where(va + vb + vc == 0, 1.0, va + vb + vc)
        v, w = vb / den, vc / den  # interior
        q = a + v[..., None] * ab + w[..., None] * ac
        with np.errstate(divide="ignore", invalid="ignore"):
            cases = [
                (d1 <= 0) & (d2 <= 0), (d3 >= 0) & (d4 <= d3), (d6 >= 0) & (d5 <= d6),
                (vc <= 0) & (d1 >= 0) & (d3 <= 0), (vb <= 0) & (d2 >= 0) & (d6 <= 0),
                (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0)]
            pts = [a + 0 * p, b + 0 * p, c + 0 * p,
                   a + (d1 / (d1 - d3))[..., None] * ab, a + (d2 / (d2 - d6))[..., None] * ac,
                   b + ((d4 - d3) / ((d4 - d3) + (d5 - d6)))[..., None] * (c - b)]
        for m, pt in zip(cases[::-1], pts[::-1]):  # vertex regions win (applied last)
            q = np.where(m[..., None], pt, q)
        out[s:s + 256] = np.linalg.norm(p - q, axis=-1).min(1)
    return out


def winding_number(P, T):
    """Generalised winding number (≈1 inside, ≈0 outside) by solid angles (Van Oosterom)."""
    a, b, c = (T[None, :, k] - P[:, None] for k in range(3))
    la, lb, lc = (np.linalg.norm(v, axis=-1) for v in (a, b, c))
    num = np.einsum("nmi,nmi->nm", a, np.cross(b, c))
    den = la * lb * lc + (a * b).sum(-1) * lc + (b * c).sum(-1) * la + (c * a).sum(-1) * lb
    return np.sum(2 * np.arctan2(num, den), 1) / (4 * np.pi)


@pytest.fixture(scope="module")
def skin():
    return make_tube()


@pytest.fixture(scope="module")
def brace(skin):
    return build_brace(skin.vertices, skin.faces, 0.0, 0.40, [0.08, 0.2, 0.32], 0.0)


# --------------------------------------------------------------------------------------------
# Geometry
# --------------------------------------------------------------------------------------------

def test_defaults_have_units_and_resolution():
    c = resolve_brace_config()
    nf = 4 * (c["n_heights"] - 1) * (c["n_around"] - 1)
    assert 2000 <= nf <= 4000
    with pytest.raises(ValueError):
        resolve_brace_config({"offset": 0.004})  # typo: no unit, unknown key
    k = regularization_stiffness()
    assert k.shape == (7,) and np.all(k > 0)
    assert k[6] < k[3]  # hinge weight smaller than the rigid rotation weight


def test_halves_disjoint_and_oriented(brace):
    B = brace
    nf = len(B.faces)
    assert 2000 <= nf <= 4000
    assert set(np.unique(B.vertex_half)) == {LEFT, RIGHT}
    # every face uses vertices of its own half only: the halves share no vertex
    assert np.all(B.vertex_half[B.faces] == B.face_half[:, None])
    left, right = B.vertex_half == LEFT, B.vertex_half == RIGHT
    assert np.all(B.vertices[left, 0] >= B.center_x - 1e-12)
    assert np.all(B.vertices[right, 0] <= B.center_x + 1e-12)
    # duplicated back seam: both halves' seam columns coincide
    np.testing.assert_allclose(B.vertices[B.back_seam[0]], B.vertices[B.back_seam[1]], atol=1e-12)
    # outward orientation: face normals point away from the trunk axis
    tri = B.vertices[B.faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    radial = tri.mean(1) - [0.0, 0.0, 0.05]
    radial[:, 1] = 0
    assert np.all(np.sum(n * radial, 1) > 0)
    # each half is one connected, manifold grid (every edge in ≤ 2 faces)
    for hf in (LEFT, RIGHT):
        f = B.faces[B.face_half == hf]
        e = np.sort(np.r_[f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]], 1)
        g = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(len(B.vertices),) * 2)
        labels = connected_components(g, directed=False)[1]
        assert len(np.unique(labels[np.unique(f)])) == 1
        _, counts = np.unique(e, axis=0, return_counts=True)
        assert counts.max() <= 2


def test_offset_outside_skin(skin, brace):
    d = point_triangle_distance(brace.vertices, skin.triangles)
    wn = winding_number(brace.vertices, skin.triangles)
    assert np.all(wn < 0.5), "brace vertex inside the skin"
    off = BRACE_DEFAULTS["offset_m"]
    assert np.max(np.abs(d - off)) < 1e-3, np.abs(d - off).max()


def test_front_opening_and_span(brace):
    B = brace
    gap = BRACE_DEFAULTS["gap_m"]
    L, R = B.vertices[B.front_edge[0]], B.vertices[B.front_edge[1]]
    np.testing.assert_allclose(L[:, 0] - B.center_x, gap / 2, atol=1e-9)
    np.testing.assert_allclose(B.center_x - R[:, 0], gap / 2, atol=1e-9)
    dmin = np.min(np.linalg.norm(L[:, None] - R[None], axis=-1))
    assert abs(dmin - gap) < 1e-6
    assert np.all(L[:, 2] > 0.05) and np.all(R[:, 2] > 0.05)  # the opening is in front
    y = B.vertices[:, 1]
    assert y.min() == pytest.approx(0.0, abs=1e-12) and y.max() == pytest.approx(0.40, abs=1e-12)
    # straps: on the front edges, spread over the height, left/right paired at the same height
    assert B.strap_left.shape == B.strap_right.shape == (BRACE_DEFAULTS["n_straps"], 3)
    np.testing.assert_allclose(B.strap_left[:, 0], gap / 2, atol=1e-9)
    np.testing.assert_allclose(B.strap_right[:, 0], -gap / 2, atol=1e-9)
    np.testing.assert_allclose(B.strap_left[:, 1], B.strap_right[:, 1])
    assert np.all(np.diff(B.strap_left[:, 1]) > 0.1)
    # hinge on the back seam at mid height
    np.testing.assert_allclose(B.hinge_point[[0, 1]], [0.0, 0.2], atol=1e-12)
    assert B.hinge_point[2] == pytest.approx(0.05 - 0.09 - BRACE_DEFAULTS["offset_m"], abs=1e-3)


@pytest.mark.parametrize("K", [3, 6])
def test_K_heights(skin, K):
    h = np.linspace(0.05, 0.35, K)
    B = build_brace(skin.vertices, skin.faces, 0.0, 0.4, h, 0.0, {"n_heights": 8, "n_around": 8})
    assert B.design_initial.shape == (2 * K,) and B.n_design == 2 * K
    np.testing.assert_array_equal(B.design_initial, np.r_[np.ones(K), np.zeros(K)])
    assert B.design_bounds.shape == (2 * K, 2)
    np.testing.assert_allclose(B.design_bounds[:K], [BRACE_DEFAULTS["scale_bounds"]] * K)
    np.testing.assert_allclose(B.design_bounds[K:], [BRACE_DEFAULTS["eccentricity_bounds_m"]] * K)
    assert np.all(B.design_bounds[:, 0] <= B.design_initial)
    assert np.all(B.design_initial <= B.design_bounds[:, 1])


@pytest.mark.parametrize("h", [[-0.01, 0.2, 0.3], [0.1, 0.2, 0.41], [0.1, 0.3, 0.2], [0.1, 0.2]])
def test_bad_heights_raise(skin, h):
    with pytest.raises(ValueError):
        build_brace(skin.vertices, skin.faces, 0.0, 0.4, h, 0.0, {"n_heights": 4, "n_around": 4})


def test_bad_range_raises(skin):
    with pytest.raises(ValueError):
        build_brace(skin.vertices, skin.faces, 0.0, 0.46, [0.1, 0.2, 0.3], 0.0)
    with pytest.raises(ValueError):
        build_brace(skin.vertices, skin.faces, 0.3, 0.1, [0.1, 0.2, 0.3], 0.0)
    with pytest.raises(ValueError):  # centre line outside the trunk
        build_brace(skin.vertices, skin.faces, 0.0, 0.4, [0.1, 0.2, 0.3], 0.5)


def test_shifted_trunk_and_helpers():
    """A scoliotic-like lateral shift of the trunk: the brace still wraps it at offset."""
    m = make_tube(shift=0.1)  # centre moves 4 cm in x over the brace
    yb, yt = clamp_brace_range(m.vertices, -1.0, 1.0)
    assert yb == pytest.approx(-0.03) and yt == pytest.approx(0.43)
    h = clamp_design_heights([0.2, -0.5, 0.2], 0.0, 0.4)
    assert np.all(np.diff(h) > 0) and h[0] >= 0.01 and h[-1] <= 0.39
    B = build_brace(m.vertices, m.faces, 0.0, 0.4, h, 0.02, {"n_heights": 10, "n_around": 12})
    d = point_triangle_distance(B.vertices, m.triangles)
    assert np.all(winding_number(B.vertices, m.triangles) < 0.5)
    assert np.max(np.abs(d - BRACE_DEFAULTS["offset_m"])) < 1e-3


# --------------------------------------------------------------------------------------------
# Design transform
# --------------------------------------------------------------------------------------------

def test_design_identity_and_interpolation(brace):
    B = brace
    K = len(B.heights)
    d, dd = design_transform(B.vertices, B.design_initial, B.heights, B.center_x)
    np.testing.assert_allclose(d, B.vertices, atol=1e-15)
    assert dd.shape == (len(B.vertices), 3, 2 * K)
    rng = np.random.default_rng(0)
    p = np.r_[rng.uniform(0.85, 1.1, K), rng.uniform(-0.03, 0.03, K)]
    c = 0.01
    pts = np.array([[0.1, y, 0.0] for y in np.r_[B.heights, -0.5, 2.0]])
    d, _ = design_transform(pts, p, B.heights, c)
    xs = p[:K] * (0.1 - c) + c + p[K:]
    np.testing.assert_allclose(d[:K, 0], xs, atol=1e-15)  # s_k, e_k at ȳ_k
    np.testing.assert_allclose(d[K, 0], xs[0])  # constant below ȳ_1
    np.testing.assert_allclose(d[K + 1, 0], xs[-1])  # constant above ȳ_K
    np.testing.assert_allclose(d[:, 1:], pts[:, 1:])  # y, z untouched
    # linear between heights
    ym = 0.25 * B.heights[0] + 0.75 * B.heights[1]
    N = hat_functions(np.array([ym]), B.heights)
    np.testing.assert_allclose(N[0, :2], [0.25, 0.75])
    assert np.allclose(hat_functions(np.linspace(-1, 1, 50), B.heights).sum(1), 1.0)


def test_design_derivative_exact(brace):
    B = brace
    K = len(B.heights)
    rng = np.random.default_rng(1)
    pts = B.vertices[rng.choice(len(B.vertices), 50)]
    p = np.r_[rng.uniform(0.9, 1.05, K), rng.uniform(-0.02, 0.02, K)]
    d0, dd = design_transform(pts, p, B.heights, B.center_x)
    for i in range(2 * K):
        e = np.zeros(2 * K)
        e[i] = 0.1
        d1, _ = design_transform(pts, p + e, B.heights, B.center_x)
        np.testing.assert_allclose((d1 - d0) / 0.1, dd[:, :, i], atol=1e-13)
    with pytest.raises(ValueError):
        design_transform(pts, p[:-1], B.heights, B.center_x)


# --------------------------------------------------------------------------------------------
# Kinematics
# --------------------------------------------------------------------------------------------

def test_identity_and_closing(brace):
    B = brace
    X = brace_points(np.zeros(7), B.vertices, B.vertex_half, B.hinge_point)
    np.testing.assert_allclose(X, B.vertices, atol=1e-15)
    strap = np.r_[B.strap_left, B.strap_right]
    half = np.r_[np.zeros(len(B.strap_left), int), np.ones(len(B.strap_right), int)]
    ns = len(B.strap_left)
    gaps = []
    for a in [0.0, 0.05, 0.1, 0.2]:
        Xs = brace_points(np.r_[np.zeros(6), a], strap, half, B.hinge_point)
        gaps.append(np.linalg.norm(Xs[:ns] - Xs[ns:], axis=1).max())
        # α moves the two halves symmetrically: mirror images about x = c
        np.testing.assert_allclose(Xs[:ns, 0] - B.center_x, B.center_x - Xs[ns:, 0], atol=1e-14)
    assert np.all(np.diff(gaps) < 0), gaps  # α > 0 closes the front opening
    # the hinge (back seam at the hinge) does not move under α
    Xh = brace_points(np.r_[np.zeros(6), 0.3], B.hinge_point[None], [LEFT], B.hinge_point)
    np.testing.assert_allclose(Xh[0], B.hinge_point, atol=1e-15)


def _setup(brace, seed):
    rng = np.random.default_rng(seed)
    B = brace
    idx = rng.choice(len(B.vertices), 40, replace=False)
    pts, half = B.vertices[idx], B.vertex_half[idx]
    K = len(B.heights)
    p = np.r_[rng.uniform(0.9, 1.05, K), rng.uniform(-0.02, 0.02, K)]
    q = np.r_[rng.normal(0, 0.01, 3), rng.normal(0, 0.1, 3), rng.uniform(0.05, 0.3)]
    return B, pts, half, p, q, rng


def _derivs(B, pts, half, q, p):
    d, dd = design_transform(pts, p, B.heights, B.center_x)
    return brace_point_derivatives(q, d, dd, half, B.hinge_point)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_kinematics_consistent_with_brace_points(brace, seed):
    B, pts, half, p, q, _ = _setup(brace, seed)
    D = _derivs(B, pts, half, q, p)
    d, _ = design_transform(pts, p, B.heights, B.center_x)
    np.testing.assert_allclose(D["X"], brace_points(q, d, half, B.hinge_point), atol=1e-15)
    assert D["dX_dq"].shape == (40, 3, 7) and D["d2X_dq2"].shape == (40, 3, 7, 7)
    assert D["dX_dp"].shape == (40, 3, 2 * len(B.heights))
    assert D["d2X_dqdp"].shape == (40, 3, 7, 2 * len(B.heights))
    np.testing.assert_allclose(D["d2X_dq2"], np.swapaxes(D["d2X_dq2"], 2, 3), atol=1e-15)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_kinematics_taylor_q(brace, seed):
    """dX/dq from X; d²X/dq² from dX/dq; d²X/dqdp from dX/dp — along random q directions."""
    B, pts, half, p, q, rng = _setup(brace, seed)
    for _ in range(2):
        dq = rng.normal(size=7) * np.r_[0.01, 0.01, 0.01, 0.1, 0.1, 0.1, 0.1]
        rp, r1 = taylor_rates_vector(lambda x: _derivs(B, pts, half, x, p)["X"],
                                     lambda x, v: _derivs(B, pts, half, x, p)["dX_dq"] @ v,
                                     q, dq, h0=0.5)
        assert_taylor(rp, r1, label="X(q)")
        rp, r1 = taylor_rates_vector(lambda x: _derivs(B, pts, half, x, p)["dX_dq"],
                                     lambda x, v: _derivs(B, pts, half, x, p)["d2X_dq2"] @ v,
                                     q, dq, h0=0.5)
        assert_taylor(rp, r1, label="dX_dq(q)")
        rp, r1 = taylor_rates_vector(
            lambda x: _derivs(B, pts, half, x, p)["dX_dp"],
            lambda x, v: np.einsum("nikp,k->nip", _derivs(B, pts, half, x, p)["d2X_dqdp"], v),
            q, dq, h0=0.5)
        assert_taylor(rp, r1, label="dX_dp(q)")


@pytest.mark.parametrize("seed", [0, 1])
def test_kinematics_p(brace, seed):
    """X and dX/dq are linear in p: dX/dp and d²X/dqdp exact (remainder at round-off)."""
    B, pts, half, p, q, rng = _setup(brace, seed)
    K = len(B.heights)
    dp = np.r_[rng.normal(0, 0.05, K), rng.normal(0, 0.01, K)]
    rp, r1 = taylor_rates_vector(lambda x: _derivs(B, pts, half, q, x)["X"],
                                 lambda x, v: _derivs(B, pts, half, q, x)["dX_dp"] @ v, p, dp, h0=0.5)
    assert_taylor(rp, r1, label="X(p)")
    assert np.all(r1.remainders < 1e-14)
    rp, r1 = taylor_rates_vector(lambda x: _derivs(B, pts, half, q, x)["dX_dq"],
                                 lambda x, v: _derivs(B, pts, half, q, x)["d2X_dqdp"] @ v,
                                 p, dp, h0=0.5)
    assert_taylor(rp, r1, label="dX_dq(p)")
    assert np.all(r1.remainders < 1e-14)


def test_kinematics_taylor_scalar_second_order(brace):
    """Second-order check through a scalar: f(q) = w·X(q) with gradient and Hessian."""
    B, pts, half, p, q, rng = _setup(brace, 5)
    w = rng.normal(size=(len(pts), 3))
    f = lambda x: float(np.sum(w * _derivs(B, pts, half, x, p)["X"]))  # noqa: E731
    g = lambda x: np.einsum("ni,nik->k", w, _derivs(B, pts, half, x, p)["dX_dq"])  # noqa: E731
    Hv = lambda x, v: np.einsum("ni,nikl,l->k", w, _derivs(B, pts, half, x, p)["d2X_dq2"], v)  # noqa: E731
    dq = rng.normal(size=7) * 0.1
    assert_taylor(*taylor_rates(f, g, q, dq, h0=0.5), label="w·X")
    assert_taylor(*taylor_rates_vector(g, Hv, q, dq, h0=0.5), label="grad w·X")
    gd = g(q)  # along the gradient direction as well
    assert_taylor(*taylor_rates(f, g, q, gd / np.linalg.norm(gd) * 0.1, h0=0.5), label="w·X, grad dir")
