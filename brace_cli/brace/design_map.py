r"""Design interpolation along the height and the analytic inverse design map (docs/design.md 4.3, 4.4).

Interpolation
-------------
The design p = (s_1..s_K, e_1..e_K) gives a horizontal scale and eccentricity at K heights
ȳ_1 < … < ȳ_K; along the height

    s(ȳ) = Σ_k N_k(ȳ) s_k,   e(ȳ) = Σ_k N_k(ȳ) e_k,

with a cardinal basis N (N_k(ȳ_j) = δ_kj, Σ_k N_k = 1, so p0 = (1, …, 1, 0, …, 0) is the
identity). ``DesignInterpolation`` returns N and its ȳ-derivatives:

* ``linear``: the paper's piecewise-linear hat functions, constant outside [ȳ_1, ȳ_K]
  (equal to ``geometry.hat_functions``); N' jumps at every height.
* ``rounded`` (the pipeline's default): the linear form with its creases rounded. About each
  height ȳ_k, over [ȳ_k − δ_k, ȳ_k + δ_k], the two linear pieces that meet there (each extended;
  constant beyond the end heights) are blended with the C³ smoothstep S below,

      s(ȳ) = (1 − S(t)) ℓ_k−1(ȳ) + S(t) ℓ_k(ȳ),   t = (ȳ − ȳ_k + δ_k) / (2 δ_k),

  δ_k = ``blend`` × half the smaller adjacent spacing. Both pieces pass through (ȳ_k, s_k), so
  the curve interpolates exactly; it is the linear form outside the blends, C³ with a Lipschitz
  third derivative, and its slope at ȳ_k is the mean of the two slopes. It never overshoots at
  a local extremum of the data (there the blend lies below both pieces); elsewhere by at most
  ~1.5 % (blend ½) of the height difference between neighbours (docs/contact.md).
* ``smoothstep``: between consecutive heights a C³ smoothstep blend,

      s(ȳ) = s_k + (s_k+1 − s_k) S((ȳ − ȳ_k)/(ȳ_k+1 − ȳ_k)),   S(t) = t⁴(35 − 84t + 70t² − 20t³),

  constant outside [ȳ_1, ȳ_K]. S', S'', S''' vanish at t = 0 and 1 and S'''' is bounded, so
  the curve is C³ with a Lipschitz third derivative (what the contact energy's Hessian needs,
  docs/contact.md), passes through every (ȳ_k, s_k) and is flat there, and its weights
  (1 − S, S) are nonnegative: s(ȳ) lies between its values at the two neighbouring heights, so
  the shape never overshoots what the design asks (docs/contact.md).
* ``spline`` (degree 5): the B-spline of degree k with simple knots

      ȳ_1 − b_1, ȳ_1 − b_1/2, ȳ_1, ȳ_2, …, ȳ_K, ȳ_K + b_K/2, ȳ_K + b_K       (k = 5)

  (for an odd degree k, (k − 1)/2 extra knots on each side, spaced b/((k − 1)/2)), whose
  coefficients are one constant c_lo for every basis function reaching below ȳ_1 − b_1, one
  constant c_hi for every one reaching above ȳ_K + b_K, and free in between: K unknowns in
  all, fixed by interpolating at the K heights. The curve is therefore C^(k−1) everywhere,
  passes through (ȳ_k, s_k), and is exactly constant below ȳ_1 − b_1 and above ȳ_K + b_K
  (there it settles to the constant its spline continues to, close to s_1 and s_K). The blend
  widths are ``blend`` times the adjacent height spacing (b_1 = blend (ȳ_2 − ȳ_1)).
  Degree 5 (C⁴) is what the contact energy needs to be C² with a Lipschitz Hessian: its
  Hessian takes third ȳ-derivatives of s and e (docs/contact.md); degree 3 is kept
  selectable to show the failure.

Inverse design map
------------------
The design transform maps a reference point x̄ to d = (s(ȳ)(x̄ − c) + c + e(ȳ), ȳ, z̄). Its
inverse, for a point ℓ in a brace half's frame, is analytic:

    x̄ = c + A,   A(ℓ; p) = (ℓ_x − c − e(ℓ_y)) r(ℓ_y),   r = 1/s,   ȳ = ℓ_y,   z̄ = ℓ_z.

With D = ℓ_x − c and q = e r (ȳ-derivatives by Leibniz, r^(n) by the reciprocal rule):

    A_x = r,  A_y = D r' − q',  A_xy = r',  A_yy = D r'' − q'',  A_xyy = r'',  A_yyy = D r''' − q''',

all derivatives with two or more x's vanish. In p (∂r/∂s_k = −r² N_k, ∂q/∂s_k = e ∂r/∂s_k,
∂q/∂e_k = r N_k):

    ∂A^(n)/∂s_k = D ∂_ȳ^n(−r² N_k) − ∂_ȳ^n(−e r² N_k),    ∂A^(n)/∂e_k = −∂_ȳ^n(r N_k),
    ∂A_x^(n)/∂s_k = ∂_ȳ^n(−r² N_k),                        ∂A_x/∂e_k = 0.

``inverse_design_map`` returns x̄ as a ``Jet`` (ℓ-derivatives to third order and p-derivatives
of the value and of its first two ℓ-derivatives), which ``compose`` pulls fields through.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import BSpline

__all__ = ["INTERPOLATIONS", "DesignInterpolation", "Jet", "compose", "inverse_design_map", "pull_back",
           "smoothstep"]

INTERPOLATIONS = ("linear", "rounded", "smoothstep", "spline")


# ---------------------------------------------------------------------------------------------
# Basis along the height
# ---------------------------------------------------------------------------------------------


def smoothstep(t, order=2):
    """S(t) = t⁴(35 − 84t + 70t² − 20t³) on [0, 1], 0 below, 1 above (C³), with ``order`` (≤ 3)
    derivatives: S' = 140 t³(1−t)³, S'' = 420 t²(1−t)²(1−2t), S‴ = 840 t(1−t)(1 − 5t + 5t²).
    Returns a list [S, S', …]."""
    c = np.clip(np.asarray(t, float), 0.0, 1.0)
    u = 1 - c
    out = [c ** 4 * (35 - 84 * c + 70 * c ** 2 - 20 * c ** 3)]
    if order >= 1:
        out.append(140 * c ** 3 * u ** 3)
    if order >= 2:
        out.append(420 * c ** 2 * u ** 2 * (1 - 2 * c))
    if order >= 3:
        out.append(840 * c * u * (1 - 5 * c + 5 * c ** 2))
    return out


class DesignInterpolation:
    """Cardinal basis N(ȳ) (n, K) over the design heights, and its ȳ-derivatives.

    kind ``linear``, ``rounded``, ``smoothstep`` or ``spline``; ``degree`` (odd, ≥ 3) only for
    ``spline``; ``blend``: the blend widths of ``spline`` (tails) and ``rounded`` (module doc).
    """

    def __init__(self, heights, kind="spline", degree=5, blend=0.5):
        h = np.asarray(heights, float).ravel()
        if len(h) < 2 or np.any(np.diff(h) <= 0):
            raise ValueError(f"design heights must be at least 2 and strictly increasing, got {h}")
        if kind not in INTERPOLATIONS:
            raise ValueError(f"design interpolation must be one of {INTERPOLATIONS}, not {kind!r}")
        self.heights, self.kind, self.blend = h, kind, float(blend)
        self.degree = {"linear": 1, "smoothstep": 7}.get(kind, int(degree))
        if kind == "spline":
            if self.degree < 3 or self.degree % 2 == 0:
                raise ValueError(f"spline degree must be odd and >= 3, got {degree}")
            if not blend > 0:
                raise ValueError(f"blend must be > 0, got {blend}")
            self._spline = _cardinal_spline(h, self.degree, float(blend))

    @property
    def n_heights(self) -> int:
        return len(self.heights)

    def knots(self):
        """The knots in ȳ where a derivative of N jumps (order ``degree``; the heights for linear)."""
        if self.kind in ("linear", "smoothstep"):
            return self.heights.copy()
        if self.kind == "rounded":
            d = _round_widths(self.heights, self.blend)
            return np.unique(np.r_[self.heights - d, self.heights + d])
        t, k = self._spline.t, self._spline.k
        return np.unique(t[k:-k])

    def basis(self, y, order=0):
        """(order + 1, n, K): N and its first ``order`` ȳ-derivatives at y (n,)."""
        y = np.asarray(y, float).ravel()
        if self.kind == "linear":
            return _hat_basis(y, self.heights, order)
        if self.kind == "smoothstep":
            return _smoothstep_basis(y, self.heights, order)
        if self.kind == "rounded":
            return _rounded_basis(y, self.heights, order, self.blend)
        t, k = self._spline.t, self._spline.k
        y = np.clip(y, t[k], t[-k - 1])  # constant beyond: no polynomial extrapolation (round-off)
        return np.stack([self._spline(y, nu=m) for m in range(order + 1)])

    def round_widths(self):
        """The half-widths δ_k of the `rounded` form's blends (K,)."""
        return _round_widths(self.heights, self.blend)

    def values(self, y, p, order=0):
        """(s, e), each (order + 1, n): s(ȳ), e(ȳ) and their ȳ-derivatives for p (2K,)."""
        p = np.asarray(p, float)
        K = self.n_heights
        if p.shape != (2 * K,):
            raise ValueError(f"design vector must have shape ({2 * K},), got {p.shape}")
        if self.kind == "rounded":  # directly, without the (n, K) basis (each Newton iteration)
            return _rounded_values(np.asarray(y, float).ravel(), self.heights, p.reshape(2, K).T, order, self.blend)
        N = self.basis(y, order)
        return N @ p[:K], N @ p[K:]


def _hat_basis(y, h, order):
    """Hat functions (constant outside [h_1, h_K]) and their derivatives (0 beyond the first)."""
    K = len(h)
    out = np.zeros((order + 1, len(y), K))
    out[0] = np.stack([np.interp(y, h, np.eye(K)[k]) for k in range(K)], axis=-1)
    if order >= 1:
        j = np.clip(np.searchsorted(h, y, side="right") - 1, 0, K - 2)
        inside = (y >= h[0]) & (y <= h[-1])
        slope = np.where(inside, 1.0 / (h[j + 1] - h[j]), 0.0)
        rows = np.arange(len(y))
        out[1, rows, j] = -slope
        out[1, rows, j + 1] = slope
    return out


def _smoothstep_basis(y, h, order):
    """N_k = 1 − S(t) on [ȳ_k, ȳ_k+1] and S(t) on [ȳ_k−1, ȳ_k] (t the local coordinate), constant
    outside [ȳ_1, ȳ_K]; the ȳ-derivatives are S^(m)(t) / Δ^m."""
    K = len(h)
    out = np.zeros((order + 1, len(y), K))
    j = np.clip(np.searchsorted(h, y, side="right") - 1, 0, K - 2)
    dh = h[j + 1] - h[j]
    S = smoothstep((y - h[j]) / dh, order)
    rows = np.arange(len(y))
    for m in range(order + 1):
        v = S[m] / dh ** m
        out[m, rows, j] = (1.0 if m == 0 else 0.0) - v
        out[m, rows, j + 1] = v
    return out


def _round_widths(h, blend):
    """Half-widths δ_k of the rounding about each height: `blend` × half the smaller adjacent
    spacing (zones never overlap for blend ≤ 1)."""
    gaps = np.diff(h)
    lo, hi = np.r_[gaps[0], gaps], np.r_[gaps, gaps[-1]]
    return 0.5 * blend * np.minimum(lo, hi)


def _rounded_basis(y, h, order, blend):
    """The hat functions' piecewise-linear interpolant with its creases rounded: about each
    height ȳ_k, over [ȳ_k − δ_k, ȳ_k + δ_k], the blend (1 − S(t)) ℓ_k−1 + S(t) ℓ_k of the linear
    pieces on either side (each extended; constant beyond the end heights), t = (ȳ − ȳ_k + δ_k)/(2δ_k)."""
    K = len(h)
    y = np.asarray(y, float)
    n = len(y)
    # linear pieces ℓ_j (j = −1 .. K−1; −1 and K−1 the constant ends) as cardinal rows (K,) + slope rows
    def piece(j):
        val, slope = np.zeros((n, K)), np.zeros((n, K))
        if j < 0 or j >= K - 1:
            val[:, 0 if j < 0 else K - 1] = 1.0
            return val, slope
        t = (y - h[j]) / (h[j + 1] - h[j])
        val[:, j], val[:, j + 1] = 1 - t, t
        slope[:, j], slope[:, j + 1] = -1 / (h[j + 1] - h[j]), 1 / (h[j + 1] - h[j])
        return val, slope
    j = np.clip(np.searchsorted(h, y, side="right") - 1, -1, K - 1)   # the interval of each y (−1: below)
    out = np.zeros((order + 1, n, K))
    pieces = {jj: piece(jj) for jj in range(-1, K)}
    for jj in range(-1, K):
        m = j == jj
        out[0, m] = pieces[jj][0][m]
        if order >= 1:
            out[1, m] = pieces[jj][1][m]
    d = _round_widths(h, blend)
    for k in range(K):
        m = np.flatnonzero(np.abs(y - h[k]) < d[k])
        if len(m) == 0:
            continue
        t = (y[m] - h[k] + d[k]) / (2 * d[k])
        S = smoothstep(t, order)
        (a0, a1), (b0, b1) = [(v[m], s[m]) for v, s in (pieces[k - 1], pieces[k])]
        c = 1 / (2 * d[k])
        for q in range(order + 1):  # Leibniz: ℓ'' = 0, so only the S^(q) and S^(q−1) terms
            v = S[q][:, None] * c ** q * (b0 - a0) + (1.0 if q == 0 else 0.0) * a0
            if q >= 1:
                v = v + q * S[q - 1][:, None] * c ** (q - 1) * (b1 - a1) + (a1 if q == 1 else 0.0)
            out[q, m] = v
    return out


def _rounded_values(y, h, V, order, blend):
    """(s, e) jets (order + 1, n) of the rounded form for the values V (K, 2) at the heights:
    `_rounded_basis` @ V without forming the basis."""
    K = len(h)
    j = np.clip(np.searchsorted(h, y, side="right") - 1, -1, K - 1)     # interval (−1: below)

    def piece(jj, yy):
        """Value (n,2) and slope (n,2) of the linear pieces jj (constant beyond the ends) at yy."""
        lo, hi = np.clip(jj, 0, K - 1), np.clip(jj + 1, 0, K - 1)
        inside = (jj >= 0) & (jj < K - 1)
        dh = np.where(inside, h[hi] - h[lo], 1.0)
        slope = np.where(inside[:, None], (V[hi] - V[lo]) / dh[:, None], 0.0)
        base = np.where((jj < 0)[:, None], V[0], V[lo])
        return base + slope * np.where(inside, yy - h[lo], 0.0)[:, None], slope
    v, m = piece(j, y)
    out = np.zeros((order + 1, len(y), 2))
    out[0] = v
    if order >= 1:
        out[1] = m
    d = _round_widths(h, blend)
    k = np.clip(np.searchsorted(h, y), 0, K - 1)  # the nearest height is k or k − 1
    k = np.where((k > 0) & (np.abs(y - h[np.maximum(k - 1, 0)]) < np.abs(y - h[k])), k - 1, k)
    z = np.flatnonzero(np.abs(y - h[k]) < d[k])
    if len(z):
        kz, yz = k[z], y[z]
        (a0, a1), (b0, b1) = piece(kz - 1, yz), piece(kz, yz)
        c = 1 / (2 * d[kz])
        S = smoothstep((yz - h[kz] + d[kz]) * c, order)
        for q in range(order + 1):
            w = S[q][:, None] * (c ** q)[:, None] * (b0 - a0) + (a0 if q == 0 else 0.0)
            if q >= 1:
                w = w + q * S[q - 1][:, None] * (c ** (q - 1))[:, None] * (b1 - a1) + (a1 if q == 1 else 0.0)
            out[q, z] = w
    return out[..., 0], out[..., 1]


def _cardinal_spline(h, k, blend):
    """BSpline with K columns: the cardinal basis of the module doc (degree k, constant tails)."""
    K, m = len(h), (k - 1) // 2
    b_lo, b_hi = blend * (h[1] - h[0]), blend * (h[-1] - h[-2])
    lo = h[0] - b_lo * np.arange(m, 0, -1) / m
    hi = h[-1] + b_hi * np.arange(1, m + 1) / m
    tau = np.concatenate([lo, h, hi])  # M + 1 = K + k − 1 knots of the transition
    # k + 1 more uniform knots on either side so that every basis function is complete
    t = np.concatenate([tau[0] - b_lo / m * np.arange(k + 1, 0, -1), tau, tau[-1] + b_hi / m * np.arange(1, k + 2)])
    n = len(t) - k - 1
    # group: basis i has support [t_i, t_{i+k+1}]; below tau[0] (index k + 1 in t) -> c_lo
    first_free, last_free = k + 1, len(tau) - 1  # supports inside [tau_0, tau_M]
    C = np.zeros((n, K))
    C[:first_free, 0] = 1.0
    C[last_free + 1:, K - 1] = 1.0
    C[first_free:last_free + 1, 1:K - 1] = np.eye(K - 2) if K > 2 else np.zeros((last_free + 1 - first_free, 0))
    grouped = BSpline(t, C, k, extrapolate=True)
    A = grouped(h)  # (K, K) collocation
    return BSpline(t, C @ np.linalg.inv(A), k, extrapolate=True)


# ---------------------------------------------------------------------------------------------
# Jets: values with their derivatives, and the chain rule
# ---------------------------------------------------------------------------------------------


@dataclass
class Jet:
    """c-component function of ℓ (3,) and p (P,) at n points, with derivatives.

    v (n,c); d1 (n,c,3); d2 (n,c,3,3); d3 (n,c,3,3,3) [ℓ-derivatives];
    p (n,c,P); pd1 (n,c,P,3); pd2 (n,c,P,3,3) [∂/∂p of v, d1, d2]. Unneeded parts are None.
    """

    v: np.ndarray
    d1: np.ndarray | None = None
    d2: np.ndarray | None = None
    d3: np.ndarray | None = None
    p: np.ndarray | None = None
    pd1: np.ndarray | None = None
    pd2: np.ndarray | None = None
    p_components: tuple = (0,)  # of an inverse design map: the components that depend on p (0; 0 and 2)

    def take(self, idx):
        """The jet at points idx (rows)."""
        return Jet(*(None if a is None else a[idx] for a in
                     (self.v, self.d1, self.d2, self.d3, self.p, self.pd1, self.pd2)), p_components=self.p_components)


def compose(f, inner):
    r"""Jet of f ∘ u, for f: R^m -> R^c given by its derivatives and u = ``inner`` (m components).

    ``f`` = (f0 (n,c), f1 (n,c,m), f2 (n,c,m,m), f3 (n,c,m,m,m)) (f does not depend on p;
    trailing entries may be None when the inner jet stops earlier). Chain rule (sums over
    α, β, γ ∈ 1..m; i, j, k ℓ-indices; P a design index):

        d1_i   = f_α u^α_i
        d2_ij  = f_αβ u^α_i u^β_j + f_α u^α_ij
        d3_ijk = f_αβγ u^α_i u^β_j u^γ_k + f_αβ (u^α_ij u^β_k + u^α_ik u^β_j + u^α_jk u^β_i) + f_α u^α_ijk
        p      = f_α u^α_P
        pd1_i  = f_αβ u^α_P u^β_i + f_α u^α_Pi
        pd2_ij = f_αβγ u^α_P u^β_i u^γ_j + f_αβ (u^α_Pi u^β_j + u^α_i u^β_Pj + u^α_P u^β_ij) + f_α u^α_Pij
    """
    f0, f1, f2, f3 = (tuple(f) + (None,) * 4)[:4]
    u = inner
    es = np.einsum  # two operands at a time: no path search (it costs more than the sums here)
    d1 = d2 = d3 = p = pd1 = pd2 = None
    if u.d1 is not None:
        d1 = es("nca,nai->nci", f1, u.d1)
    if u.d2 is not None or u.pd1 is not None:
        f2u = es("ncab,nbj->ncaj", f2, u.d1)  # f_αβ u^β_j
    if u.d2 is not None:
        d2 = es("ncaj,nai->ncij", f2u, u.d1) + es("nca,naij->ncij", f1, u.d2)
    if u.d3 is not None:
        t = es("ncbk,nbij->ncijk", f2u, u.d2)  # f_αβ u^α_ij u^β_k
        f3u = es("ncabg,ngk->ncabk", f3, u.d1)
        f3uu = es("ncabk,nbj->ncajk", f3u, u.d1)
        d3 = (es("ncajk,nai->ncijk", f3uu, u.d1) + t + t.transpose(0, 1, 2, 4, 3)
              + t.transpose(0, 1, 4, 3, 2) + es("nca,naijk->ncijk", f1, u.d3))
    if u.p is not None:
        p = es("nca,nap->ncp", f1, u.p)
    if u.pd1 is not None:
        pd1 = es("ncbi,nbp->ncpi", f2u, u.p) + es("nca,napi->ncpi", f1, u.pd1)
    if u.pd2 is not None:
        t = es("ncbj,nbpi->ncpij", f2u, u.pd1)  # f_αβ u^α_Pi u^β_j
        f3up = es("ncajk,nap->ncpjk", f3uu, u.p)
        pd2 = (f3up + t + t.transpose(0, 1, 2, 4, 3) + es("ncab,nap,nbij->ncpij", f2, u.p, u.d2)
               + es("nca,napij->ncpij", f1, u.pd2))
    return Jet(f0, d1, d2, d3, p, pd1, pd2)


# ---------------------------------------------------------------------------------------------
# Inverse design map
# ---------------------------------------------------------------------------------------------


_BINOM = np.array([[1, 0, 0, 0], [1, 1, 0, 0], [1, 2, 1, 0], [1, 3, 3, 1]], float)


def _leibniz(a, b):
    """ȳ-jets (o+1, n, …): ∂^m(ab) = Σ_j C(m, j) a^(j) b^(m−j), broadcasting trailing axes."""
    return np.stack([sum(_BINOM[m, j] * a[j] * b[m - j] for j in range(m + 1)) for m in range(len(a))])


def _reciprocal(s):
    """ȳ-jet of r = 1/s from the jet of s (up to the third derivative)."""
    r0 = 1.0 / s[0]
    out = [r0]
    if len(s) > 1:
        out.append(-s[1] * r0 ** 2)
    if len(s) > 2:
        out.append(-s[2] * r0 ** 2 + 2 * s[1] ** 2 * r0 ** 3)
    if len(s) > 3:
        out.append(-s[3] * r0 ** 2 + 6 * s[1] * s[2] * r0 ** 3 - 6 * s[1] ** 3 * r0 ** 4)
    return np.stack(out)


def n_axes(p, K):
    """The design's axes: 1 for p = (s, e) per height ([x], the paper's), 2 for (s, e, t, f) ([x, z])."""
    n = len(np.asarray(p).ravel())
    if n not in (2 * K, 4 * K):
        raise ValueError(f"design vector must have {2 * K} ([x]) or {4 * K} ([x, z]) values, got {n}")
    return n // (2 * K)


def inverse_design_map(ell, p, interp, center_x, order=3, design=True, center_z=None):
    """Reference point x̄(ℓ; p) (module doc) as a 3-component ``Jet``.

    ell (n,3) points in a half's frame; p (2K,) = (s, e) or (4K,) = (s, e, t, f) (axes [x, z]:
    also the anterior–posterior scale t and eccentricity f about `center_z`); interp a
    ``DesignInterpolation``; order (0..3) of the ℓ-derivatives; design: also the p-parts (p, pd1,
    pd2 up to order − 1 ℓ-derivatives). Raises ValueError where a scale is ≤ 0.
    """
    ell = np.asarray(ell, float).reshape(-1, 3)
    n, K = len(ell), interp.n_heights
    p = np.asarray(p, float)
    o = int(order)
    N = interp.basis(ell[:, 1], o)  # (o+1, n, K)
    axes = [(0, center_x)] + ([(2, center_z)] if n_axes(p, K) == 2 else [])
    v = ell.copy()
    jet = Jet(v)
    if o >= 1:
        d1 = np.zeros((n, 3, 3))
        d1[:, 1, 1] = d1[:, 2, 2] = 1.0
        jet.d1 = d1
    if o >= 2:
        jet.d2 = np.zeros((n, 3, 3, 3))
    if o >= 3:
        jet.d3 = np.zeros((n, 3, 3, 3, 3))
    parts = []
    for j, (a, c) in enumerate(axes):
        if c is None:
            raise ValueError("an [x, z] design needs the brace's centre z")
        s, e = N @ p[2 * j * K:(2 * j + 1) * K], N @ p[(2 * j + 1) * K:(2 * j + 2) * K]
        if np.any(s[0] <= 0):
            raise ValueError("the design scale s(ȳ) must be positive")
        r = _reciprocal(s)
        D = ell[:, a] - c
        A = D * r - _leibniz(e, r)  # A and its pure ȳ-derivatives; A_a and its ȳ-derivatives are r
        v[:, a] = c + A[0]
        _fill_axis(jet, a, r, A, o)
        parts.append((a, 2 * j * K, r, e, D))
    if design:
        _design_parts(jet, N, parts, o, len(p))
    jet.p_components = tuple(a for a, _ in axes)
    return jet


def _fill_axis(jet, a, r, A, o):
    """The ℓ-derivatives of component a of x̄ (it depends on ℓ_a and ℓ_y = ȳ only)."""
    if o >= 1:
        jet.d1[:, a, a], jet.d1[:, a, 1] = r[0], A[1]
    if o >= 2:
        jet.d2[:, a, a, 1] = jet.d2[:, a, 1, a] = r[1]
        jet.d2[:, a, 1, 1] = A[2]
    if o >= 3:
        for idx in ((a, 1, 1), (1, a, 1), (1, 1, a)):
            jet.d3[(slice(None), a) + idx] = r[2]
        jet.d3[:, a, 1, 1, 1] = A[3]


def _design_parts(jet, N, parts, o, P):
    """The p-parts of the inverse-map jet: ∂/∂p of x̄ and of its first o − 1 ℓ-derivatives;
    `parts` per axis (component a, first column of its (scale, eccentricity) block, r, e, D)."""
    n, K = N.shape[1], N.shape[2]
    m = max(o - 1, 0)  # ȳ-derivative order needed beyond the value
    Nm = N[: m + 1]
    jet.p = np.zeros((n, 3, P))
    if o >= 2:
        jet.pd1 = np.zeros((n, 3, P, 3))
    if o >= 3:
        jet.pd2 = np.zeros((n, 3, P, 3, 3))
    for a, col, r, e, D in parts:
        r2 = _leibniz(r[: m + 1], r[: m + 1])
        dr_ds = -_leibniz(r2[..., None], Nm)  # ∂_ȳ^j (∂r/∂s_k)  (m+1, n, K)
        dq_ds = _leibniz(e[: m + 1, :, None], dr_ds)
        dq_de = _leibniz(r[: m + 1, :, None], Nm)
        dA = np.concatenate([D[None, :, None] * dr_ds - dq_ds, -dq_de], axis=2)  # (m+1, n, 2K)
        dAx = np.concatenate([dr_ds, np.zeros_like(dr_ds)], axis=2)
        cols = slice(col, col + 2 * K)
        jet.p[:, a, cols] = dA[0]
        if o >= 2:
            jet.pd1[:, a, cols, a], jet.pd1[:, a, cols, 1] = dAx[0], dA[1]
        if o >= 3:
            jet.pd2[:, a, cols, a, 1] = jet.pd2[:, a, cols, 1, a] = dAx[1]
            jet.pd2[:, a, cols, 1, 1] = dA[2]


def pull_back(F, xbar):
    r"""Jet in (ℓ, p) of a scalar field F(x̄) of the reference point, x̄ = x̄(ℓ; p) (``xbar``).

    F = [F0 (n,), F1 (n,3), F2 (n,3,3), F3 (n,3,3,3)] (x̄-derivatives, as far as xbar's order
    needs). ``compose`` with the structure of the inverse map used: only x̄_0 = c + A depends on
    p and is nonlinear in ℓ (J = ∂x̄/∂ℓ; A_p, A_pi, A_pij its p-parts; A_ij, A_ijk its higher
    ℓ-derivatives):

        p      = F_0 A_p
        pd1_i  = (F2 J)_0i A_p + F_0 A_pi
        pd2_ij = (Jᵀ F3_0 J)_ij A_p + (F2 J)_0j A_pi + (F2 J)_0i A_pj + F_00 A_p A_ij + F_0 A_pij

    (F3_0 = F3[0]); the ℓ-parts are those of ``compose``. Returns a 1-component ``Jet``.
    """
    F = list(F) + [None] * (4 - len(F))
    lj = compose([None if a is None else a[:, None] for a in F],
                 Jet(xbar.v, xbar.d1, xbar.d2, xbar.d3))
    out = Jet(F[0][:, None], lj.d1, lj.d2, lj.d3)
    if xbar.p is None:
        return out
    if xbar.p_components != (0,):  # an [x, z] design: the general chain rule
        pj = compose([None if a is None else a[:, None] for a in F], xbar)
        out.p, out.pd1, out.pd2 = pj.p, pj.pd1, pj.pd2
        return out
    Ap = xbar.p[:, 0]  # (n,P)
    out.p = (F[1][:, 0, None] * Ap)[:, None]
    if xbar.pd1 is not None:
        F2J = np.einsum("nab,nbi->nai", F[2], xbar.d1)[:, 0]  # (F2 J)_0i  (n,3)
        Api = xbar.pd1[:, 0]  # (n,P,3)
        out.pd1 = (Ap[:, :, None] * F2J[:, None, :] + F[1][:, 0, None, None] * Api)[:, None]
    if xbar.pd2 is not None:
        J = xbar.d1
        JF3J = np.einsum("nbi,nbj->nij", J, np.einsum("nbg,ngj->nbj", F[3][:, 0], J))
        Aij, Apij = xbar.d2[:, 0], xbar.pd2[:, 0]
        t = Api[:, :, :, None] * F2J[:, None, None, :]  # A_pi (F2 J)_0j
        out.pd2 = ((Ap[:, :, None, None] * (JF3J + F[2][:, 0, 0, None, None] * Aij)[:, None])
                   + t + t.transpose(0, 1, 3, 2) + F[1][:, 0, None, None, None] * Apij)[:, None]
    return out
