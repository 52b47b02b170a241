"""3D metrics of a spine configuration, each a smooth function of a few world vectors with its
exact gradient (docs/objective.md, "Clinical metrics"; axes of docs/design.md 3.2: x the
patient's left, y up, z anterior).

Every angle is measured against the *pelvis frame* P = (P_x, P_y, P_z): the world axes at rest,
carried by the pelvis (the pelvis is fixed in every shipped scene, so P is the world frame).

* **Sagittal angle of an endplate** (``sagittal_angle``): with a the endplate's anterior
  direction and n its normal (both unit, in the vertebra's frame ``endplate_frames``),

      γ = atan2(n·P_z, a·P_z),

  the rotation about the vertebra's own lateral axis that brings its normal into the pelvis's
  frontal plane: the angle between a and the projection of P_z onto the vertebra's own sagittal
  plane (span of a and n). γ > 0: the vertebra is flexed forward (its top leans anterior).
  For a rotation R = Rz(θ) Ry(ψ) Rx(γ) (the synthetic spine's, anatomy/spine.py) it is exactly γ,
  whatever the frontal tilt θ and the axial rotation ψ. (The lateral-radiograph projection
  atan2(−a·P_y, a·P_z) is γ only for θ = ψ = 0: tan β = cos θ tan γ at ψ = 0.)
* **Kyphosis** T4–T12 = γ_sup(T4) − γ_inf(T12), **lordosis** L1–L5 = γ_inf(L5) − γ_sup(L1):
  both positive for the normal profile (thoracic kyphosis, lumbar lordosis).
* **Axial rotation** (``axial_rotation``) of a vertebra with lateral axis l (the mean of its
  two endplate lateral directions): u = (l·P_x, l·P_y, l·P_z),

      ψ = atan2(−u_z, √(u_x² + u_y²)),

  the angle of l out of the pelvis's frontal plane; ψ > 0: the vertebral body (anterior, +z)
  turned toward the patient's left (+x), i.e. a positive rotation about +y. Exactly ψ for
  R = Rz(θ) Ry(ψ) Rx(γ).
* **Trunk shift** (``lateral_offset``): (c_T1 − c_S1)·P_x, the lateral offset of the T1 body
  centre from the vertical through the S1 endplate centre (the pelvis origin); > 0 toward the
  patient's left.

Each function returns the value and the gradients with respect to each of its vector
arguments (tuples of (3,) arrays), so the reduced objective's adjoint can use them
(design/metrics.py).
"""
from __future__ import annotations

import numpy as np

__all__ = ["endplate_frames", "sagittal_angle", "axial_rotation", "lateral_offset", "lateral_axis"]


def _unit(v):
    v = np.asarray(v, float)
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    if np.any(n == 0.0):
        raise ValueError("zero direction")
    return v / n


def endplate_frames(lateral):
    """Body-frame anterior a and normal n (each (m,3), unit) of endplates with body-frame lateral
    directions `lateral` (m,3): a = the body z axis made orthogonal to the lateral direction d,
    n = a × d (for d = e_x: a = e_z, n = e_y)."""
    d = _unit(lateral)
    ez = np.array([0.0, 0.0, 1.0])
    a = _unit(ez - (d @ ez)[..., None] * d)
    return a, np.cross(a, d)


def lateral_axis(endplate_sup, endplate_inf):
    """A vertebra's body-frame lateral axis: the unit mean of its two endplate lateral
    directions (each oriented toward +x of the body frame first)."""
    s = _unit(endplate_sup)
    i = _unit(endplate_inf)
    i = np.where((np.sum(s * i, axis=-1) < 0)[..., None], -i, i)
    return _unit(s + i)


def sagittal_angle(n, a, pz):
    """γ = atan2(n·P_z, a·P_z) and its gradients (dγ/dn, dγ/da, dγ/dP_z)."""
    n, a, pz = (np.asarray(v, float) for v in (n, a, pz))
    y, x = float(n @ pz), float(a @ pz)
    r2 = x * x + y * y
    if r2 == 0.0:
        raise ValueError("endplate perpendicular to the pelvis's anterior axis in its own sagittal plane")
    return float(np.arctan2(y, x)), x / r2 * pz, -y / r2 * pz, (x * n - y * a) / r2


def axial_rotation(l, px, py, pz):
    """ψ = atan2(−u_z, √(u_x² + u_y²)), u_i = l·P_i, and its gradients (dψ/dl, dψ/dP_x, dψ/dP_y,
    dψ/dP_z)."""
    l = np.asarray(l, float)
    P = np.stack([np.asarray(v, float) for v in (px, py, pz)])
    u = P @ l
    h = float(np.hypot(u[0], u[1]))
    r2 = h * h + u[2] * u[2]
    if h == 0.0:
        raise ValueError("lateral axis along the pelvis's anterior axis")
    du = np.array([u[2] / r2 * u[0] / h, u[2] / r2 * u[1] / h, -h / r2])
    return float(np.arctan2(-u[2], h)), du @ P, du[0] * l, du[1] * l, du[2] * l


def lateral_offset(c_top, c_base, px):
    """(c_top − c_base)·P_x and its gradients (d/dc_top, d/dc_base, d/dP_x)."""
    c_top, c_base, px = (np.asarray(v, float) for v in (c_top, c_base, px))
    return float((c_top - c_base) @ px), px.copy(), -px, c_top - c_base
