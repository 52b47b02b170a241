"""The richer design `design.axes: [x, z]` (anterior–posterior scale t_k and eccentricity f_k per
height): the inverse design map against the design transform, Taylor tests of its ℓ- and
p-derivatives, the general chain rule of `pull_back` against the lateral-only one, and the
adjoint gradient of a braced S1 with 4K parameters through `bc.gradcheck`."""
import numpy as np
import pytest
from taylor import assert_taylor, taylor_rates_vector

import brace_cli as bc
from brace_cli.brace.design_map import DesignInterpolation, inverse_design_map, pull_back
from brace_cli.brace.geometry import design_transform
from brace_cli.errors import ConfigError
from brace_cli.io.config import load_pipeline

H = np.array([0.10, 0.18, 0.30])
CX, CZ = 0.01, -0.02


def xz_design(rng):
    K = len(H)
    return np.concatenate([rng.uniform(0.9, 1.1, K), rng.uniform(-0.02, 0.02, K),
                           rng.uniform(0.9, 1.1, K), rng.uniform(-0.02, 0.02, K)])


@pytest.mark.parametrize("kind", ["rounded", "spline"])
def test_inverse_map_inverts_the_transform(kind):
    rng = np.random.default_rng(0)
    interp = DesignInterpolation(H, kind)
    xbar = np.column_stack([rng.uniform(-0.15, 0.15, 50), rng.uniform(0.05, 0.35, 50), rng.uniform(-0.1, 0.1, 50)])
    p = xz_design(rng)
    d, dd = design_transform(xbar, p, H, CX, interp, CZ)
    assert np.array_equal(d[:, 1], xbar[:, 1]) and np.abs(d[:, 2] - xbar[:, 2]).max() > 1e-3  # z moves
    back = inverse_design_map(d, p, interp, CX, 0, False, CZ).v
    assert np.abs(back - xbar).max() < 1e-12
    # the transform is linear in p: dd/dp is its exact Jacobian
    e = rng.standard_normal(len(p))
    d2, _ = design_transform(xbar, p + e, H, CX, interp, CZ)
    assert np.abs(d2 - d - dd @ e).max() < 1e-12


def _jets(ell, p, interp):
    return inverse_design_map(ell, p, interp, CX, 3, True, CZ)


@pytest.mark.parametrize("part", ["v", "d1", "d2"])
def test_inverse_map_derivatives_taylor(part):
    """Each ℓ-derivative level against the next (ℓ direction) and its p-part (p direction)."""
    rng = np.random.default_rng(1)
    interp = DesignInterpolation(H, "rounded")
    ell = np.column_stack([rng.uniform(-0.1, 0.1, 8), rng.uniform(0.12, 0.28, 8), rng.uniform(-0.1, 0.1, 8)])
    p = xz_design(rng)
    nxt = {"v": "d1", "d1": "d2", "d2": "d3"}[part]
    ppart = {"v": "p", "d1": "pd1", "d2": "pd2"}[part]
    dl = rng.standard_normal(ell.shape) * 0.01
    f = lambda h: getattr(_jets(ell + h[0] * dl, p, interp), part).ravel()  # noqa: E731
    J = getattr(_jets(ell, p, interp), nxt)
    jd = np.einsum("nc...i,ni->nc...", J, dl)
    assert_taylor(*taylor_rates_vector(f, lambda x, d: jd.ravel(), np.zeros(1), np.ones(1), h0=1.0))
    dp = rng.standard_normal(len(p)) * 0.01
    g = lambda h: getattr(_jets(ell, p + h[0] * dp, interp), part).ravel()  # noqa: E731
    Jp = getattr(_jets(ell, p, interp), ppart)
    jpd = np.einsum("ncp...,p->nc...", Jp, dp)
    assert np.abs(Jp[:, 2, 2 * len(H):]).max() > 0  # the z component depends on (t, f)
    assert_taylor(*taylor_rates_vector(g, lambda x, d: jpd.ravel(), np.zeros(1), np.ones(1), h0=1.0))


def test_general_pull_back_equals_the_lateral_one():
    """For an [x] design the general chain rule (axes (0, 2)) gives the specialised one's numbers."""
    rng = np.random.default_rng(2)
    interp = DesignInterpolation(H, "rounded")
    ell = np.column_stack([rng.uniform(-0.1, 0.1, 6), rng.uniform(0.12, 0.28, 6), rng.uniform(-0.1, 0.1, 6)])
    p = np.concatenate([rng.uniform(0.9, 1.1, 3), rng.uniform(-0.02, 0.02, 3)])
    xb = inverse_design_map(ell, p, interp, CX, 3, True)
    F = [rng.standard_normal(6), rng.standard_normal((6, 3)), rng.standard_normal((6, 3, 3)),
         rng.standard_normal((6, 3, 3, 3))]
    F[2] = F[2] + np.swapaxes(F[2], 1, 2)
    F[3] = sum(np.transpose(F[3], perm) for perm in [(0, 1, 2, 3), (0, 2, 1, 3), (0, 3, 2, 1), (0, 1, 3, 2),
                                                     (0, 2, 3, 1), (0, 3, 1, 2)])
    a = pull_back(F, xb)
    xb.p_components = (0, 2)
    b = pull_back(F, xb)
    for k in ("p", "pd1", "pd2"):
        assert np.abs(getattr(a, k) - getattr(b, k)).max() <= 1e-12 * np.abs(getattr(a, k)).max(), k


def test_axes_configuration():
    cfg = load_pipeline(None, {"design.axes": ["x", "z"]})
    assert cfg["design"]["axes"] == ["x", "z"]
    with pytest.raises(ConfigError, match="design.axes"):
        load_pipeline(None, {"design.axes": ["z"]})


def test_xz_brace_gradcheck(coarse_s1, tmp_path):
    brace = bc.init_brace(coarse_s1 / "mesh.h5", overrides={"design.axes": ["x", "z"]})
    K = len(brace.brace["heights"])
    assert brace.brace["design_initial"].shape == (4 * K,) and brace.brace["design_bounds"].shape == (4 * K, 2)
    assert np.array_equal(brace.brace["design_initial"], np.r_[np.ones(K), np.zeros(K), np.ones(K), np.zeros(K)])
    brace.save(tmp_path / "brace.h5")
    check = bc.gradcheck(tmp_path / "brace.h5", eps=1e-5, h0=1e-4, steps=5)
    assert check.error <= 1e-4, (check.error, check.adjoint, check.fd)
    assert np.abs(check.adjoint[2 * K:]).max() > 1e-3 * np.abs(check.adjoint).max()  # t, f matter
    for t in check.taylor.values():
        assert t.exact or abs(t.rate() - 2.0) <= 0.25, t.first_rates
