"""Frontal-plane Cobb angle of the spine (docs/design.md section 6).

Per vertebra i the superior and inferior endplates carry a unit *lateral* direction
``d`` in the vertebra's body frame.  At a configuration with world-from-body rotations
``R_i`` the world direction is ``v = R_i d``; its frontal-plane (x-y) tilt is

    alpha(v) = atan2(v_y, v_x),   with v -> -v first when v_x < 0,

so a direction and its negative give the same tilt (alpha in (-pi/2, pi/2]).  The
Cobb angle of the main curve is

    Psi = max_{i <= j} | alpha_sup(i) - alpha_inf(j) |

over vertebra pairs with i above (or equal to) j in T1..L5 order; the maximising pair
are the end vertebrae.  For the adjoint the end vertebrae are held fixed, which makes
Psi a smooth function of the two endplate vectors (``cobb_angle_fixed``).
"""

from __future__ import annotations

import numpy as np

__all__ = ["endplate_angles", "cobb_angle", "cobb_angle_fixed", "frontal_tilt", "main_curve", "tilts_and_gradients"]


def frontal_tilt(v: np.ndarray) -> np.ndarray:
    """Tilt to the horizontal of the frontal projection of direction(s) ``v`` (..., 3).

    alpha = atan2(s v_y, s v_x) with s = sign(v_x) (s = +1 when v_x = 0), i.e. the
    projected direction is flipped to point toward +x so that v and -v agree.
    Returns radians in (-pi/2, pi/2].
    """
    v = np.asarray(v, dtype=float)
    vx, vy = v[..., 0], v[..., 1]
    # flip so the direction points toward +x: the endplate line has no orientation
    s = np.where(vx < 0.0, -1.0, 1.0)
    return np.arctan2(s * vy, s * vx)


def endplate_angles(rotations: np.ndarray, local_dirs: np.ndarray) -> np.ndarray:
    """Frontal tilt of each vertebra's endplate: alpha_i = tilt(R_i d_i).

    rotations (n,3,3) world-from-body, local_dirs (n,3) body-frame lateral
    directions; returns (n,) radians.
    """
    R = np.asarray(rotations, dtype=float)
    d = np.asarray(local_dirs, dtype=float)
    v = np.einsum("nij,nj->ni", R, d)
    return frontal_tilt(v)


def cobb_angle(rotations: np.ndarray, endplate_sup: np.ndarray,
               endplate_inf: np.ndarray) -> tuple[float, int, int]:
    """Largest |alpha_sup(i) - alpha_inf(j)| over i <= j, and the pair (i, j).

    Returns (angle_rad, upper_index, lower_index).  Ties are broken by the first
    pair in row-major (i, then j) order, so the result is deterministic.
    """
    a_sup = endplate_angles(rotations, endplate_sup)
    a_inf = endplate_angles(rotations, endplate_inf)
    n = a_sup.shape[0]
    diff = np.abs(a_sup[:, None] - a_inf[None, :])
    # only pairs with i above or equal to j count; -1 can never be the maximum
    diff = np.where(np.triu(np.ones((n, n), dtype=bool)), diff, -1.0)
    k = int(np.argmax(diff))  # argmax returns the first maximum in row-major order
    i, j = divmod(k, n)
    return float(diff[i, j]), i, j


def tilts_and_gradients(V: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Frontal tilts alpha (n,) of the endplate vectors V (n,3) and d alpha / dV (n,3).

    alpha = atan(v_y / v_x) (equal to the flipped atan2 away from v_x = 0), so
    d alpha/dv = (-v_y, v_x, 0) / (v_x^2 + v_y^2), which is invariant under v -> -v.
    """
    V = np.asarray(V, dtype=float)
    r2 = V[:, 0] ** 2 + V[:, 1] ** 2
    if np.any(r2 == 0.0):
        raise ValueError("endplate direction is perpendicular to the frontal plane")
    G = np.stack([-V[:, 1], V[:, 0], np.zeros(len(V))], axis=1) / r2[:, None]
    return frontal_tilt(V), G


def _tilt_and_grad(v: np.ndarray) -> tuple[float, np.ndarray]:
    """alpha(v) and d alpha / d v for one 3-vector (`tilts_and_gradients`)."""
    a, G = tilts_and_gradients(np.asarray(v, dtype=float)[None])
    return float(a[0]), G[0]


def cobb_angle_fixed(v_sup_world: np.ndarray, v_inf_world: np.ndarray
                     ) -> tuple[float, np.ndarray, np.ndarray]:
    """Cobb angle for fixed end vertebrae and its exact gradient.

    Psi = |alpha(v_sup) - alpha(v_inf)|,
    dPsi/dv_sup = s * dalpha(v_sup),  dPsi/dv_inf = -s * dalpha(v_inf),
    s = sign(alpha(v_sup) - alpha(v_inf)) (s = +1 at exactly 0).
    v_sup_world, v_inf_world: world endplate lateral vectors (3,), need not be unit.
    """
    a_s, g_s = _tilt_and_grad(v_sup_world)
    a_i, g_i = _tilt_and_grad(v_inf_world)
    d = a_s - a_i
    s = -1.0 if d < 0.0 else 1.0
    return abs(d), s * g_s, -s * g_i


def main_curve(rotations: np.ndarray, endplate_sup: np.ndarray, endplate_inf: np.ndarray,
               centres: np.ndarray, names=None) -> dict:
    """The main curve as a subject file describes it, measured on a spine.

    End vertebrae and angle from ``cobb_angle``; the apex is the vertebra strictly between
    the ends whose centre lies farthest (frontal plane) from the chord through the end
    vertebrae's centres (the most laterally deviated vertebra, SRS); the convex side is
    the side it deviates to (toward -x = patient's right).  Returns a dict with
    ``cobb_deg, upper_end, lower_end, apex, convex_side``; ``apex`` and ``convex_side``
    are None when the ends are adjacent (no vertebra between them).
    """
    names = list(names) if names is not None else (
        [f"T{i}" for i in range(1, 13)] + [f"L{i}" for i in range(1, 6)])
    angle, iu, il = cobb_angle(rotations, endplate_sup, endplate_inf)
    c = np.asarray(centres, dtype=float)[:, :2]
    out = {"cobb_deg": float(np.degrees(angle)), "upper_end": names[iu], "lower_end": names[il],
           "apex": None, "convex_side": None}
    if il - iu < 2:
        return out
    p0, p1 = c[iu], c[il]
    between = np.arange(iu + 1, il)
    # lateral offset from the chord at each vertebra's height, x - x_chord(y); the ends
    # are at different heights (the spine runs downward from T1), so the chord is a graph
    # x(y) and the farthest vertebra also has the largest perpendicular distance
    slope = (p1[0] - p0[0]) / (p1[1] - p0[1])
    dev = c[between, 0] - (p0[0] + (c[between, 1] - p0[1]) * slope)
    k = int(np.argmax(np.abs(dev)))
    out["apex"] = names[between[k]]
    out["convex_side"] = "right" if dev[k] < 0 else "left"
    return out
