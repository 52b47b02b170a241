"""The brace as a mapped body of the engine: its 7 DoFs and the points it carries, X(q; p).

q = (tx, ty, tz, θx, θy, θz, α): a rigid motion of the whole brace (6) and the hinge opening α
between its two halves. Two kinds of carried quantities, per half X = G(θ, α) r + δ (h + t)
(G the half's rotation, brace/geometry._half_rotations; h the hinge point):

* design points: reference points moved by the design transform d(p)
  (brace/geometry.design_transform), r = d − h, δ = 1 (the strap ends);
* frame quantities, which bypass the design transform (they do not depend on p): per half the
  moved hinge point o = h + t (r = 0, δ = 1) and the half's axes u_i = G e_i (r = e_i, δ = 0, a
  direction). The contact is written in them (brace/surface.py: ℓ = h + U(x − o)).

`BraceMap` implements the engine's `PointMap` protocol (mechanics/layout.py), `BraceFrame` its
`MapFrame`.
"""
import numpy as np

from brace_cli.brace.geometry import LEFT, RIGHT, _half_rotations, design_transform

#: The brace's DoFs: 6 rigid (translation, rotation) and the hinge.
N_DOFS = 7
#: Frame quantities per half, in this order: o, u_1, u_2, u_3.
N_FRAME = 4


class BraceMap:
    """Brace points X(q; p): the design points (design transform of reference points, then the
    brace pose) followed by the frame quantities of the left and the right half (o, u_1, u_2,
    u_3 each; `frame_index` (2, 4) their point indices)."""
    n_dofs = N_DOFS

    def __init__(self, ref_points, half, heights, center_x, hinge_point, p, interpolation=None, center_z=None):
        """`interpolation`: the design's `design_map.DesignInterpolation` (None: the paper's hat
        functions); `center_z`: the axis of an [x, z] design's anterior–posterior scale."""
        self.center_z = center_z
        self.ref = np.asarray(ref_points, float).reshape(-1, 3)
        self.heights, self.center_x = np.asarray(heights, float), float(center_x)
        self.interpolation = interpolation
        self.hinge = np.asarray(hinge_point, float)
        nd = len(self.ref)
        self.n_design_points = nd
        self.frame_index = nd + np.arange(2 * N_FRAME).reshape(2, N_FRAME)
        self.half = np.concatenate([np.asarray(half, int), np.repeat([LEFT, RIGHT], N_FRAME)])
        self.half_index = [np.flatnonzero(self.half == h) for h in (LEFT, RIGHT)]
        self.delta = np.ones(nd + 2 * N_FRAME)  # 1: a point (moves with t), 0: a direction
        self.delta[self.frame_index[:, 1:].ravel()] = 0.0
        self.r_frame = np.tile(np.vstack([np.zeros(3), np.eye(3)]), (2, 1))  # o: 0, u_i: e_i
        self.n_points = nd + 2 * N_FRAME
        self.set_parameters(p)

    @property
    def parameters(self):
        return self.p

    def set_parameters(self, p):
        """Move the map to design p (the frame quantities do not depend on it)."""
        self.p = np.asarray(p, float).copy()
        d, dd = design_transform(self.ref, self.p, self.heights, self.center_x, self.interpolation, self.center_z)
        self.r = np.vstack([d - self.hinge, self.r_frame])
        self.dd_dp = np.concatenate([dd, np.zeros((2 * N_FRAME, 3, dd.shape[2]))])
        self.r_half = [self.r[idx] for idx in self.half_index]  # gathered once per design

    def frame(self, q):
        return BraceFrame(self, q)


class BraceFrame:
    """The brace map at one q: X of every point, and its derivatives as reductions.

    Per half X = G(θ, α) r + δ (h + t) (module doc), so ∂X/∂t = δ I, ∂X/∂v = (∂_v G) r and
    ∂²X/∂v∂w = (∂_vw G) r for v, w ∈ (θx, θy, θz, α). Sums over points such as
    Σ_b g_b·∂X_b/∂q or Σ_b g_b·∂²X_b/∂q² then need only M = Σ_b g_b r_bᵀ per half (a 3×3
    matrix), instead of 3×7×7 arrays per point.
    """

    def __init__(self, bmap, q):
        self.map, self.q = bmap, np.asarray(q, float)
        X = np.empty_like(bmap.r)
        self.halves = []
        for idx, r, sigma in zip(bmap.half_index, bmap.r_half, (-1.0, 1.0)):  # LEFT (σ = −1), RIGHT (σ = +1)
            G0, G1, G2 = _half_rotations(self.q[3:6], self.q[6], sigma)
            X[idx] = r @ G0.T
            self.halves.append((idx, G0, G1, G2))
        self.X = X + bmap.delta[:, None] * (bmap.hinge + self.q[:3])
        self._half_of = bmap.half

    def _per_half(self, i):
        """For point indices i: [(positions in i, G0, G1, G2)] per half."""
        h = self._half_of[i]
        return [(np.flatnonzero(h == hf), G0, G1, G2) for hf, (_, G0, G1, G2) in zip((0, 1), self.halves)]

    def jacobian(self, i):
        """∂X/∂q (m,3,7) of the points i."""
        i = np.asarray(i)
        J = np.zeros((len(i), 3, N_DOFS))
        J[:, [0, 1, 2], [0, 1, 2]] = self.map.delta[i, None]
        r = self.map.r[i]
        for m, G0, G1, G2 in self._per_half(i):  # J[n, :, 3 + k] = (∂_k G) r_n: one product
            J[m, :, 3:] = (r[m] @ G1.transpose(2, 1, 0).reshape(3, 12)).reshape(-1, 3, 4)
        return J

    def _moments(self, g):
        """M = Σ_b g_b r_bᵀ per half, for point-space vectors g (n_points,3)."""
        return [(g[idx].T @ r, G0, G1, G2) for (idx, G0, G1, G2), r in zip(self.halves, self.map.r_half)]

    def grad(self, g):
        """Σ_b (∂X_b/∂q)ᵀ g_b (7,)."""
        out = np.zeros(N_DOFS)
        out[:3] = self.map.delta @ g
        for M, G0, G1, G2 in self._moments(g):
            out[3:] += np.einsum("kij,ij->k", G1, M)
        return out

    def geometric(self, g):
        """Σ_b g_b·∂²X_b/∂q² (7,7) (translations enter linearly)."""
        out = np.zeros((N_DOFS, N_DOFS))
        for M, G0, G1, G2 in self._moments(g):
            out[3:, 3:] += np.einsum("klij,ij->kl", G2, M)
        return out

    def apply(self, v):
        """(∂X/∂q) v (n_points,3) for a brace-DoF direction v (7,)."""
        out = np.empty_like(self.X)
        for (idx, G0, G1, G2), r in zip(self.halves, self.map.r_half):
            out[idx] = r @ np.einsum("k,kij->ij", v[3:], G1).T
        return out + self.map.delta[:, None] * v[:3]

    def parameter_grad(self, g):
        """Σ_b g_b·∂X_b/∂p (P,): ∂X/∂p = G dd/dp."""
        dd = self.map.dd_dp
        return sum(np.einsum("nj,njp->p", g[idx] @ G0, dd[idx]) for idx, G0, G1, G2 in self.halves)

    def parameter_jacobian(self):
        """∂X/∂p (n_points,3,P) = G dd/dp."""
        dd = self.map.dd_dp
        out = np.empty(dd.shape)
        for idx, G0, G1, G2 in self.halves:
            out[idx] = np.einsum("ij,njp->nip", G0, dd[idx])
        return out

    def parameter_mixed_matrix(self, g):
        """Σ_b (∂²X_b/∂q∂p)ᵀ g_b (7,P): row 3+k is Σ_b g_b·(∂_k G) dd_b/dp (translations: 0)."""
        dd = self.map.dd_dp
        out = np.zeros((N_DOFS, dd.shape[2]))
        for idx, G0, G1, G2 in self.halves:
            out[3:] += np.einsum("kij,ni,njp->kp", G1, g[idx], dd[idx])
        return out

    def parameter_mixed(self, g, v):
        """Σ_b g_b·(∂²X_b/∂q∂p v) (P,) for v (7,): ∂²X/∂v_k∂p = (∂_k G) dd/dp."""
        dd = self.map.dd_dp
        return sum(np.einsum("nj,njp->p", g[idx] @ np.einsum("k,kij->ij", v[3:], G1), dd[idx])
                   for idx, G0, G1, G2 in self.halves)
