r"""Penalty contact of surface quadrature points against rigid bodies whose surface is a smooth
gap field in the body's own frame (docs/design.md 4.3; docs/contact.md).

Generic: a *body* is a rigid frame (a point o and orthonormal axes u_1, u_2, u_3, each carried
by the body) plus a gap field φ(ℓ; p) and a weight w(ℓ; p) ∈ [0, 1] written in the body's frame
coordinates ℓ; p are the parameters the body's shape depends on. The *points* x_k are fixed
barycentric combinations of surface nodes with fixed weights a_k (``surface_quadrature``).

Frame coordinates
-----------------
    ℓ_i = h_i + u_i·(x − o),     i = 1, 2, 3,

h the reference position of o. Derivatives (r = x − o):

    ∂ℓ_i/∂x = u_i,   ∂ℓ_i/∂o = −u_i,   ∂ℓ_i/∂u_j = δ_ij r,
    ∂²ℓ_i/∂x∂u_i = I,   ∂²ℓ_i/∂o∂u_i = −I,   all other second derivatives 0.

For a rigid body with rotation G and translation t (X = G(X̄ − h) + h + t), o = h + t and
u_i = G e_i give ℓ = Gᵀ(x − o) + h, the body-frame position of x.

Energy
------
Per point k and body, with κ_k = k_c a_k and ψ the C² penalty (``penalty``: ψ ≈ ½ φ² for
φ < −δ, a cubic blend on [−δ, 0], ψ = 0 for φ ≥ 0):

    E_k = κ_k w ψ(φ),
    ∇E  = κ (ψ ∇w + w ψ' ∇φ),
    ∇²E = κ (ψ ∇²w + ψ' (∇w ∇φᵀ + ∇φ ∇wᵀ) + w ψ'' ∇φ ∇φᵀ + w ψ' ∇²φ),
    ∂_p E  = κ (ψ ∂_p w + w ψ' ∂_p φ),
    ∂_p ∇E = κ (ψ' ∂_p φ ∇w + ψ ∂_p ∇w + ψ' ∂_p w ∇φ + w ψ'' ∂_p φ ∇φ + w ψ' ∂_p ∇φ),

(∇ = ∇_ℓ), pulled back to (x, o, u_1, u_2, u_3) by the chain rule (``frame_pullback``).
Pressure p_k = −k_c ψ'(φ_k) ≥ 0 (k_c (|φ| − δ/2) beyond the blend), total force Σ_k a_k w_k p_k.
φ ≥ 0 (no contact) and w = 0 (outside the body's contact window) give E = 0 with all
derivatives, so only the points with w > 0 and φ < 0 are carried: that is exact, not a switch.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = [
    "FieldJet",
    "penalty",
    "contact_penalty",
    "triangle_rule",
    "surface_quadrature",
    "frame_coordinates",
    "density_derivatives",
    "frame_pullback",
    "gap_contact_terms",
    "element_arrays",
]


class FieldJet(NamedTuple):
    """A scalar field of ℓ and p at n points: v (n,), d1 (n,3), d2 (n,3,3), p (n,P), pd1 (n,P,3)
    (None where not computed)."""

    v: np.ndarray
    d1: np.ndarray | None = None
    d2: np.ndarray | None = None
    p: np.ndarray | None = None
    pd1: np.ndarray | None = None


def penalty(phi, delta):
    """Penalty ψ(φ) per unit κ w, for φ < 0, with its first two derivatives (the paper's Eq. 2).

    delta = 0: ψ = ½ φ² (C¹: ψ'' jumps at φ = 0). delta > 0: ψ'' ramps linearly from 0 at φ = 0
    to 1 at φ = −δ, so ψ is C² with a Lipschitz ψ'' and the equilibrium x(p) is C¹ even when a
    quadrature point sits exactly at the contact boundary:
        −δ ≤ φ < 0:  ψ = −φ³/(6δ),            ψ' = −φ²/(2δ),   ψ'' = −φ/δ
        φ < −δ:      ψ = ½(φ + δ/2)² + δ²/24,  ψ' = φ + δ/2,    ψ'' = 1
    (the quadratic penalty shifted by δ/2; pressure = −k_c ψ').
    """
    phi = np.asarray(phi, float)
    if delta <= 0:
        return 0.5 * phi * phi, phi, np.ones_like(phi)
    ramp = phi >= -delta
    psi = np.where(ramp, -phi ** 3 / (6 * delta), 0.5 * (phi + delta / 2) ** 2 + delta ** 2 / 24)
    dpsi = np.where(ramp, -phi ** 2 / (2 * delta), phi + delta / 2)
    d2psi = np.where(ramp, -phi / delta, 1.0)
    return psi, dpsi, d2psi


def contact_penalty(phi, delta):
    """(ψ, ψ', ψ'') of ``penalty`` for φ < 0, and exactly 0 for φ ≥ 0."""
    phi = np.asarray(phi, float)
    out = [np.zeros_like(phi) for _ in range(3)]
    neg = phi < 0
    for a, b in zip(out, penalty(phi[neg], delta)):
        a[neg] = b
    return tuple(out)


# ---------------------------------------------------------------------------------------------
# Quadrature on triangles
# ---------------------------------------------------------------------------------------------

# Symmetric Gauss rules (Strang & Fix 1973; Dunavant 1985): orbits (barycentric a, b) of
# (a, a, 1−2a) [3 points] or (a, b, 1−a−b) [6 points], with the weight of each point.
_GAUSS = {
    3: ([(1 / 6, None, 1 / 3)], 2),
    6: ([(0.445948490915965, None, 0.223381589678011), (0.091576213509771, None, 0.109951743655322)], 4),
    12: ([(0.063089014491502, None, 0.050844906370207), (0.249286745170910, None, 0.116786275726379),
          (0.053145049844817, 0.310352451033784, 0.082851075618374)], 6),
}


def triangle_rule(n_points):
    """Barycentric points (m,3) and weights (m,) summing to 1 of an m-point rule on a triangle.

    n_points 1 (centroid, degree 1), 3, 6, 12 (symmetric Gauss rules of degree 2, 4, 6), or a
    square m² ≥ 4 other than those: the centroids of the m² congruent sub-triangles of a
    uniform subdivision (equal weights; the density doubles when m does).
    """
    n = int(n_points)
    if n == 1:
        return np.full((1, 3), 1 / 3), np.ones(1)
    if n in _GAUSS:
        pts, wts = [], []
        for a, b, w in _GAUSS[n][0]:
            if b is None:
                orbit = [(a, a, 1 - 2 * a), (a, 1 - 2 * a, a), (1 - 2 * a, a, a)]
            else:
                c = 1 - a - b
                orbit = [(a, b, c), (a, c, b), (b, a, c), (b, c, a), (c, a, b), (c, b, a)]
            pts += orbit
            wts += [w] * len(orbit)
        return np.array(pts), np.array(wts)
    m = int(round(np.sqrt(n)))
    if m * m != n or m < 2:
        raise ValueError(f"points per triangle must be 1, 3, 6, 12 or a square, got {n_points}")
    i, j = np.meshgrid(np.arange(m), np.arange(m), indexing="ij")
    up = i + j <= m - 1
    down = i + j <= m - 2
    u = np.concatenate([(i[up] + 1 / 3) / m, (i[down] + 2 / 3) / m])
    v = np.concatenate([(j[up] + 1 / 3) / m, (j[down] + 2 / 3) / m])
    return np.stack([1 - u - v, u, v], axis=1), np.full(n, 1.0 / n)


def surface_quadrature(vertices, faces, n_points):
    """Fixed quadrature on a triangulated surface: (tri (nq,), bary (nq,3), weight (nq,) m²).

    Point k lies on triangle tri[k] at barycentric bary[k] (of the triangle's three nodes, in
    face order); weight[k] is its share of the triangle's area in ``vertices`` (the rest shape).
    """
    V = np.asarray(vertices, float)
    F = np.asarray(faces, np.int64)
    B, w = triangle_rule(n_points)
    tri = V[F]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    nf, m = len(F), len(w)
    return np.repeat(np.arange(nf), m), np.tile(B, (nf, 1)), (area[:, None] * w[None, :]).ravel()


# ---------------------------------------------------------------------------------------------
# Frame coordinates and the energy density
# ---------------------------------------------------------------------------------------------


def frame_coordinates(x, o, u, h):
    """ℓ (n,3) = h + U (x − o): x (n,3), o (3,), u (3,3) with u[i] the axis u_i, h (3,)."""
    return np.asarray(h, float) + (np.asarray(x, float) - np.asarray(o, float)) @ np.asarray(u, float).T


def density_derivatives(phi, w, kappa, delta, order=2, design=True):
    """E (n,), and up to ``order``: ∇E (n,3), ∇²E (n,3,3); with design ∂_p E (n,P) (order ≥ 1)
    and ∂_p∇E (n,P,3) (order 2) (module doc). Keys E, e1, e2, ep, epd1 and dpsi = ψ' (n,).

    phi, w: ``FieldJet`` at the same n points (with the parts the order needs); kappa (n,) =
    k_c a_k; delta the penalty blend.
    """
    psi, dpsi, d2psi = contact_penalty(phi.v, delta)
    k = np.asarray(kappa, float)
    kp, kwd, kwdd = k * psi, k * w.v * dpsi, k * w.v * d2psi
    out = {"E": kp * w.v, "dpsi": dpsi}
    c = lambda a: a[:, None, None]  # noqa: E731
    if order >= 1:
        out["e1"] = kp[:, None] * w.d1 + kwd[:, None] * phi.d1
    if order >= 2:
        outer = lambda a, b: a[:, :, None] * b[:, None, :]  # noqa: E731
        out["e2"] = (c(kp) * w.d2 + c(k * dpsi) * (outer(w.d1, phi.d1) + outer(phi.d1, w.d1))
                     + c(kwdd) * outer(phi.d1, phi.d1) + c(kwd) * phi.d2)
    if design and order >= 1:
        out["ep"] = kp[:, None] * w.p + kwd[:, None] * phi.p
    if design and order >= 2:
        out["epd1"] = (c(k * dpsi) * phi.p[:, :, None] * w.d1[:, None, :] + c(kp) * w.pd1
                       + c(k * dpsi) * w.p[:, :, None] * phi.d1[:, None, :]
                       + c(kwdd) * phi.p[:, :, None] * phi.d1[:, None, :] + c(kwd) * phi.pd1)
    return out


def frame_pullback(e1, e2, x, o, u, epd1=None, sum_ff=False):
    """Chain rule from ℓ to (x, o, u_1, u_2, u_3) (module doc), vectorised over points.

    e1 (n,3), e2 (n,3,3) or None: ∂E/∂ℓ, ∂²E/∂ℓ²; x (n,3); o (3,); u (3,3) rows u_i; epd1
    (n,P,3). Returns grad_x (n,3), grad_f (n,4,3) [o, u_1, u_2, u_3] and, with e2, H_xx (n,3,3),
    H_xf (n,3,12), H_ff (n,12,12) (with `sum_ff`: its sum over the points, (12,12)) and, with epd1,
    pgrad_x (n,P,3), pgrad_f (n,P,4,3):

        grad_x = Uᵀ e1,   grad_o = −grad_x,   grad_{u_j} = e1_j r,
        H_xx = Uᵀ e2 U,   H_{x,u_j} = (Uᵀ e2)_{:,j} rᵀ + e1_j I,   H_{u_i,u_j} = e2_ij r rᵀ,
        the o rows and columns are minus the x ones (o enters only through r = x − o; its
        block with u_j carries −e1_j I), ∂_p grad = the same linear maps applied to ∂_p e1.
    """
    U = np.asarray(u, float)
    r = np.asarray(x, float) - np.asarray(o, float)
    n = len(r)
    gx = e1 @ U  # Uᵀ e1 per point
    gf = np.empty((n, 4, 3))
    gf[:, 0] = -gx
    gf[:, 1:] = e1[:, :, None] * r[:, None, :]
    out = {"grad_x": gx, "grad_f": gf}
    if e2 is None:
        return out
    Ue2 = np.einsum("ai,nab->nib", U, e2)  # (Uᵀ e2)[i, b]
    Hxx = Ue2 @ U
    Hxu = Ue2[:, :, :, None] * r[:, None, None, :]  # (n, 3 x-comp, j, 3 u_j-comp)
    Hxu = Hxu + e1[:, None, :, None] * np.eye(3)[None, :, None, :]
    Hxf = np.concatenate([-Hxx, Hxu.reshape(n, 3, 9)], axis=2)
    if sum_ff:  # Σ_k H_ff: the sums first (the o and u blocks of every point are never formed)
        Hff = np.empty((12, 12))
        Hff[:3, :3] = Hxx.sum(0)
        Hou = -Hxu.reshape(n, 3, 9).sum(0)
        Hff[:3, 3:], Hff[3:, :3] = Hou, Hou.T
        rr = r[:, :, None] * r[:, None, :]                                              # (n,3,3)
        Hff[3:, 3:] = np.tensordot(e2, rr, axes=([0], [0])).transpose(0, 2, 1, 3).reshape(9, 9)
    else:
        Huu = e2[:, :, None, :, None] * r[:, None, :, None, None] * r[:, None, None, None, :]  # (n,i,3,j,3)
        Hff = np.empty((n, 12, 12))
        Hff[:, :3, :3] = Hxx
        Hou = -Hxu.reshape(n, 3, 9)
        Hff[:, :3, 3:] = Hou
        Hff[:, 3:, :3] = np.swapaxes(Hou, 1, 2)
        Hff[:, 3:, 3:] = Huu.reshape(n, 9, 9)
    out.update(H_xx=Hxx, H_xf=Hxf, H_ff=Hff)
    if epd1 is not None:
        pgx = epd1 @ U
        pgf = np.empty(epd1.shape[:2] + (4, 3))
        pgf[:, :, 0] = -pgx
        pgf[:, :, 1:] = epd1[:, :, :, None] * r[:, None, None, :]
        out["pgrad_x"], out["pgrad_f"] = pgx, pgf
    return out


def gap_contact_terms(x, o, u, idx, phi, w, kappa, k_c, delta, order=2, design=True):
    """Contact of points x (nq,3) against one body: energy and derivatives (module doc).

    o (3,), u (3,3) rows u_i: the body's frame; idx (na,): the points with w > 0 and φ < 0 and
    phi, w their ``FieldJet``s at ℓ = ``frame_coordinates(x, o, u, h)`` (with the parts
    ``order`` and design need); kappa (nq,) = k_c a_k; k_c the penalty stiffness (for the
    pressure); delta its blend width; order 0 (energy), 1 (+ gradient), 2 (+ Hessian).
    Returns a dict:

      ``active (na,)``, ``energy``, ``pressure (nq,)`` [Pa], ``total_force`` [N] (Σ a w p);
      order ≥ 1: ``grad_x (na,3)``, ``grad_f (na,4,3)``; order 2: ``H_xx``, ``H_xf``, ``H_ff``
      (``frame_pullback``); design: ``dE_dp (P,)`` (order ≥ 1), ``pgrad_x (na,P,3)``,
      ``pgrad_f (na,P,4,3)`` (order 2).
    """
    x = np.asarray(x, float)
    kappa = np.asarray(kappa, float)
    d = density_derivatives(phi, w, kappa[idx], delta, order, design)
    pressure = np.zeros(len(x))
    pressure[idx] = -k_c * d["dpsi"]
    out = {"active": idx, "energy": float(d["E"].sum()), "pressure": pressure,
           "total_force": float(np.sum(kappa[idx] / k_c * w.v * pressure[idx]))}
    if order >= 1:
        out.update(frame_pullback(d["e1"], d.get("e2"), x[idx], o, u, d.get("epd1")))
    if "ep" in d:
        out["dE_dp"] = d["ep"].sum(axis=0)
    return out


def element_arrays(r, bary):
    """Per active point, the 7-slot element [n_0, n_1, n_2, o, u_1, u_2, u_3] of a
    ``gap_contact_terms`` result r, the point being x = Σ_a bary_a n_a (bary (na,3)):
    grad (na,7,3), H (na,21,21) (if r has the Hessian) and pgrad (na,P,7,3) (if r has p-parts).
    """
    b = np.asarray(bary, float)
    na = len(b)
    grad = np.concatenate([b[:, :, None] * r["grad_x"][:, None, :], r["grad_f"]], axis=1)
    out = {"grad": grad}
    if "H_xx" in r:
        H = np.empty((na, 21, 21))
        bb = (b[:, :, None, None, None] * b[:, None, None, :, None]) * r["H_xx"][:, None, :, None, :]
        H[:, :9, :9] = bb.reshape(na, 9, 9)
        Hnf = (b[:, :, None, None] * r["H_xf"][:, None]).reshape(na, 9, 12)
        H[:, :9, 9:] = Hnf
        H[:, 9:, :9] = np.swapaxes(Hnf, 1, 2)
        H[:, 9:, 9:] = r["H_ff"]
        out["H"] = H
    if "pgrad_x" in r:
        out["pgrad"] = np.concatenate([b[:, None, :, None] * r["pgrad_x"][:, :, None, :], r["pgrad_f"]], axis=2)
    return out
