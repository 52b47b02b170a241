"""The terms of the objective L = Σ_t w_t ℓ_t(m_t): each a smooth function of one measure m_t of
the equilibrium (design/metrics.py, design/objective.py) with its derivative, configured by
`objective.terms` (docs/objective.md, "Objective terms").

Measures (internal units): `cobb` Ψ (rad, end vertebrae fixed within an evaluation), `contact`
W_contact (J), `apical_rotation`, `kyphosis`, `lordosis` (rad), `pressure_norm` P_q (Pa),
`force` (N). A term is (name, measure, fn) with fn(m) -> (ℓ, dℓ/dm), the weight included.

    cobb             w (Ψ/Ψ0)²                                  (the paper's L_Cobb)
    contact          w λ 2 k_c W_contact                        (the paper's λ L_contact)
    apical_rotation  w ((ψ − t ψ_rest)/ψ_ref)²,  ψ_ref = max(|ψ_rest|, 1°)
    kyphosis         w (e₊/b)²,  e = |K − K_rest| − b  (zero inside the band |K − K_rest| ≤ b)
    lordosis         the same with L1–L5
    peak_pressure    w ((P_q − P_lim)₊/P_lim)²

(·)₊ = max(·, 0): the penalties are C¹ with a Lipschitz derivative (zero value and slope at the
band's edge). The paper's L is `cobb` + `contact` with weight 1 (the default); a term of
weight 0 is not evaluated at all.

`augmented_lagrangian` is the smooth form of an inequality c(m) ≤ 0 for the ε-constraint
problems of the Pareto stage (stages/pareto.py).
"""
import math
from dataclasses import dataclass
from typing import Callable

#: the configurable terms, in the order of pipelines/default.yaml
TERMS = ("cobb", "contact", "apical_rotation", "kyphosis", "lordosis", "peak_pressure")
#: the measure each configurable term reads
MEASURE = {"cobb": "cobb", "contact": "contact", "apical_rotation": "apical_rotation", "kyphosis": "kyphosis",
           "lordosis": "lordosis", "peak_pressure": "pressure_norm"}


@dataclass
class Term:
    name: str
    measure: str
    fn: Callable  # m -> (value, d value / d m), the weight included


def squared(w, centre, ref):
    """w ((m − centre)/ref)²."""
    return lambda m: (w * ((m - centre) / ref) ** 2, 2 * w * (m - centre) / ref ** 2)


def band(w, centre, half_width):
    """w (e₊/b)², e = |m − centre| − b: zero inside the band, quadratic outside."""
    def fn(m):
        d = m - centre
        e = abs(d) - half_width
        if e <= 0:
            return 0.0, 0.0
        return w * (e / half_width) ** 2, 2 * w * e / half_width ** 2 * math.copysign(1.0, d)
    return fn


def above(w, limit):
    """w ((m − limit)₊/limit)²."""
    def fn(m):
        e = m - limit
        if e <= 0:
            return 0.0, 0.0
        return w * (e / limit) ** 2, 2 * w * e / limit ** 2
    return fn


def linear(w):
    return lambda m: (w * m, w)


def augmented_lagrangian(c, rho, mu):
    """The augmented-Lagrangian term of c(m) ≤ 0 (c returns (c, dc/dm)):
    (1/2ρ)((μ + ρ c)₊² − μ²), derivative (μ + ρ c)₊ c'. Multiplier update: μ ← (μ + ρ c)₊."""
    def fn(m):
        cv, dc = c(m)
        s = max(0.0, mu + rho * cv)
        return (s * s - mu * mu) / (2 * rho), s * dc
    return fn


def configured_terms(cfg_terms, psi0, contact_weight, rest):
    """The terms of `objective.terms` with weight > 0. psi0: the rest Cobb angle (rad);
    contact_weight: λ 2 k_c; rest: the rest spine measures (rad) of design/metrics.py."""
    out = []
    for name in TERMS:
        c = cfg_terms[name]
        w = float(c["weight"])
        if w == 0.0:
            continue
        if name == "cobb":
            fn = (lambda w: lambda m: (w * (m / psi0) ** 2, w * (2 * m / psi0 ** 2)))(w)
        elif name == "contact":
            fn = linear(w * contact_weight)
        elif name == "apical_rotation":
            r = rest["apical_rotation"]
            fn = squared(w, float(c["target_fraction"]) * r, max(abs(r), math.radians(1.0)))
        elif name in ("kyphosis", "lordosis"):
            fn = band(w, rest[name], math.radians(float(c["band_deg"])))
        else:
            fn = above(w, 1e3 * float(c["limit_kPa"]))
        out.append(Term(name, MEASURE[name], fn))
    return out
