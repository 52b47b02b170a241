"""Generic gap contact (mechanics/energies/gap_contact.py): quadrature, frame map, energy and its
derivatives, checked by closed forms and Taylor remainder rates against an analytic field."""
from math import factorial

import numpy as np
import pytest
from taylor import assert_taylor, taylor_rates, taylor_rates_vector

from brace_cli.brace.geometry import brace_points
from brace_cli.mechanics.energies.gap_contact import (
    FieldJet,
    contact_penalty,
    density_derivatives,
    element_arrays,
    frame_coordinates,
    gap_contact_terms,
    penalty,
    surface_quadrature,
    triangle_rule,
)

DELTA = 5e-4
KC = 1e7

# --------------------------------------------------------------------------------------------
# Quadrature
# --------------------------------------------------------------------------------------------


def _monomial_exact(i, j):
    """∫ u^i v^j over the reference triangle {u, v ≥ 0, u + v ≤ 1}, divided by its area ½."""
    return 2.0 * factorial(i) * factorial(j) / factorial(i + j + 2)


@pytest.mark.parametrize("n, degree", [(1, 1), (3, 2), (6, 4), (12, 6)])
def test_gauss_rules_exact_to_their_degree(n, degree):
    B, w = triangle_rule(n)
    assert B.shape == (n, 3) and np.allclose(B.sum(1), 1) and np.all(B > 0)
    assert abs(w.sum() - 1) < 1e-12 and np.all(w > 0)
    u, v = B[:, 1], B[:, 2]
    for i in range(degree + 1):
        for j in range(degree + 1 - i):
            assert abs(np.sum(w * u ** i * v ** j) - _monomial_exact(i, j)) < 1e-11, (n, i, j)
    # and not exact one degree higher (the degree claimed is the rule's own)
    errs = [abs(np.sum(w * u ** i * v ** (degree + 1 - i)) - _monomial_exact(i, degree + 1 - i))
            for i in range(degree + 2)]
    assert max(errs) > 1e-8


@pytest.mark.parametrize("m", [2, 3, 4, 8])
def test_subdivision_rule(m):
    B, w = triangle_rule(m * m)
    assert B.shape == (m * m, 3) and np.all(B > 0) and np.allclose(B.sum(1), 1)
    assert abs(w.sum() - 1) < 1e-12
    # linear functions exactly (each sub-triangle's centroid); u² with error 1/(12 m²)·(area-mean of …)
    u = B[:, 1]
    assert abs(np.sum(w * u) - 1 / 3) < 1e-13
    err = abs(np.sum(w * u ** 2) - _monomial_exact(2, 0))
    err2 = abs(np.sum(triangle_rule(4 * m * m)[1] * triangle_rule(4 * m * m)[0][:, 1] ** 2) - _monomial_exact(2, 0))
    assert 3.5 < err / err2 < 4.5  # second order in the sub-triangle size
    # distinct points (a uniform subdivision has no duplicates)
    assert len(np.unique(np.round(B, 12), axis=0)) == m * m


def test_bad_rule():
    with pytest.raises(ValueError, match="points per triangle"):
        triangle_rule(5)


def test_surface_quadrature_areas():
    rng = np.random.default_rng(0)
    V = rng.standard_normal((6, 3))
    F = np.array([[0, 1, 2], [2, 3, 4], [1, 4, 5]])
    area = 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    for n in (1, 3, 6, 12, 16):
        tri, bary, w = surface_quadrature(V, F, n)
        assert len(tri) == len(bary) == len(w) == 3 * n
        assert np.allclose(np.bincount(tri, w), area, rtol=1e-13)
        # a linear function integrates exactly: ∫ x = area · centroid
        x = np.einsum("nk,nkd->nd", bary, V[F[tri]])
        assert np.allclose(np.einsum("n,nd->d", w, x), (area[:, None] * V[F].mean(1)).sum(0), rtol=1e-12)


# --------------------------------------------------------------------------------------------
# Frame coordinates and penalty
# --------------------------------------------------------------------------------------------


def test_frame_coordinates_invert_the_rigid_map():
    """ℓ = h + U(x − o) with o = h + t, u_i = G e_i maps X = G(d − h) + h + t back to d."""
    rng = np.random.default_rng(1)
    h = np.array([0.01, 0.2, -0.06])
    q = np.r_[0.01 * rng.standard_normal(3), 0.1 * rng.standard_normal(4)]
    d = h + 0.1 * rng.standard_normal((10, 3))
    for hf in (0, 1):
        X = brace_points(q, d, np.full(10, hf), h)
        o = h + q[:3]
        u = brace_points(q, h + np.eye(3), np.full(3, hf), h) - o
        assert np.allclose(u @ u.T, np.eye(3), atol=1e-14)
        assert np.allclose(frame_coordinates(X, o, u, h), d, atol=1e-14)


def test_contact_penalty():
    phi = np.array([-2e-3, -DELTA, -1e-4, 0.0, 1e-4, 3e-3])
    psi, d1, d2 = contact_penalty(phi, DELTA)
    ref = penalty(phi[:3], DELTA)
    for a, b in zip((psi, d1, d2), ref):
        assert np.array_equal(a[:3], b)
    assert np.all(psi[3:] == 0) and np.all(d1[3:] == 0) and np.all(d2[3:] == 0)
    # C²: value and first two derivatives continuous at −δ and 0
    for x0 in (-DELTA, 0.0):
        lo, hi = contact_penalty(np.array([x0 - 1e-12, x0 + 1e-12]), DELTA)[2]
        assert abs(lo - hi) < 1e-8


# --------------------------------------------------------------------------------------------
# Analytic field: a sphere of radius p0 about (p1, p2, p3), weight exp(−p4 ℓᵀDℓ)
# --------------------------------------------------------------------------------------------

DW = np.diag([0.5, 1.0, 0.0])


def sphere_field(ell, p, design=True, wrong=None):
    """φ = p0 − ‖ℓ − m‖ (φ < 0 outside the sphere: penetration), w = exp(−p4 ℓᵀDℓ).

    ``wrong``: "hessian" drops the curvature part of ∇²φ (negative control)."""
    m, R, a = p[1:4], p[0], p[4]
    v = ell - m
    r = np.linalg.norm(v, axis=1)
    nrm = v / r[:, None]
    eye = np.eye(3)
    P = len(p)
    phi_v = R - r
    proj = (eye - nrm[:, :, None] * nrm[:, None, :]) / r[:, None, None]
    d2 = -proj if wrong != "hessian" else np.zeros_like(proj)
    pp = np.zeros((len(ell), P))
    pp[:, 0], pp[:, 1:4] = 1.0, nrm
    pd1 = np.zeros((len(ell), P, 3))
    pd1[:, 1:4] = proj
    phi = FieldJet(phi_v, -nrm, d2, pp, pd1)
    qf = np.einsum("ni,ij,nj->n", ell, DW, ell)
    gq = 2 * ell @ DW
    w_v = np.exp(-a * qf)
    wd1 = -a * w_v[:, None] * gq
    wd2 = w_v[:, None, None] * (a * a * gq[:, :, None] * gq[:, None, :] - 2 * a * DW)
    wp = np.zeros((len(ell), P))
    wp[:, 4] = -qf * w_v
    wpd1 = np.zeros((len(ell), P, 3))
    wpd1[:, 4] = w_v[:, None] * gq * (a * qf - 1)[:, None]
    w = FieldJet(w_v, wd1, wd2, wp, wpd1)
    idx = np.flatnonzero(phi_v < 0)
    take = lambda j: FieldJet(*(x[idx] for x in j))  # noqa: E731
    return idx, take(phi), take(w)


class Scene:
    """Small triangle patch against the sphere body: the variables z = (nodes, o, u)."""

    def __init__(self, n_points=12, radius=0.1, spread=2e-3, seed=0):
        rng = np.random.default_rng(seed)
        self.h = np.array([0.0, 0.1, 0.0])
        # nodes around the sphere surface (radius 0.1 about m), some beyond it
        dirs = np.array([0.0, 0.0, 1.0]) + 0.1 * rng.standard_normal((6, 3))  # a patch ~2 cm wide
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        self.m = np.array([0.0, 0.1, 0.0])
        self.nodes = self.m + dirs * (radius + spread * rng.uniform(-1, 1.5, (6, 1)))
        self.faces = np.array([[0, 1, 2], [1, 2, 3], [2, 3, 4], [3, 4, 5]])
        self.tri, self.bary, self.wq = surface_quadrature(self.nodes, self.faces, n_points)
        self.p = np.array([radius, *self.m, 20.0])
        self.o = self.h.copy()
        self.u = np.eye(3)
        self.nn = len(self.nodes)

    def split(self, z):
        nn = self.nn
        return z[:3 * nn].reshape(nn, 3), z[3 * nn:3 * nn + 3], z[3 * nn + 3:].reshape(3, 3)

    def z0(self):
        return np.concatenate([self.nodes.ravel(), self.o, self.u.ravel()])

    def terms(self, z, p, wrong=None):
        X, o, u = self.split(z)
        x = np.einsum("nk,nkd->nd", self.bary, X[self.faces[self.tri]])
        idx, phi, w = sphere_field(frame_coordinates(x, o, u, self.h), p, True, wrong)
        r = gap_contact_terms(x, o, u, idx, phi, w, KC * self.wq, KC, DELTA)
        act = r["active"]
        el = element_arrays(r, self.bary[act])
        slots = np.concatenate([self.faces[self.tri[act]], np.tile(self.nn + np.arange(4), (len(act), 1))], axis=1)
        dofs = (3 * slots[:, :, None] + np.arange(3)).reshape(len(act), 21)
        return r, el, dofs

    def energy(self, z, p=None):
        return self.terms(z, self.p if p is None else p)[0]["energy"]

    def gradient(self, z, p=None, wrong=None):
        r, el, dofs = self.terms(z, self.p if p is None else p, wrong)
        g = np.zeros(3 * self.nn + 12)
        np.add.at(g, dofs, el["grad"].reshape(len(dofs), 21))
        return g

    def hess_vec(self, z, d, wrong=None):
        r, el, dofs = self.terms(z, self.p, wrong)
        out = np.zeros(3 * self.nn + 12)
        np.add.at(out, dofs, np.einsum("nij,nj->ni", el["H"], d[dofs]))
        return out

    def design_jac_vec(self, z, dp):
        """∂(∇_z W)/∂p · dp."""
        r, el, dofs = self.terms(z, self.p)
        out = np.zeros(3 * self.nn + 12)
        np.add.at(out, dofs, np.einsum("npk,p->nk", el["pgrad"].reshape(len(dofs), len(dp), 21), dp))
        return out


def _directions(sc, rng, scale=1e-3):
    d = rng.standard_normal(3 * sc.nn + 12)
    d[3 * sc.nn:] *= 0.01 / scale  # o [m] and u [1]: comparable effect on ℓ
    return d / np.linalg.norm(d) * scale


def test_scene_has_contact_in_every_regime():
    sc = Scene()
    r, _, _ = sc.terms(sc.z0(), sc.p)
    x = np.einsum("nk,nkd->nd", sc.bary, sc.nodes[sc.faces[sc.tri]])
    phi = sc.p[0] - np.linalg.norm(x - sc.m, axis=1)
    assert np.any(phi < -DELTA) and np.any((phi > -DELTA) & (phi < 0)) and np.any(phi > 0)
    assert np.array_equal(r["active"], np.flatnonzero(phi < 0))
    # total force = Σ a w p with p = k_c |φ| beyond the blend
    ell = frame_coordinates(x, sc.o, sc.u, sc.h)
    w = np.exp(-sc.p[4] * np.einsum("ni,ij,nj->n", ell, DW, ell))
    deep = phi < -DELTA
    assert np.allclose(r["pressure"][deep], KC * (-phi[deep] - DELTA / 2), rtol=1e-12)
    assert abs(r["total_force"] - np.sum(sc.wq * w * r["pressure"])) < 1e-12 * r["total_force"]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_taylor_nodes_frame(seed):
    """Gradient and Hessian of W in (skin nodes, o, u) together, and each block alone."""
    sc = Scene(seed=seed)
    rng = np.random.default_rng(10 + seed)
    z0 = sc.z0()
    for mask in (None, slice(0, 3 * sc.nn), slice(3 * sc.nn, 3 * sc.nn + 3), slice(3 * sc.nn + 3, None)):
        d = _directions(sc, rng)
        if mask is not None:
            keep = np.zeros_like(d)
            keep[mask] = d[mask]
            d = keep / np.linalg.norm(keep) * 1e-3
        rp, r1 = taylor_rates(sc.energy, sc.gradient, z0, d, h0=1.0, steps=8)
        assert_taylor(rp, r1, label=f"W, mask {mask}")
        rp, r1 = taylor_rates_vector(sc.gradient, sc.hess_vec, z0, d, h0=1.0, steps=8)
        assert_taylor(rp, r1, label=f"∇W, mask {mask}")


def test_taylor_design():
    sc = Scene(seed=3)
    rng = np.random.default_rng(4)
    z0 = sc.z0()
    for _ in range(3):
        dp = rng.standard_normal(5) * np.array([1e-3, 1e-3, 1e-3, 1e-3, 1.0])
        f = lambda p: sc.energy(z0, p)  # noqa: E731
        g = lambda p: sc.terms(z0, p)[0]["dE_dp"]  # noqa: E731
        rp, r1 = taylor_rates(f, g, sc.p, dp, h0=1.0, steps=8)
        assert_taylor(rp, r1, label="W(p)")
        G = lambda p: sc.gradient(z0, p)  # noqa: E731
        rp, r1 = taylor_rates_vector(G, lambda p, v: sc.design_jac_vec(z0, v), sc.p, dp, h0=1.0, steps=8)
        assert_taylor(rp, r1, label="∇_z W(p)")


def test_penalty_blend_crossing():
    """A path from deep contact through the blend [−δ, 0] to no contact: still rate 2 (C²)."""
    sc = Scene(n_points=6, spread=0.0, seed=5)
    z0 = sc.z0()
    # move the whole patch radially so that φ of its points is −δ/2 … then along the normal
    x = np.einsum("nk,nkd->nd", sc.bary, sc.nodes[sc.faces[sc.tri]])
    nrm = (x - sc.m) / np.linalg.norm(x - sc.m, axis=1, keepdims=True)
    shift = np.zeros_like(z0)
    phi = sc.p[0] - np.linalg.norm(x - sc.m, axis=1)
    shift[:3 * sc.nn] = np.tile(nrm.mean(0), sc.nn) * (phi.mean() + 0.5 * DELTA)
    z_mid = z0 + shift  # points beyond the sphere by ~δ/2: in the blend
    d = np.zeros_like(z0)
    d[:3 * sc.nn] = np.tile(nrm.mean(0), sc.nn)
    d /= np.linalg.norm(d)
    r = sc.terms(z_mid, sc.p)[0]
    assert len(r["active"]) > 0
    xm = np.einsum("nk,nkd->nd", sc.bary, sc.split(z_mid)[0][sc.faces[sc.tri]])
    phi = sc.p[0] - np.linalg.norm(xm - sc.m, axis=1)
    assert np.sum((phi > -DELTA) & (phi < 0)) >= 2  # in the blend; the path crosses −δ and 0
    for sgn in (1.0, -1.0):  # deeper (crossing −δ) and out (crossing 0)
        rp, r1 = taylor_rates_vector(sc.gradient, sc.hess_vec, z_mid, sgn * d, h0=4 * DELTA, steps=8)
        assert_taylor(rp, r1, label=f"∇W across the blend, direction {sgn}")


def test_negative_control_wrong_hessian():
    """Dropping w ψ' ∇²φ (the curvature term) must fail the same Hessian test: rate 1."""
    sc = Scene(seed=0)
    z0 = sc.z0()
    d = _directions(sc, np.random.default_rng(7))
    rp, r1 = taylor_rates_vector(lambda z: sc.gradient(z), lambda z, v: sc.hess_vec(z, v, wrong="hessian"),
                                 z0, d, h0=1.0, steps=14)
    assert_taylor(rp, r1, expect=1.0, label="wrong Hessian: rate 1")


def test_density_matches_closed_form():
    """E, ∇E for a deep point with w = 1, ψ = ½(φ + δ/2)² + δ²/24."""
    ell = np.array([[0.0, 0.0, 0.12]])
    p = np.array([0.1, 0.0, 0.0, 0.0, 0.0])
    idx, phi, w = sphere_field(ell, p)
    d = density_derivatives(phi, w, np.array([2.0]), DELTA)
    ph = 0.1 - 0.12
    assert abs(d["E"][0] - 2.0 * (0.5 * (ph + DELTA / 2) ** 2 + DELTA ** 2 / 24)) < 1e-15
    assert np.allclose(d["e1"][0], 2.0 * (ph + DELTA / 2) * np.array([0, 0, -1.0]), rtol=1e-13)
