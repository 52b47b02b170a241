"""Design interpolation along the height and the inverse design map (brace/design_map.py)."""
import numpy as np
import pytest
from taylor import assert_taylor, taylor_rates, taylor_rates_vector

from brace_cli.brace.design_map import DesignInterpolation, Jet, compose, inverse_design_map
from brace_cli.brace.geometry import design_transform, hat_functions

HEIGHTS = np.array([0.1605, 0.2607, 0.3168])  # S1's (uneven spacing)
C = 0.004


def _design(rng, K=3):
    return np.r_[1 + 0.08 * rng.uniform(-1, 1, K), 0.02 * rng.uniform(-1, 1, K)]


# --------------------------------------------------------------------------------------------
# Basis
# --------------------------------------------------------------------------------------------


def test_linear_is_the_paper_hat_functions():
    I = DesignInterpolation(HEIGHTS, "linear")
    y = np.r_[np.linspace(0.0, 0.45, 301), HEIGHTS]
    N = I.basis(y, 3)
    assert np.array_equal(N[0], hat_functions(y, HEIGHTS))
    # its derivative: slopes of the hats inside, 0 outside [ȳ_1, ȳ_K]; no higher derivatives
    yy = np.array([0.05, 0.2, 0.3, 0.4])
    fd = (hat_functions(yy + 1e-7, HEIGHTS) - hat_functions(yy - 1e-7, HEIGHTS)) / 2e-7
    assert np.allclose(I.basis(yy, 1)[1], fd, atol=1e-6)
    assert np.all(N[2] == 0) and np.all(N[3] == 0)


@pytest.mark.parametrize("heights", [HEIGHTS, np.array([0.1, 0.2, 0.3]), np.array([0.08, 0.15, 0.22, 0.29, 0.31])])
def test_spline_basis_properties(heights):
    I = DesignInterpolation(heights)
    K = len(heights)
    assert np.allclose(I.basis(heights)[0], np.eye(K), atol=1e-12)  # interpolates
    y = np.linspace(-0.2, 0.7, 2001)
    N = I.basis(y, 3)
    assert np.allclose(N[0].sum(1), 1, atol=1e-12)  # partition of unity: p0 is the identity
    scale = np.abs(N).max(axis=(1, 2))  # per derivative order: round-off is relative to it
    assert np.all(np.abs(N[1:].sum(2)).max(axis=1) < 1e-11 * scale[1:])
    # constant below ȳ_1 − b_1 and above ȳ_K + b_K (b = ½ the adjacent spacing), not before
    knots = I.knots()
    lo, hi = heights[0] - 0.5 * (heights[1] - heights[0]), heights[-1] + 0.5 * (heights[-1] - heights[-2])
    out = (y < lo - 1e-9) | (y > hi + 1e-9)
    assert np.all(np.abs(N[1:, out]).max(axis=(1, 2)) < 1e-11 * scale[1:])
    assert np.ptp(N[0, y < lo - 1e-9], axis=0).max() < 1e-12
    assert np.abs(N[1, (y > heights[0]) & (y < heights[-1])]).max() > 1.0
    assert knots.min() <= lo and knots.max() >= hi


@pytest.mark.parametrize("degree", [3, 5])
def test_spline_continuity_order(degree):
    """Degree k: derivatives up to k − 1 continuous at every knot, the k-th jumps."""
    I = DesignInterpolation(HEIGHTS, degree=degree)
    sp = I._spline
    eps = 1e-10
    inner = [t for t in I.knots() if HEIGHTS[0] - 0.06 < t < HEIGHTS[-1] + 0.03]
    assert len(inner) == len(HEIGHTS) + degree - 1
    for t in inner:
        for m in range(degree):
            jump = np.abs(sp(t + eps, nu=m) - sp(t - eps, nu=m)).max()
            scale = np.abs(sp(np.linspace(0.1, 0.35, 50), nu=m)).max()
            assert jump < 1e-6 * scale + 1e-9, (t, m, jump)
    jumps = [np.abs(sp(t + eps, nu=degree) - sp(t - eps, nu=degree)).max() for t in inner]
    assert max(jumps) > 1.0


@pytest.mark.parametrize("y0", [0.1605 - 1e-7, 0.2607 + 1e-7, 0.21, 0.3168 + 0.005, 0.12])
def test_basis_derivative_taylor_across_knots(y0):
    """N^(m) with N^(m+1) (m = 0, 1, 2): rate 2 along a path that crosses a knot (quintic)."""
    I = DesignInterpolation(HEIGHTS)
    for m in range(3):
        f = lambda y: I.basis(y, m + 1)[m][0]  # noqa: E731
        df = lambda y, d: I.basis(y, m + 1)[m + 1][0] * d[0]  # noqa: E731
        rp, r1 = taylor_rates_vector(f, df, np.array([y0]), np.array([1.0]), h0=4e-3, steps=8)
        assert_taylor(rp, r1, label=f"N^({m}) at {y0}")


def test_cubic_third_derivative_jumps_negative_control():
    """With degree 3, N'' has a kink at the knots: the Taylor test of N'' with N''' across a
    knot gives rate 1 (what makes a cubic design interpolation's contact Hessian jump)."""
    I = DesignInterpolation(HEIGHTS, degree=3)
    y0 = np.array([0.2607 - 1e-9])
    f = lambda y: I.basis(y, 3)[2][0]  # noqa: E731
    df = lambda y, d: I.basis(y, 3)[3][0] * d[0]  # noqa: E731
    rp, r1 = taylor_rates_vector(f, df, y0, np.array([1.0]), h0=4e-3, steps=8)
    assert_taylor(rp, r1, expect=1.0, label="cubic N'' across a knot")


@pytest.mark.parametrize("kind", ["rounded", "smoothstep"])
@pytest.mark.parametrize("heights", [HEIGHTS, np.array([0.06, 0.111, 0.194]), np.array([0.08, 0.15, 0.22, 0.29, 0.31])])
def test_shape_preserving_bases(kind, heights):
    """Both interpolate, are partitions of unity (p0 is the identity) and constant beyond the end
    heights; smoothstep's weights are nonnegative (no overshoot at all), rounded's overshoot is
    at most 1.6 % of a neighbour difference (blend ½), and rounded is the linear form outside its
    blends (half-widths a quarter of the smaller adjacent spacing)."""
    I = DesignInterpolation(heights, kind)
    K = len(heights)
    assert np.allclose(I.basis(heights)[0], np.eye(K), atol=1e-14)
    y = np.linspace(heights[0] - 0.1, heights[-1] + 0.1, 20001)
    N = I.basis(y, 3)
    assert np.allclose(N[0].sum(1), 1, atol=1e-14)
    assert np.abs(N[1:].sum(2)).max() < 1e-9 * np.abs(N[1:]).max()
    out = (y < heights[0] - 0.05) | (y > heights[-1] + 0.05)
    assert np.all(N[1:, out] == 0)
    if kind == "smoothstep":
        assert N[0].min() >= -1e-14 and N[0].max() <= 1 + 1e-14
    else:
        assert -0.016 <= N[0].min() < 0 and N[0].max() <= 1.016
        gaps = np.diff(heights)
        d = 0.25 * np.minimum(np.r_[gaps[0], gaps], np.r_[gaps, gaps[-1]])
        far = np.all(np.abs(y[:, None] - heights[None]) > d[None], axis=1) & (y > heights[0]) & (y < heights[-1])
        lin = DesignInterpolation(heights, "linear").basis(y[far])[0]
        assert far.sum() > 1000 and np.allclose(N[0, far], lin, atol=1e-14)


@pytest.mark.parametrize("kind", ["rounded", "smoothstep"])
def test_shape_preserving_bases_derivatives_taylor(kind):
    """N^(m) with N^(m+1) (m = 0, 1, 2) along paths that cross each height and (rounded) each end
    of a blend, where the fourth derivative jumps: the first-order remainders fall at least as h²
    (faster where the lower derivatives vanish at the crossing, as smoothstep's do at every
    height; a rate test would read the O(ε²) derivative 1e-7 before such a point as rate 1)."""
    I = DesignInterpolation(HEIGHTS, kind)
    knots = I.knots()
    assert len(knots) == (3 if kind == "smoothstep" else 6)
    for y0 in knots - 1e-7:
        for m in range(3):
            f = lambda y: I.basis(y, m + 1)[m][0]  # noqa: E731
            df = lambda y, d: I.basis(y, m + 1)[m + 1][0] * d[0]  # noqa: E731
            rp, r1 = taylor_rates_vector(f, df, np.array([y0]), np.array([1.0]), h0=2e-3, steps=8)
            # rate ≥ 2 (median of the last three resolved), or remainders below 1e-4 h max|N^(m+1)|: the
            # ε = 1e-7 start before a knot leaves r ≈ h ε Lip(N^(m+1)) ≈ 4e-6 h max|N^(m+1)| where the
            # far side is flat (rate 1 of a negligible term), while a jump of N^(m+1) would show as h |jump|
            top = np.abs(I.basis(np.linspace(HEIGHTS[0] - 0.05, HEIGHTS[-1] + 0.05, 2001), m + 1)[m + 1]).max()
            r, ok = r1.remainders, np.asarray(r1)[np.isfinite(r1)][-3:]
            tiny = np.all(r <= 1e-4 * r1.h * top + r1.noise)
            assert tiny or (len(ok) >= 2 and np.median(ok) >= 1.9), (kind, m, y0, r, np.asarray(r1))
            assert r[0] > 10 * r1.noise or m < 2, (kind, m, y0, r)  # N'' with N''' is resolved


@pytest.mark.parametrize("kind", ["rounded", "smoothstep"])
def test_inverse_map_jet_taylor_shape_preserving(kind):
    """Every part of the x̄ jet, in ℓ and p, inside a blend (rounded: a quarter of the way into
    the one about the middle height; smoothstep: between two heights)."""
    rng = np.random.default_rng(11)
    I = DesignInterpolation(HEIGHTS, kind)
    y = HEIGHTS[1] + 0.25 * 0.25 * (HEIGHTS[2] - HEIGHTS[1]) if kind == "rounded" else 0.21
    _jet_tests(I, np.array([[0.09, y, 0.02]]), _design(rng), rng)


def test_bad_inputs():
    with pytest.raises(ValueError, match="strictly increasing"):
        DesignInterpolation([0.2, 0.1, 0.3])
    with pytest.raises(ValueError, match="interpolation"):
        DesignInterpolation(HEIGHTS, "cubic")
    with pytest.raises(ValueError, match="odd"):
        DesignInterpolation(HEIGHTS, degree=4)
    with pytest.raises(ValueError, match="shape"):
        DesignInterpolation(HEIGHTS).values([0.2], np.ones(5))


# --------------------------------------------------------------------------------------------
# Inverse design map
# --------------------------------------------------------------------------------------------


def _forward(xbar, p, interp):
    s, e = interp.values(xbar[:, 1], p)
    d = xbar.copy()
    d[:, 0] = s[0] * (xbar[:, 0] - C) + C + e[0]
    return d


@pytest.mark.parametrize("kind", ["linear", "rounded", "smoothstep", "spline"])
def test_inverse_is_the_inverse(kind):
    rng = np.random.default_rng(0)
    I = DesignInterpolation(HEIGHTS, kind)
    p = _design(rng)
    xbar = np.c_[rng.uniform(-0.15, 0.15, 50), rng.uniform(0.0, 0.4, 50), rng.uniform(-0.1, 0.1, 50)]
    d = _forward(xbar, p, I)
    if kind == "linear":
        assert np.allclose(d, design_transform(xbar, p, HEIGHTS, C)[0], atol=1e-15)
    assert np.allclose(inverse_design_map(d, p, I, C, 0, False).v, xbar, atol=1e-14)


def _jet_tests(I, ell0, p, rng, expect=2.0, up=None):
    """Taylor tests of every part of the x̄ jet at one point ell0 (1,3) along random directions
    (up: the sign of their ȳ-component, to cross a knot)."""
    jet = lambda ell, p: inverse_design_map(ell.reshape(1, 3), p, I, C, 3, True)  # noqa: E731
    x0 = ell0.ravel()
    for _ in range(2):
        d = rng.standard_normal(3) * 1e-2
        if up is not None:
            d[1] = up * (abs(d[1]) + 5e-3)
        pairs = [(lambda e: jet(e, p).v[0], lambda e, v: jet(e, p).d1[0] @ v),
                 (lambda e: jet(e, p).d1[0], lambda e, v: jet(e, p).d2[0] @ v),
                 (lambda e: jet(e, p).d2[0], lambda e, v: jet(e, p).d3[0] @ v),
                 (lambda e: jet(e, p).p[0], lambda e, v: jet(e, p).pd1[0] @ v),
                 (lambda e: jet(e, p).pd1[0], lambda e, v: jet(e, p).pd2[0] @ v)]
        for k, (f, df) in enumerate(pairs):
            rp, r1 = taylor_rates_vector(f, df, x0, d, h0=0.5, steps=8)
            assert_taylor(rp, r1, expect=expect, label=f"x̄ jet part {k} in ℓ")
        dp = rng.standard_normal(len(p)) * np.r_[np.full(3, 1e-2), np.full(3, 1e-3)]
        pairs = [(lambda q: jet(ell0, q).v[0], lambda q, v: jet(ell0, q).p[0] @ v),
                 (lambda q: jet(ell0, q).d1[0], lambda q, v: jet(ell0, q).pd1[0].transpose(0, 2, 1) @ v),
                 (lambda q: jet(ell0, q).d2[0], lambda q, v: np.einsum("cpij,p->cij", jet(ell0, q).pd2[0], v))]
        for k, (f, df) in enumerate(pairs):
            rp, r1 = taylor_rates_vector(f, df, p, dp, h0=0.5, steps=8)
            assert_taylor(rp, r1, expect=expect, label=f"x̄ jet part {k} in p")


@pytest.mark.parametrize("where", ["inside", 1, 2, 3, 4, 5])
def test_inverse_map_jet_taylor(where):
    """Every derivative of x̄(ℓ; p), in ℓ and in p, at a point inside an interval and 1e-8 m
    below each inner knot of the transition, on paths that cross it. (At the two outer knots the
    map joins a constant C⁴-smoothly: test_spline_continuity_order.)"""
    I = DesignInterpolation(HEIGHTS)
    knots = [t for t in I.knots() if HEIGHTS[0] - 0.06 < t < HEIGHTS[-1] + 0.03]
    assert len(knots) == 7
    y = 0.21 if where == "inside" else knots[where] - 1e-8
    rng = np.random.default_rng(7 if where == "inside" else where)
    _jet_tests(I, np.array([[0.09, y, 0.02]]), _design(rng), rng, up=None if where == "inside" else 1.0)


def test_inverse_map_jet_linear_inside_an_interval():
    rng = np.random.default_rng(5)
    _jet_tests(DesignInterpolation(HEIGHTS, "linear"), np.array([[-0.08, 0.2, 0.0]]), _design(rng), rng)


def test_jet_negative_control():
    """A wrong third derivative (A_yyy 1 % off) must give rate 1 in the same test."""
    rng = np.random.default_rng(3)
    I = DesignInterpolation(HEIGHTS)
    p = _design(rng)

    def d3_wrong(ell):
        j = inverse_design_map(ell.reshape(1, 3), p, I, C, 3, False)
        j.d3[:, 0, 1, 1, 1] *= 1.01
        return j.d3[0]
    f = lambda e: inverse_design_map(e.reshape(1, 3), p, I, C, 3, False).d2[0]  # noqa: E731
    rp, r1 = taylor_rates_vector(f, lambda e, v: d3_wrong(e) @ v, np.array([0.09, 0.2, 0.0]),
                                 np.array([0.0, 1e-2, 0.0]), h0=1.0, steps=12)
    assert_taylor(rp, r1, expect=1.0, label="wrong A_yyy")


def test_compose_matches_direct_chain_rule():
    """compose(f, u) for f(u) = u_0 u_1² and u = x̄ jet: against the jet of the product
    written out by hand through the first derivatives (scalar Taylor test of the composite)."""
    rng = np.random.default_rng(8)
    I = DesignInterpolation(HEIGHTS)
    p = _design(rng)

    def comp(ell):
        u = inverse_design_map(ell.reshape(1, 3), p, I, C, 3, True)
        a, b = u.v[:, 0], u.v[:, 1]
        f0 = (a * b * b)[:, None]
        f1 = np.stack([b * b, 2 * a * b, 0 * a], 1)[:, None]
        f2 = np.zeros((1, 1, 3, 3))
        f2[:, 0, 0, 1] = f2[:, 0, 1, 0] = 2 * b
        f2[:, 0, 1, 1] = 2 * a
        f3 = np.zeros((1, 1, 3, 3, 3))
        for i in ((0, 1, 1), (1, 0, 1), (1, 1, 0)):
            f3[(slice(None), 0) + i] = 2.0
        return compose((f0, f1, f2, f3), u)
    x0 = np.array([0.07, 0.26, 0.01])
    d = rng.standard_normal(3) * 1e-2
    rp, r1 = taylor_rates(lambda e: comp(e).v[0, 0], lambda e: comp(e).d1[0, 0], x0, d, h0=0.5, steps=8)
    assert_taylor(rp, r1, label="composite value")
    rp, r1 = taylor_rates_vector(lambda e: comp(e).d2[0, 0], lambda e, v: comp(e).d3[0, 0] @ v, x0, d, h0=0.5, steps=8)
    assert_taylor(rp, r1, label="composite d2")
    assert isinstance(comp(x0), Jet)
