"""Uncertainty of a design: Latin-hypercube samples of the model-parameter scales θ, one braced
equilibrium per sample at the fixed design, and the first-order prediction from the adjoint
sensitivities (docs/uncertainty.md).

Each scale θ_i is sampled in its range [a_i, b_i] (`uq.ranges`), log-uniformly (ln θ uniform:
a factor of 2 up weighs as a factor of 2 down), or uniformly in [1 − w, 1 + w] when
`uq.relative_width` is w (the narrow ranges of the first-order check). The hypercube is
`scipy.stats.qmc.LatinHypercube(d, seed=seed)`. The scales multiply the scales the model is at
(1, or a calibration's).

Reproducibility: every sample's equilibrium starts from the same state (the design's stored
equilibrium), with a fresh factorisation and no cached evaluation, so its result depends only
on its θ, never on which process solved it or what it solved before; the results are ordered by
sample index. The same seed therefore gives the same arrays for any number of processes.

First-order prediction (θ independent): E[Q] ≈ Q(θ0) + Σ_i ∂Q/∂θ_i (E[θ_i] − θ0_i),
Var[Q] ≈ Σ_i (∂Q/∂θ_i)² Var[θ_i], with the moments of the sampling distribution.
"""
import math

import numpy as np
from scipy.stats import qmc

from brace_cli.design.parameters import PARAMETERS


def parameter_ranges(uq_cfg):
    """(names, ranges (P,2), distribution) of the configuration's `uq` section."""
    names = list(PARAMETERS)
    w = uq_cfg.get("relative_width")
    if w is not None:
        if not (0 < float(w) < 1):
            raise ValueError(f"uq.relative_width: expected 0 < w < 1, got {w!r}")
        return names, np.array([[1 - float(w), 1 + float(w)]] * len(names)), "uniform"
    ranges = uq_cfg["ranges"]
    out = []
    for n in names:
        lo, hi = (float(v) for v in ranges[n])
        if not (0 < lo <= 1 <= hi):
            raise ValueError(f"uq.ranges.{n}: expected 0 < low <= 1 <= high, got {ranges[n]!r}")
        out.append((lo, hi))
    return names, np.array(out, float), "log-uniform"


def latin_hypercube(n, ranges, seed, distribution):
    """(n, P) scale samples: a seeded Latin hypercube mapped to the ranges."""
    u = qmc.LatinHypercube(d=len(ranges), seed=seed).random(n)
    lo, hi = ranges[:, 0], ranges[:, 1]
    if distribution == "uniform":
        return lo + u * (hi - lo)
    return np.exp(np.log(lo) + u * (np.log(hi) - np.log(lo)))


def moments(ranges, distribution):
    """(E[θ], Var[θ]) (P,) of the sampling distribution."""
    lo, hi = ranges[:, 0], ranges[:, 1]
    if distribution == "uniform":
        return (lo + hi) / 2, (hi - lo) ** 2 / 12
    a, b = np.log(lo), np.log(hi)
    span = np.where(b > a, b - a, 1.0)
    mean = np.where(b > a, (hi - lo) / span, lo)
    second = np.where(b > a, (hi ** 2 - lo ** 2) / (2 * span), lo ** 2)
    return mean, np.maximum(second - mean ** 2, 0.0)


def first_order(nominal, gradient, ranges, distribution):
    """(mean, std) of Q predicted from Q(θ0 = 1) and dQ/dθ (module doc)."""
    mean_t, var_t = moments(ranges, distribution)
    g = np.asarray(gradient, float)
    return float(nominal + g @ (mean_t - 1.0)), float(math.sqrt(float(g ** 2 @ var_t)))


def summary(values):
    """(mean, std (ddof 1), 5 %, 95 % quantiles) of the converged samples' values."""
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    if len(v) == 0:
        return math.nan, math.nan, math.nan, math.nan
    return (float(v.mean()), float(v.std(ddof=1)) if len(v) > 1 else 0.0,
            float(np.quantile(v, 0.05)), float(np.quantile(v, 0.95)))
