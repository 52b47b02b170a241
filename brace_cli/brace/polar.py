"""Polar coordinates about the brace axis and fast evaluation of a uniform tensor-product spline:
the parametrisation of the brace's reference shell (brace/surface.py).
"""
from __future__ import annotations

from math import comb, factorial

import numpy as np

__all__ = ["UniformTensorSpline", "polar_derivatives"]


def polar_derivatives(xbar, c, z0, order=3):
    r"""(θ, ȳ, ρ) of reference points about the axis (c, z0), with derivatives in x̄.

    Returns [f0 (n,3), f1 (n,3,3), f2 (n,3,3,3), f3 (n,3,3,3,3)][:order + 1] (component first,
    then the x̄ indices). With a = x̄ − c, b = z̄ − z0 (the ȳ component is the identity):

        θ_a = −b/ρ²,  θ_b = a/ρ²,  θ_aa = −θ_bb = 2ab/ρ⁴,  θ_ab = (b² − a²)/ρ⁴,
        θ_aaa = −θ_abb = 2b(b² − 3a²)/ρ⁶,  θ_aab = −θ_bbb = 2a(a² − 3b²)/ρ⁶;
        ρ_a = a/ρ,  ρ_b = b/ρ,  ρ_aa = b²/ρ³,  ρ_ab = −ab/ρ³,  ρ_bb = a²/ρ³,
        ρ_aaa = −3ab²/ρ⁵,  ρ_aab = b(2a² − b²)/ρ⁵,  ρ_abb = a(2b² − a²)/ρ⁵,  ρ_bbb = −3a²b/ρ⁵.
    """
    X = np.asarray(xbar, float)
    a, b = X[:, 0] - c, X[:, 2] - z0
    n = len(X)
    r2 = a * a + b * b
    rho = np.sqrt(r2)
    out = [np.stack([np.arctan2(a, -b), X[:, 1], rho], axis=1)]
    A, B = 0, 2  # x̄ indices of a and b
    if order >= 1:
        f1 = np.zeros((n, 3, 3))
        f1[:, 0, A], f1[:, 0, B] = -b / r2, a / r2
        f1[:, 1, 1] = 1.0
        f1[:, 2, A], f1[:, 2, B] = a / rho, b / rho
        out.append(f1)
    if order >= 2:
        f2 = np.zeros((n, 3, 3, 3))
        r4, r3 = r2 * r2, r2 * rho
        _sym2(f2[:, 0], 2 * a * b / r4, (b * b - a * a) / r4, -2 * a * b / r4)
        _sym2(f2[:, 2], b * b / r3, -a * b / r3, a * a / r3)
        out.append(f2)
    if order >= 3:
        f3 = np.zeros((n, 3, 3, 3, 3))
        r6, r5 = r2 ** 3, r2 * r2 * rho
        t1, t2 = 2 * b * (b * b - 3 * a * a) / r6, 2 * a * (a * a - 3 * b * b) / r6
        _sym3(f3[:, 0], t1, t2, -t1, -t2)
        _sym3(f3[:, 2], -3 * a * b * b / r5, b * (2 * a * a - b * b) / r5, a * (2 * b * b - a * a) / r5,
              -3 * a * a * b / r5)
        out.append(f3)
    return out


def _sym2(f, aa, ab, bb):
    """Fill the (a, b) = x̄ (0, 2) entries of symmetric second derivatives f (n,3,3)."""
    f[:, 0, 0], f[:, 0, 2], f[:, 2, 0], f[:, 2, 2] = aa, ab, ab, bb


def _sym3(f, aaa, aab, abb, bbb):
    """Fill the (a, b) = x̄ (0, 2) entries of symmetric third derivatives f (n,3,3,3)."""
    f[:, 0, 0, 0], f[:, 2, 2, 2] = aaa, bbb
    for i in ((0, 0, 2), (0, 2, 0), (2, 0, 0)):
        f[(slice(None),) + i] = aab
    for i in ((0, 2, 2), (2, 0, 2), (2, 2, 0)):
        f[(slice(None),) + i] = abb


# ---------------------------------------------------------------------------------------------
# Fast evaluation of a uniform tensor-product spline
# ---------------------------------------------------------------------------------------------


class UniformTensorSpline:
    """Fast evaluation of a 2-D ``NdBSpline`` with uniform knots, all partial derivatives at once.

    On a span of uniform knots (spacing h, local coordinate u ∈ [0, 1)) the k + 1 nonzero
    B-splines are fixed polynomials, B_a(u) = Σ_m M[m, a] u^m, with exact rational M (the
    truncated-power form of the uniform B-spline); the value is Σ_ab B_a(u_θ) c[i_θ + a, i_y + b] B_b(u_y) and a
    derivative of order m in one variable uses the m-th derivative of the monomials over h^m.
    Points beyond the knots continue the end spans' polynomials (as ``NdBSpline`` extrapolates).
    Equal to ``NdBSpline.__call__(xi, nu=…)`` to round-off (tests/test_surface.py); one gather
    and a few small products instead of one de Boor pass per derivative.
    """

    def __init__(self, spline):
        (tt, ty), (kt, ky) = spline.t, spline.k
        if kt != ky:
            raise ValueError("UniformTensorSpline needs the same degree in both variables")
        k = int(kt)
        self.k, self.c = k, np.asarray(spline.c, float)
        self.h = [tt[1] - tt[0], ty[1] - ty[0]]
        for t, h in zip((tt, ty), self.h):
            if not np.allclose(np.diff(t), h, rtol=1e-9, atol=0):
                raise ValueError("UniformTensorSpline needs uniform knots")
        self.t0 = [tt[k], ty[k]]
        self.spans = [len(tt) - 2 * k - 1, len(ty) - 2 * k - 1]
        # B(x) = Σ_j (−1)^j C(k+1, j) (x − j)_+^k / k! on knots 0..k+1; piece a is B(u + k − a),
        # expanded exactly in integers: M[m, a] = Σ_{j ≤ k−a} (−1)^j C(k+1, j) C(k, m) (k−a−j)^(k−m) / k!
        M = np.array([[sum((-1) ** j * comb(k + 1, j) * comb(k, m) * (k - a - j) ** (k - m) for j in range(k - a + 1))
                       for a in range(k + 1)] for m in range(k + 1)], float) / factorial(k)
        self.M = [M]
        for _ in range(3):  # derivative of Σ_m M[m] u^m: row m-1 gets m M[m]
            D = np.zeros_like(M)
            D[:-1] = self.M[-1][1:] * np.arange(1, k + 1)[:, None]
            self.M.append(D)

    def _basis(self, x, dim, order):
        i = np.clip(np.floor((x - self.t0[dim]) / self.h[dim]).astype(np.int64), 0, self.spans[dim] - 1)
        u = (x - self.t0[dim]) / self.h[dim] - i
        U = np.cumprod(np.concatenate([np.ones((len(u), 1)), np.repeat(u[:, None], self.k, 1)], 1), axis=1)
        return i, [U @ self.M[m] / self.h[dim] ** m for m in range(order + 1)]

    def derivatives(self, theta, y, order=3):
        """{(i, j): ∂^(i+j)/∂θ^i ∂ȳ^j (n,)} for i + j ≤ order."""
        it, Bt = self._basis(np.asarray(theta, float), 0, order)
        iy, By = self._basis(np.asarray(y, float), 1, order)
        a = np.arange(self.k + 1)
        patch = self.c[(it[:, None] + a)[:, :, None], (iy[:, None] + a)[:, None, :]]  # (n, k+1, k+1)
        Q = [np.einsum("nab,nb->na", patch, b) for b in By]
        return {(i, m - i): np.einsum("na,na->n", Bt[i], Q[m - i]) for m in range(order + 1) for i in range(m + 1)}
