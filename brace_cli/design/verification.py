"""Derivative checks by Taylor remainders (pyadjoint's `taylor_test` style), and the gradient check
of the reduced objective that `brace gradcheck` runs.

For a scalar f with directional derivative s = ∇f(x)·d, along steps h_k = h0 ratio^k::

    r0(h) = |f(x + h d) − f(x)|           = O(h)   (O(h²) if s = 0)
    r1(h) = |f(x + h d) − f(x) − h s|     = O(h²)  iff s is the derivative of f along d

and for a vector function g with Jacobian-vector product J d, with 2-norms,
r0(h) = ‖g(x + h d) − g(x)‖, r1(h) = ‖g(x + h d) − g(x) − h J d‖. The observed order between
consecutive steps is log(r(h_k) / r(h_{k+1})) / log(1 / ratio).

Round-off rule: a remainder is *resolved* if it exceeds ``rtol * scale``, ``scale`` the size of
the differenced quantities (default: the largest of |f(x)|, |f(x + h d)| over all steps and
h0 |s|; for vectors the same with norms). A rate is reported only between two resolved
remainders, otherwise it is NaN. With rtol = 1e-12 the remainders used are ≥ ~1e4 × machine
precision × scale, so round-off moves a rate by < 1e-3. Pass ``scale`` explicitly when the
differenced quantity is a sum of much larger cancelling parts (e.g. a gradient near equilibrium).
"""
from dataclasses import dataclass, field

import numpy as np


@dataclass
class TaylorResult:
    """Steps h, remainders r0 (plain) and r1 (first order), their observed orders (NaN where
    unresolved) and the resolution threshold `noise`."""
    h: np.ndarray
    plain: np.ndarray
    first: np.ndarray
    plain_rates: np.ndarray
    first_rates: np.ndarray
    noise: float

    def rate(self, last=3):
        """The median of the last `last` resolved first-order rates (None: all); NaN if none is."""
        ok = self.first_rates[np.isfinite(self.first_rates)]
        ok = ok if last is None else ok[-last:]
        return float(np.median(ok)) if ok.size else float("nan")

    @property
    def exact(self):
        """The first-order remainder is unresolved at every step while the plain one is resolved:
        the linearisation is exact to round-off along the direction (f linear along it)."""
        return bool(np.all(self.first <= self.noise) and np.count_nonzero(np.isfinite(self.plain_rates)) >= 2)


def convergence_rates(r, ratio, noise):
    """Observed orders log(r_k / r_{k+1}) / log(1 / ratio), NaN unless both remainders exceed noise."""
    r = np.asarray(r, dtype=float)
    ok = r > noise
    with np.errstate(divide="ignore", invalid="ignore"):
        rates = np.log(r[:-1] / r[1:]) / np.log(1.0 / ratio)
    rates[~(ok[:-1] & ok[1:])] = np.nan
    return rates


def _steps(h0, steps, ratio):
    if steps < 3:
        raise ValueError("need at least 3 steps for 2 rates")
    return h0 * ratio ** np.arange(steps)


def taylor_test(f, x, d, slope, h0=1e-2, steps=6, ratio=0.5, rtol=1e-12, scale=None, f0=None):
    """Taylor remainders of a scalar f at x along d, `slope` the claimed ∇f(x)·d.

    f(x) -> float on flat arrays; `f0`: f(x) if already known. Raises ValueError if f is not
    finite along the path."""
    x = np.asarray(x, dtype=float).ravel()
    d = np.asarray(d, dtype=float).ravel()
    h = _steps(h0, steps, ratio)
    f0 = float(f(x)) if f0 is None else float(f0)
    fh = np.array([float(f(x + hk * d)) for hk in h])
    if not (np.isfinite(f0) and np.all(np.isfinite(fh))):
        raise ValueError(f"f is not finite along the path (f0={f0}, f(x+hd)={fh}); lower h0")
    r0 = np.abs(fh - f0)
    r1 = np.abs(fh - f0 - h * slope)
    if scale is None:
        scale = max(abs(f0), np.max(np.abs(fh)), abs(h0 * slope))
    noise = rtol * scale
    return TaylorResult(h, r0, r1, convergence_rates(r0, ratio, noise), convergence_rates(r1, ratio, noise), noise)


def taylor_test_vector(g, x, d, jd, h0=1e-2, steps=6, ratio=0.5, rtol=1e-12, scale=None):
    """Taylor remainders ‖g(x+hd) − g(x)‖ and ‖g(x+hd) − g(x) − h J d‖ of a vector function g,
    `jd` the claimed Jacobian-vector product J(x) d."""
    x = np.asarray(x, dtype=float).ravel()
    d = np.asarray(d, dtype=float).ravel()
    h = _steps(h0, steps, ratio)
    g0 = np.asarray(g(x), dtype=float).ravel()
    jd = np.asarray(jd, dtype=float).ravel()
    gh = np.array([np.asarray(g(x + hk * d), dtype=float).ravel() for hk in h])
    if not (np.all(np.isfinite(g0)) and np.all(np.isfinite(gh))):
        raise ValueError("g is not finite along the path; lower h0")
    r0 = np.linalg.norm(gh - g0, axis=1)
    r1 = np.linalg.norm(gh - g0 - h[:, None] * jd, axis=1)
    if scale is None:
        scale = max(np.linalg.norm(g0), np.max(np.linalg.norm(gh, axis=1)), h0 * np.linalg.norm(jd))
    noise = rtol * scale
    return TaylorResult(h, r0, r1, convergence_rates(r0, ratio, noise), convergence_rates(r1, ratio, noise), noise)


@dataclass
class GradientCheck:
    """dL/dp by the adjoint at design p against the full equilibrium solves: central differences
    per component (`fd`, step `eps`; `error` = ‖adjoint − fd‖ / ‖fd‖), and Taylor tests of L(p)
    along named directions (`taylor`: name -> TaylorResult, `directions`: name -> d)."""
    p: np.ndarray
    L: float
    adjoint: np.ndarray
    fd: np.ndarray
    error: float
    taylor: dict = field(default_factory=dict)
    directions: dict = field(default_factory=dict)


def gradient_check(rf, p=None, eps=1e-5, h0=1e-3, steps=4, seed=0):
    """Check the adjoint gradient of the reduced objective `rf` (objective.ReducedObjective) at
    design p (default: the model's current one) against full equilibrium solves.

    Every perturbed solve starts from the base equilibrium (L(p) is a function of p alone; the
    start saves Newton iterations). The end vertebrae are those of the base equilibrium. Taylor
    tests along a random direction and the gradient direction (each scaled to a largest
    component of 1), steps h0·2^-k."""
    eq = rf.equilibrium
    state, _ = eq.solve(p)
    p = rf.model.system.parameters.copy()
    ends = rf.end_vertebrae(state)
    try:
        L0, adj = rf.gradient(state, ends)

        def L(q):
            s, _ = eq.solve(q, state=state)
            return rf.value(s, ends)

        fd = np.zeros_like(p)
        for k in range(len(p)):
            e = np.zeros_like(p)
            e[k] = eps
            fd[k] = (L(p + e) - L(p - e)) / (2 * eps)
        rng = np.random.default_rng(seed)
        directions = {"random": rng.standard_normal(len(p)), "gradient": adj.copy()}
        taylor = {}
        for name, d in directions.items():
            d /= max(np.max(np.abs(d)), 1e-300)
            taylor[name] = taylor_test(L, p, d, float(adj @ d), h0=h0, steps=steps, f0=L0)
    finally:
        rf.model.set_design(p)
    err = float(np.linalg.norm(adj - fd) / max(np.linalg.norm(fd), 1e-300))
    return GradientCheck(p, L0, adj, fd, err, taylor, directions)
