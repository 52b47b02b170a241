"""The objective terms of `objective.terms` (design/objective_terms.py): their formulas against
finite differences, and each new term alone through `bc.gradcheck` (adjoint vs central
differences of full solves, ≤ 1e-4, Taylor rate 2) on the coarse S1."""
import math

import numpy as np
import pytest

import brace_cli as bc
from brace_cli.design.objective_terms import above, augmented_lagrangian, band, squared

ALONE = {"objective.terms.cobb.weight": 0.0, "objective.terms.contact.weight": 0.0}
TERMS = {
    "apical_rotation": {"objective.terms.apical_rotation.weight": 1.0},
    "kyphosis": {"objective.terms.kyphosis.weight": 1.0, "objective.terms.kyphosis.band_deg": 0.2},
    "lordosis": {"objective.terms.lordosis.weight": 1.0, "objective.terms.lordosis.band_deg": 0.2},
    "peak_pressure": {"objective.terms.peak_pressure.weight": 1.0, "objective.terms.peak_pressure.limit_kPa": 3.0},
}


@pytest.mark.parametrize("fn, points", [
    (squared(2.0, 0.1, 0.3), [-1.0, 0.0, 0.1, 0.7]),
    (band(1.5, 0.5, 0.1), [0.0, 0.39, 0.45, 0.61, 1.0]),
    (above(3.0, 2.0), [1.0, 2.1, 5.0]),
    (augmented_lagrangian(lambda m: (m / 2.0 - 1.0, 0.5), 10.0, 0.3), [1.0, 1.9, 2.5]),
])
def test_term_slopes_are_their_derivatives(fn, points):
    for m in points:
        h = 1e-6
        fd = (fn(m + h)[0] - fn(m - h)[0]) / (2 * h)
        assert abs(fn(m)[1] - fd) <= 1e-6 * max(1.0, abs(fd)), (m, fn(m), fd)


def test_penalties_vanish_inside_band_and_below_limit():
    assert band(1.0, 0.5, 0.1)(0.55) == (0.0, 0.0) and band(1.0, 0.5, 0.1)(0.4) == (0.0, 0.0)
    assert above(1.0, 2.0)(2.0) == (0.0, 0.0)
    v, s = band(1.0, 0.5, 0.1)(0.7)
    assert math.isclose(v, 1.0) and math.isclose(s, 20.0)
    # the augmented Lagrangian of a satisfied constraint with μ = 0 is exactly zero
    assert augmented_lagrangian(lambda m: (m - 1.0, 1.0), 5.0, 0.0)(0.5) == (0.0, 0.0)


def test_default_objective_is_the_papers(coarse_s1):
    sim = bc.load(coarse_s1 / "sim.h5")
    m = sim.metrics
    lam = 0.75 ** 2 * 0.02 / 250.0 ** 2
    L = (m["cobb_deg"] / m["cobb_rest_deg"]) ** 2 + lam * 2 * 1e7 * m["W_contact_J"]
    assert abs(m["objective"] - L) < 1e-12 * L


@pytest.mark.parametrize("name", sorted(TERMS))
def test_term_alone_passes_gradcheck(coarse_s1, name):
    # h0 1e-4: on the coarse mesh the random direction's remainder reaches its h² regime below
    # h ≈ 5e-5 (a contact point entering its penalty ramp near the design: L'' large locally)
    check = bc.gradcheck(coarse_s1 / "sim.h5", eps=1e-5, h0=1e-4, steps=5, overrides=ALONE | TERMS[name])
    assert np.linalg.norm(check.adjoint) > 1e-3 * max(abs(check.L), 1e-12), "term inactive at this design"
    assert check.error <= 1e-4, (name, check.error, check.adjoint, check.fd)
    for t in check.taylor.values():
        assert t.exact or abs(t.rate() - 2.0) <= 0.25, (name, t.first_rates)
