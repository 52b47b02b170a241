"""The clinical measures of an equilibrium (anatomy/spine_metrics.py, design/metrics.py): closed
forms on spines built by hand, the shipped subjects' rest profile, and Taylor tests of every
measure's gradient in the state (and of the contact sums in the design)."""
import numpy as np
import pytest
import yaml
from taylor import assert_taylor, taylor_rates

import brace_cli as bc
from brace_cli.anatomy.spine_metrics import axial_rotation, endplate_frames, lateral_axis, sagittal_angle
from brace_cli.anatomy.synthetic import anatomy_config, build_anatomy
from brace_cli.design.metrics import SPINE_MEASURES, SpineMeasures, contact_sum, identity, power
from brace_cli.geometry.rotations import axis_rotation
from brace_cli.mechanics.layout import FreeNodes, Layout, RigidBodies, State
from brace_cli.mechanics.quantities import Quantities

ROOT = __import__("pathlib").Path(__file__).resolve().parent.parent
SUBJECTS = ("S1", "S2", "S3", "S4", "S5")


def zyx(theta, psi, gamma):
    """R = Rz(θ) Ry(ψ) Rx(γ): the synthetic spine's construction (anatomy/spine.py)."""
    return axis_rotation(2, theta) @ axis_rotation(1, psi) @ axis_rotation(0, gamma)


def test_angles_of_one_vertebra_closed_form():
    rng = np.random.default_rng(3)
    for _ in range(50):
        th, ps, ga = rng.uniform(-0.6, 0.6, 3)
        R = zyx(th, ps, ga)
        g = sagittal_angle(R[:, 1], R[:, 2], np.array([0.0, 0.0, 1.0]))[0]
        p = axial_rotation(R[:, 0], *np.eye(3))[0]
        assert abs(g - ga) < 1e-12 and abs(p - ps) < 1e-12
    # the lateral-radiograph projection is not γ once the vertebra is tilted (what the metric avoids)
    R = zyx(0.3, 0.0, 0.3)
    beta = np.arctan2(-R[1, 2], R[2, 2])
    assert abs(np.tan(beta) - np.cos(0.3) * np.tan(0.3)) < 1e-12 and abs(beta - 0.3) > 1e-2


def test_endplate_frames_and_lateral_axis():
    a, n = endplate_frames(np.array([[1.0, 0.0, 0.0], [1.0, 0.2, 0.1]]))
    assert np.allclose(a[0], [0, 0, 1]) and np.allclose(n[0], [0, 1, 0])
    d = np.array([1.0, 0.2, 0.1]) / np.linalg.norm([1.0, 0.2, 0.1])
    assert abs(a[1] @ d) < 1e-15 and abs(n[1] @ d) < 1e-15 and abs(n[1] @ a[1]) < 1e-15
    assert np.allclose(np.cross(a[1], d), n[1]) and a[1][2] > 0.99
    assert np.allclose(lateral_axis(np.array([[1.0, 0, 0]]), np.array([[-1.0, 0, 0]])), [[1, 0, 0]])


@pytest.fixture(scope="module")
def s1_anatomy():
    sub = yaml.safe_load((ROOT / "subjects/S1.yaml").read_text())
    return build_anatomy(sub, anatomy_config())


def measures_of(anatomy, free_pelvis=False):
    fixed = np.asarray(anatomy.fixed, bool) & (not free_pelvis)
    layout = Layout([RigidBodies(~fixed), FreeNodes(np.zeros(0, bool))])
    Q = Quantities(layout)
    sm = SpineMeasures(Q, anatomy)
    Q.finalize()
    return sm, Q


def hand_state(anatomy, angles, shift):
    """The rest bones with vertebra i at R = Rz Ry Rx(angles[i]) and T1 moved by `shift` (m)."""
    t, R = anatomy.rest_translation.copy(), anatomy.rest_rotation.copy()
    for i, b in enumerate(anatomy.spine_bone_index):
        R[b] = zyx(*angles[i])
    t[anatomy.spine_bone_index[0], 0] = shift
    return State(np.zeros(0), t, R, np.zeros((0, 3)))


def test_hand_built_spines_give_the_metric_exactly(s1_anatomy):
    sm, Q = measures_of(s1_anatomy)
    assert sm.apex == "T8"  # the subject file's apex
    names = list(s1_anatomy.spine_names)
    rng = np.random.default_rng(0)
    ia = names.index("T8")
    for _ in range(10):
        ang = rng.uniform(-0.5, 0.5, (17, 3))
        shift = rng.uniform(-0.05, 0.05)
        m = sm.values(Q.values(hand_state(s1_anatomy, ang, shift)))
        assert abs(m["kyphosis"] - (ang[names.index("T4"), 2] - ang[names.index("T12"), 2])) < 1e-9
        assert abs(m["lordosis"] - (ang[names.index("L5"), 2] - ang[names.index("L1"), 2])) < 1e-9
        assert abs(m["apical_rotation"] - ang[ia, 1]) < 1e-9
        assert abs(m["trunk_shift"] - shift) < 1e-12  # S1 is the pelvis origin, at x = 0


def test_measures_are_relative_to_the_pelvis(s1_anatomy):
    """A rigid motion of the whole skeleton (pelvis included) changes no measure."""
    sm, Q = measures_of(s1_anatomy, free_pelvis=True)
    rng = np.random.default_rng(1)
    s = hand_state(s1_anatomy, rng.uniform(-0.4, 0.4, (17, 3)), 0.02)
    G = zyx(0.3, -0.5, 0.2)
    moved = State(s.q, s.t @ G.T + [0.1, -0.2, 0.3], G @ s.R, s.x)
    a, b = sm.values(Q.values(s)), sm.values(Q.values(moved))
    for name in SPINE_MEASURES:
        assert abs(a[name] - b[name]) < 1e-12, name


@pytest.mark.parametrize("sid", SUBJECTS)
def test_rest_profile_equals_the_subject_file(sid):
    sub = yaml.safe_load((ROOT / f"subjects/{sid}.yaml").read_text())
    an = build_anatomy(sub, anatomy_config())
    sm, Q = measures_of(an)
    m = sm.values(Q.values(State(np.zeros(0), an.rest_translation, an.rest_rotation, np.zeros((0, 3)))))
    assert abs(np.degrees(m["kyphosis"]) - sub["kyphosis_deg"]) < 0.5
    assert abs(np.degrees(m["lordosis"]) - sub["lordosis_deg"]) < 0.5
    assert sm.apex == sub["curve"]["apex"]
    # the apical rotation the anatomy builds: −σ k C at the apex (anatomy/spine.py tilt_profile)
    k = anatomy_config()["spine"]["axial_rotation_apex_deg_per_cobb_deg"]
    sigma = 1.0 if sub["curve"].get("convex_side", "right") == "right" else -1.0
    assert abs(np.degrees(m["apical_rotation"]) + sigma * k * sub["curve"]["cobb_deg"]) < 1e-9


# -- derivatives on the coarse S1 scene ----------------------------------------------------------

@pytest.fixture(scope="module")
def s1_equilibrium(coarse_s1):
    sim = bc.load(coarse_s1 / "sim.h5")
    model = bc.model_of(sim)
    st = sim.state
    state = State(st["brace/dofs"], st["bones/translation"], st["bones/rotation"], st["tissue/nodes"])
    return model, state


@pytest.mark.parametrize("name", SPINE_MEASURES)
def test_spine_measure_gradient_taylor(s1_equilibrium, name):
    model, state = s1_equilibrium
    sysm = model.system
    rng = np.random.default_rng(7)
    d = rng.standard_normal(sysm.layout.n)
    fr = model.Q.update(state)
    _, gY = model.spine.gradient(name, fr.Y)
    g = sysm.to_dofs(gY, fr)
    assert np.linalg.norm(g) > 0
    f = lambda h: model.spine.value(name, model.Q.values(sysm.apply(state, h[0] * d)))  # noqa: E731
    grad = lambda h: np.array([g @ d])  # noqa: E731
    assert_taylor(*taylor_rates(f, grad, np.zeros(1), np.ones(1), h0=1e-3))


@pytest.mark.parametrize("kind", ["force", "pnorm"])
def test_contact_sums_taylor_in_state_and_design(s1_equilibrium, kind):
    model, state = s1_equilibrium
    sysm, c = model.system, model.contact
    fn = identity if kind == "force" else power(8.0, 1e3)
    p0 = sysm.parameters.copy()

    def S_at(h_state, h_design, d, e):
        model.set_design(p0 + h_design * e)
        ev = sysm.evaluate(sysm.apply(state, h_state * d), gradient=True)
        return ev, contact_sum(c, ev.term_evals["contact"], fn)

    try:
        zero_p, zero_x = np.zeros(len(p0)), np.zeros(sysm.layout.n)
        ev, S0 = S_at(0.0, 0.0, zero_x, zero_p)
        assert S0 > 0
        if kind == "force":
            assert abs(S0 - c.total_force(ev.term_evals["contact"])) < 1e-10 * S0
        _, (idx, gq), dp = contact_sum(c, ev.term_evals["contact"], fn, gradient=True, design=True)
        gY = np.zeros_like(ev.gy)
        np.add.at(gY, idx, gq)
        g = sysm.to_dofs(gY, ev.frame)
        rng = np.random.default_rng(11)
        d = rng.standard_normal(sysm.layout.n) * 1e-3
        e = rng.standard_normal(len(p0)) * np.r_[np.full(len(p0) // 2, 0.02), np.full(len(p0) // 2, 0.005)]
        fs = lambda h: S_at(h[0], 0.0, d, zero_p)[1]  # noqa: E731
        assert_taylor(*taylor_rates(fs, lambda h: np.array([g @ d]), np.zeros(1), np.ones(1), h0=0.05, steps=8))
        fp = lambda h: S_at(0.0, h[0], zero_x, e)[1]  # noqa: E731
        assert_taylor(*taylor_rates(fp, lambda h: np.array([dp @ e]), np.zeros(1), np.ones(1), h0=0.05, steps=8))
    finally:
        model.set_design(p0)
