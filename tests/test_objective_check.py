"""The numbers a stage file reports, recomputed here from what it stores by a few independent
lines (not by the code that wrote them): the Cobb angle and its end vertebrae from the bone
rotations and endplate directions, λ from the rule of docs/objective.md and the stored
configuration, the total force and W_contact from the skin points' stored areas, windows and pressures,
and L = (Ψ/Ψ0)² + λ·2k_c·W_contact; and the stored adjoint gradient against central
differences of full solves (`bc.gradcheck`).

Files: the coarse S1 chain of conftest (sim.h5 with the gradient, through the Python API) and
the coarse pipeline's CLI chain (sim.h5 at the hand design, opt.h5 of the adjoint optimiser).
"""
import math

import h5py
import numpy as np
import pytest
import yaml

# Round-off of a sum of n products of doubles: relative n·eps ≈ 3e3 · 2.2e-16 ≈ 7e-13, so the
# reported sums agree with the recomputed ones to 1e-11 whatever the summation order.
SUM_RTOL = 1e-11
# Angles: atan of a ratio of doubles is correct to a few ulp (1e-15 rad); in degrees 1e-12.
ANGLE_ATOL_DEG = 1e-12


def contact_from_stage(f, cfg):
    r"""(total force F in N, W_contact in J) from the stored skin points' areas, windows and
    pressures.

    The one place that knows how the contact is stored (docs/hdf5.md): per skin point k its
    area a_k (`/state/contact/area_m2`), and per half h its window w_kh and penalty pressure
    p_kh = −k_c ψ'(φ_kh) (`/state/contact/half_window`, `/state/contact/half_pressure_Pa`).
    F = Σ_k a_k Σ_h w_kh p_kh, which must also be Σ_k a_k P_k with the stored total
    P_k = `/state/contact/pressure_Pa`.

    W_contact = Σ_k k_c a_k Σ_h w_kh ψ(φ_kh), with the C² penalty of the contact energy
    (`penalty` in brace_cli/mechanics/energies/gap_contact.py, smoothing δ =
    `contact.smoothing_m`). Inverting p(φ) on each branch:

    * φ < −δ: ψ' = φ + δ/2, so p = −k_c (φ + δ/2) ≥ k_c δ/2 and
      ψ = ½ (φ + δ/2)² + δ²/24 = ½ (p/k_c)² + δ²/24;
    * −δ ≤ φ < 0: ψ' = −φ²/(2δ), so p = k_c φ²/(2δ) ≤ k_c δ/2, |φ| = √(2δ p/k_c) and
      ψ = −φ³/(6δ) = |φ|³/(6δ);
    * the branches meet at p = k_c δ/2 with ψ = δ²/6 on both (δ²/8 + δ²/24 = δ³/(6δ));
      δ = 0 leaves ψ = ½ (p/k_c)²; a point without contact has p = 0 and ψ = 0.

    Hence L_contact = 2 k_c W_contact = Σ a w (p² + k_c² δ²/12) over the quadratic branch, plus
    the ramp's share: ∫ p² dS up to the smoothing and the rims, as docs/objective.md says.
    """
    a = np.asarray(f["state/contact/area_m2"][()], float)
    w = np.asarray(f["state/contact/half_window"][()], float)
    p = np.asarray(f["state/contact/half_pressure_Pa"][()], float)
    total = np.asarray(f["state/contact/pressure_Pa"][()], float)
    assert w.shape == p.shape == (len(a), 2)
    np.testing.assert_allclose(total, np.sum(w * p, axis=1), rtol=1e-13, atol=0)
    np.testing.assert_allclose(f["state/contact/window"][()], w.sum(1), rtol=1e-13, atol=0)
    k_c = float(cfg["contact"]["k_contact_N_per_m3"])
    delta = float(cfg["contact"]["smoothing_m"])
    u = p / k_c  # −ψ'(φ), metres
    if delta > 0:
        quadratic = u >= delta / 2
        psi = np.where(quadratic, 0.5 * u ** 2 + delta ** 2 / 24,
                       np.sqrt(2 * delta * np.where(quadratic, 0.0, u)) ** 3 / (6 * delta))
    else:
        psi = 0.5 * u ** 2
    return float(np.sum(a * total)), float(np.sum(k_c * a[:, None] * w * psi))


def cobb_from_bones(rotations, endplate_sup, endplate_inf):
    """(Ψ in degrees, upper index, lower index): the largest |α_sup(i) − α_inf(j)| over i ≤ j,
    α the frontal-plane slope angle of the world endplate direction v = R d. An endplate is a
    line without orientation, so α = atan(v_y / v_x) (not atan2)."""
    def slope_angles(d):
        v = np.einsum("nij,nj->ni", rotations, d)
        return np.arctan(v[:, 1] / v[:, 0])

    a_sup, a_inf = slope_angles(endplate_sup), slope_angles(endplate_inf)
    best = (-1.0, None, None)
    for i in range(len(a_sup)):
        for j in range(i, len(a_inf)):
            if abs(a_sup[i] - a_inf[j]) > best[0]:
                best = (abs(a_sup[i] - a_inf[j]), i, j)
    return math.degrees(best[0]), best[1], best[2]


def lambda_rule(objective):
    """docs/objective.md: 75 % of the rest Cobb angle weighs as much as 250 N spread over 0.02 m²:
    (0.75)² = λ F²/A, λ = 0.75² A / F²; `lambda_per_Pa2_m2` sets it directly."""
    if objective["lambda_per_Pa2_m2"] is not None:
        return float(objective["lambda_per_Pa2_m2"])
    o = objective
    return o["reference_cobb_fraction"] ** 2 * o["reference_area_m2"] / o["reference_force_N"] ** 2


def recomputed(path):
    """What the file's /metrics should say, from its datasets and its configuration."""
    with h5py.File(path) as f:
        cfg = yaml.safe_load(f.attrs["config_yaml"])
        idx = f["spine/bone_index"][()]
        names = [n.decode() if isinstance(n, bytes) else str(n) for n in f["spine/names"][()]]
        sup, inf = f["spine/endplate_sup"][()], f["spine/endplate_inf"][()]
        rest = cobb_from_bones(f["bones/rest_rotation"][()][idx], sup, inf)
        out = {"cfg": cfg, "names": names, "rest": rest, "subject": yaml.safe_load(f["subject/yaml"][()])}
        if "state" in f:
            out["braced"] = cobb_from_bones(f["state/bones/rotation"][()][idx], sup, inf)
            out["force"], out["W_contact"] = contact_from_stage(f, cfg)
        out["metrics"] = dict(f["metrics"].attrs)
    return out


STAGE_FILES = {  # fixture, file
    "api-sim-gradient": ("coarse_s1", "sim.h5"),
    "cli-sim-hand-design": ("coarse_pipeline_cli", "sim.h5"),
    "cli-opt-adjoint": ("coarse_pipeline_cli", "opt.h5"),
}


@pytest.fixture(params=sorted(STAGE_FILES))
def stage_file(request):
    fixture, name = STAGE_FILES[request.param]
    return request.getfixturevalue(fixture) / name


def test_lambda_rule_gives_the_documented_value(coarse_s1):
    """The default configuration's λ is docs/objective.md's 0.5625 · 0.02 / 250² = 1.8e-7."""
    cfg = recomputed(coarse_s1 / "sim.h5")["cfg"]
    assert cfg["objective"]["lambda_per_Pa2_m2"] is None
    assert lambda_rule(cfg["objective"]) == pytest.approx(1.8e-7, rel=1e-15)


def test_rest_cobb_and_end_vertebrae(coarse_s1, stage_file):
    """The rest Cobb angle from the rest rotations is the file's, and the subject's curve.cobb_deg
    within the anatomy's construction tolerance (anatomy.spine.cobb_tolerance_deg); the mesh
    file's end vertebrae are those of the rest spine."""
    r = recomputed(stage_file)
    rest_deg, i, j = r["rest"]
    assert r["metrics"]["cobb_rest_deg"] == pytest.approx(rest_deg, abs=ANGLE_ATOL_DEG)
    tol = r["cfg"]["anatomy"]["spine"]["cobb_tolerance_deg"]
    assert abs(rest_deg - r["subject"]["curve"]["cobb_deg"]) <= tol
    m = recomputed(coarse_s1 / "mesh.h5")
    assert m["metrics"]["cobb_rest_deg"] == pytest.approx(m["rest"][0], abs=ANGLE_ATOL_DEG)
    assert (m["metrics"]["cobb_upper_end"], m["metrics"]["cobb_lower_end"]) == (m["names"][m["rest"][1]],
                                                                                m["names"][m["rest"][2]])
    assert m["rest"][1:] == (i, j)  # the same rest spine in every file of the chain


def test_braced_cobb_and_end_vertebrae(stage_file):
    r = recomputed(stage_file)
    psi, i, j = r["braced"]
    m = r["metrics"]
    assert m["cobb_deg"] == pytest.approx(psi, abs=ANGLE_ATOL_DEG)
    assert (m["cobb_upper_end"], m["cobb_lower_end"]) == (r["names"][i], r["names"][j])
    assert i < j
    assert abs(psi - r["rest"][0]) > 0.01  # the brace moved the spine: the two are told apart


def test_total_force_and_contact_energy(stage_file):
    """F = Σ w p and W_contact from the pressures (contact_from_stage) against /metrics. W_contact
    goes through the inverse of the penalty, a square root and powers: a few ulp per point,
    within SUM_RTOL summed."""
    r = recomputed(stage_file)
    m = r["metrics"]
    assert r["force"] > 0
    assert m["total_force_N"] == pytest.approx(r["force"], rel=SUM_RTOL)
    assert m["W_contact_J"] == pytest.approx(r["W_contact"], rel=SUM_RTOL)


def test_objective_value(stage_file):
    """L = (Ψ/Ψ0)² + λ·2k_c·W_contact with Ψ, Ψ0, λ, W_contact all recomputed. The contact part is
    a sizeable share of L here (so a wrong λ or k_c shows), and the two parts are each checked by
    the tests above. An adjoint optimisation's L is corrected for its state's residual (≤
    `optimizer.adjoint_tolerance_N`; docs/objective.md), so it differs from L of the stored state
    to first order in that residual (~4e-3 × residual/N relative)."""
    r = recomputed(stage_file)
    lam, k_c = lambda_rule(r["cfg"]["objective"]), r["cfg"]["contact"]["k_contact_N_per_m3"]
    cobb_part = (r["braced"][0] / r["rest"][0]) ** 2
    contact_part = lam * 2 * k_c * r["W_contact"]
    assert contact_part > 0.01 * cobb_part
    with h5py.File(stage_file) as f:
        corrected = "optimization" in f and f["optimization"].attrs["gradient"] == "adjoint"
    rel = 1e-2 * r["cfg"]["optimizer"]["adjoint_tolerance_N"] if corrected else SUM_RTOL
    assert r["metrics"]["objective"] == pytest.approx(cobb_part + contact_part, rel=rel)


def test_stored_gradient_against_central_differences(coarse_s1, coarse_s1_gradcheck):
    """/state/gradient of sim.h5 (the adjoint at its equilibrium) against `bc.gradcheck`'s central
    differences of full solves at the same design (brace.h5's initial design, which sim.h5 was
    solved at). Tolerance 1e-5 relative: the central differences' truncation at ε = 1e-5 is
    ε²|L'''|/6 ≈ 2e-11 |L'''|, ~1e-7 of |L'| (gradcheck's own adjoint-fd error, asserted ≤ 1e-4 in
    test_taylor.py, measures 3e-7); the stored gradient belongs to an equilibrium of residual
    /metrics@residual_N (~2e-6 N) instead of gradcheck's 1e-8 N, an error first order in that
    residual over the contact force (~1e2 N): ~1e-8."""
    chk = coarse_s1_gradcheck
    with h5py.File(coarse_s1 / "sim.h5") as f:
        g = f["state/gradient"][()]
        p = f["state/design"][()]
        residual = f["metrics"].attrs["residual_N"]
    assert np.array_equal(p, chk.p)
    assert residual <= 1e-3
    assert np.linalg.norm(g - chk.fd) <= 1e-5 * np.linalg.norm(chk.fd), (g, chk.fd)
    assert np.all(np.abs(chk.fd) > 0) and np.linalg.norm(chk.fd) > 1.0  # the check compares something
