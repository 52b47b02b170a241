"""Applied loads on bones, in point space (same return convention as the other terms).

* Force F at a point p carried by a bone:  W = −F·p.
* Moment M on a bone whose three axes are u_i (world unit axes e_i at rest)::

      W = −Σ_i M_i ψ_i,   ψ_i = θ_i(ua = u, ub = I)   (joints.angle_derivatives),

  i.e. ψ_i = atan2(½ (u_j·e_k − u_k·e_j), ½ (u_j·e_j + u_k·e_k)).  For a rotation of the bone by
  φ about world axis i, ψ_i = φ exactly, so a single joint of stiffness kr under a moment M about
  one axis is in equilibrium at exactly θ = M / kr.  For general rotations the work-conjugate
  moment equals M to first order (ψ is the rotation vector to first order); the load is
  conservative by construction (it has a potential).
* A uniform body force on the tissue: consistent nodal dead loads (`body_force_nodal_loads`),
  applied with `applied_force_terms` (used by benchmarks/peers).
* A force of fixed magnitude f at a point x aimed at a fixed point c (`aimed_force_terms`):
  W = f (|x − c| − r0), the force −∇W = f (c − x)/|x − c| always points at c. The skin pads of
  the validation scene (validation/pads.py): aimed at a point on the line of the push, so the
  load turns with the skin like a pad pressing on it instead of keeping its world direction.
"""
from __future__ import annotations

import numpy as np

from brace_cli.mechanics.energies.joints import angle_derivatives

__all__ = ["applied_force_terms", "applied_moment_terms", "body_force_nodal_loads", "aimed_force_terms"]


def applied_force_terms(p, F):
    """Dead load F [N] at points p [m]: W = −F·p.

    Returns ``(energy (n,), grad (n,1,3) = −F, H zeros (n,3,3))`` (one slot: p).
    """
    p = np.asarray(p, dtype=float)
    F = np.broadcast_to(np.asarray(F, dtype=float), p.shape)
    energy = -np.einsum("nx,nx->n", F, p)
    return energy, -F[:, None, :].copy(), np.zeros((p.shape[0], 3, 3))


def body_force_nodal_loads(tets, volume, b, n_nodes):
    """Consistent nodal forces of a uniform body force b [N/m³] on linear tetrahedra.

    W = −∫ b·x dV = −Σ_e V_e b·(x_0 + x_1 + x_2 + x_3)/4 (x linear, its mean over a tet is the
    mean of its nodes), so node n carries the dead load F_n = b Σ_{e ∋ n} V_e / 4; pass the
    result to `applied_force_terms` for W, ∇W = −F_n and the zero Hessian.  Returns (n_nodes, 3).
    """
    share = np.bincount(np.asarray(tets).ravel(), weights=np.repeat(np.asarray(volume, float) / 4.0, 4),
                        minlength=n_nodes)
    return share[:, None] * np.asarray(b, float)[None, :]


def applied_moment_terms(u, M):
    """Moment M [N·m] (world components, per axis) on a bone with axes u (n,3,3), u[:, i] axis i.

    W = −Σ_i M_i ψ_i(u),  ∇W = −Σ_i M_i ∇ψ_i,  ∇²W = −Σ_i M_i ∇²ψ_i   (ψ_i: module docstring).

    Returns ``(energy (n,), grad (n,3,3), H (n,9,9))``, slots [u0, u1, u2], index 3*slot+coord.
    The Hessian is exact and in general indefinite (it is a load, not a stiffness).
    """
    u = np.asarray(u, dtype=float)
    n = u.shape[0]
    M = np.broadcast_to(np.asarray(M, dtype=float), (n, 3))
    world = np.broadcast_to(np.eye(3), (n, 3, 3))
    psi, dpsi, d2psi = angle_derivatives(u, world, order=2)
    # The world axes are fixed: keep only the derivatives w.r.t. the bone's axes (first 9 entries).
    energy = -np.sum(M * psi, axis=1)
    grad = -np.einsum("ni,nia->na", M, dpsi[:, :, :9]).reshape(n, 3, 3)
    H = -np.einsum("ni,niab->nab", M, d2psi[:, :, :9, :9])
    return energy, grad, H


def aimed_force_terms(x, c, f, r0=0.0):
    """Forces of magnitude f [N] at points x aimed at fixed points c: W = f (|x − c| − r0).

    With r = |x − c|, u = (x − c)/r:  ∇W = f u,  ∇²W = (f / r)(I − u uᵀ) (PSD for f ≥ 0: the
    load resists a sideways move like a string under tension f). x, c (n,3); f, r0 (n,) or
    scalars. Returns ``(energy (n,), grad (n,1,3), H (n,3,3))``; undefined at x = c.
    """
    x = np.asarray(x, dtype=float)
    d = x - np.asarray(c, dtype=float)
    r = np.linalg.norm(d, axis=1)
    f = np.broadcast_to(np.asarray(f, dtype=float), r.shape)
    u = d / r[:, None]
    H = (f / r)[:, None, None] * (np.eye(3) - u[:, :, None] * u[:, None, :])
    return f * (r - r0), (f[:, None] * u)[:, None, :], H
