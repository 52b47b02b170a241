"""Contact pressure on the brace: the skin points' pressures (where the contact is integrated)
mapped onto the vertices of the brace surface, for the figures and the exports (docs/contact.md).

Per half, a vertex's pressure is the kernel-weighted mean of the windowed pressures w p of that
half's skin points with w > 0, weighted by their areas,

    P_v = Σ_k K(d_vk) a_k (w p)_k / Σ_k K(d_vk) a_k,

with d the distance in the reference shell's unrolled coordinates (arc length ρ̄ θ and height
ȳ, ρ̄ the half's mean radius; the points are pulled back to the reference shell through the
inverse design map) and K the Wendland C² kernel of radius r, K = (1 − d/r)⁴ (1 + 4 d/r). A local
area-weighted mean: it smooths the field over r (the peak of P_v is below the points' peak;
/metrics reports the points' maximum) and Σ_v P_v A_v approximates the total force.
"""
import numpy as np
from scipy.spatial import cKDTree

from brace_cli.brace.design_map import inverse_design_map
from brace_cli.brace.geometry import LEFT, RIGHT
from brace_cli.brace.polar import polar_derivatives

__all__ = ["KERNEL_RADIUS_M", "vertex_pressure", "vertex_areas"]

#: Kernel radius r: about twice the spacing of the skin points (12 per skin triangle, ~1 cm).
KERNEL_RADIUS_M = 0.02


def vertex_pressure(surface, interpolation, p, vertices, vertex_half, halves, radius_m=KERNEL_RADIUS_M):
    """P_v (nv,) Pa (module doc) at the reference brace's `vertices` (nv,3) (`vertex_half` (nv,)
    0 left / 1 right) for the design p.

    halves: per half (left, right) (ell (n,3) the coordinates in the half's frame, w p (n,) the
    windowed pressure, a (n,) the areas) of its skin points with w > 0."""
    out = np.zeros(len(vertices))
    for b, hf in enumerate((LEFT, RIGHT)):
        ell, wp, a = halves[b]
        vi = np.flatnonzero(np.asarray(vertex_half) == hf)
        if len(ell) == 0 or len(vi) == 0:
            continue
        xb = inverse_design_map(ell, p, interpolation, surface.center_x, 0, False, surface.center_z).v
        tp = polar_derivatives(xb, surface.center_x, surface.center_z, 0)[0]
        tv = polar_derivatives(np.asarray(vertices, float)[vi], surface.center_x, surface.center_z, 0)[0]
        R = float(tv[:, 2].mean())
        D = cKDTree(np.c_[R * tv[:, 0], tv[:, 1]]).sparse_distance_matrix(
            cKDTree(np.c_[R * tp[:, 0], tp[:, 1]]), radius_m, output_type="ndarray")
        q = D["v"] / radius_m
        K = (1 - q) ** 4 * (1 + 4 * q) * a[D["j"]]
        num = np.bincount(D["i"], K * wp[D["j"]], minlength=len(vi))
        den = np.bincount(D["i"], K, minlength=len(vi))
        out[vi] = np.divide(num, den, out=np.zeros(len(vi)), where=den > 0)
    return out


def vertex_areas(vertices, faces):
    """A third of the area of every triangle at each vertex (nv,): Σ_v P_v A_v is the force of a
    pressure P_v per vertex."""
    V = np.asarray(vertices, float)
    F = np.asarray(faces, np.int64)
    A = 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    return np.bincount(F.ravel(), np.repeat(A / 3, 3), minlength=len(V))
