"""Flexibility scenes vs in-vitro data (docs/design.md 4.2, 8): fast, no tissue mesh.

The published ranges are in tests/literature.py (with the citations), not taken from the
module under test.
"""
import copy
from pathlib import Path

import numpy as np
import pytest
from literature import THORACIC, WILKE_MOMENT_NM, WILKE_ROM_DEG, rib_cage_band

from brace_cli.anatomy.subject import load_subject
from brace_cli.io.config import load_pipeline, merge_checked
from brace_cli.validation import flexibility as fx

ROOT = Path(__file__).resolve().parent.parent
AXES = ("lateral_bending", "flexion_extension", "axial_rotation")
UPPER, LOWER = THORACIC[:6], THORACIC[6:]  # T1-T2..T6-T7, T7-T8..T11-T12

# Where the model deviates from Wilke et al. 2017 (measured on S1 with the default joints).
WILKE_DEVIATIONS = {
    ("flexion_extension", "T1-T2"): "T1-T2 has the 7.0° of every thoracic segment; Wilke: 14°",
    ("axial_rotation", "T1-T10"): "9.50° at every thoracic segment (one stiffness for all); Wilke: 10-12°",
    ("axial_rotation", "T10-T12"): "9.50° at every thoracic segment (one stiffness for all); Wilke: 7-8°",
}


def wilke_cases():
    for key in WILKE_ROM_DEG:
        marks = [pytest.mark.xfail(strict=True, reason=WILKE_DEVIATIONS[key])] if key in WILKE_DEVIATIONS else []
        yield pytest.param(*key, marks=marks, id="-".join(key))


def _cfg(joints=None):
    cfg = load_pipeline(ROOT / "pipelines" / "flexibility.yaml")
    return merge_checked(cfg, {"anatomy": {"joints": joints}}, "ISOTROPIC_JOINTS") if joints else cfg


@pytest.fixture(scope="module")
def subject():
    return load_subject(ROOT / "subjects" / "S1.yaml")


@pytest.fixture(scope="module")
def defaults(subject):
    """Spine-alone single segments and specimens of the spine and rib-cage scenes, default joints."""
    cfg = _cfg(None)
    spine = fx.build_scene(*subject, cfg, "spine")
    seg = fx.segment_table(spine, AXES, moment_Nm=WILKE_MOMENT_NM)
    spec = {sc: {ax: fx.specimen_rom(fx.build_scene(*subject, cfg, sc) if sc != "spine" else spine, ax,
                                     moment_Nm=WILKE_MOMENT_NM)
                 for ax in AXES} for sc in ("spine", "ribcage")}
    return seg, spec, spine


def outside(rom_by_segment, segments, lo, hi):
    return {n: round(rom_by_segment[n], 3) for n in segments if not lo <= rom_by_segment[n] <= hi}


def test_single_joint_reproduces_given_stiffness(subject):
    """M = k theta: one segment, one axis, ROM = 2 M / k (docs/design.md 8)."""
    trunk = fx.build_scene(*subject, _cfg(None), "spine")
    j = fx._joint_index(trunk, "T8", "T9")
    for ax, i in fx.AXES.items():
        r = fx.motion_segment_rom(trunk, "T8", "T9", ax, moment_Nm=1.0)
        expected = np.degrees(2.0 / trunk.joint_k_rotation[j, i])
        assert r["rom_deg"] == pytest.approx(expected, rel=2e-3)
        assert r["rom_deg"] > 0


@pytest.mark.parametrize("axis,region", list(wilke_cases()))
def test_spine_alone_segments_in_vitro_ranges(defaults, axis, region):
    """Every single thoracic segment (spine alone, ±7.5 N·m about its own axis) inside the range
    Wilke et al. 2017 report for its region; the range already spans the segments' means, so no
    margin is added."""
    seg, _, _ = defaults
    segments, (lo, hi) = WILKE_ROM_DEG[(axis, region)]
    assert not outside(seg[axis], segments, lo, hi), (axis, region, (lo, hi))


def test_specimen_matches_segments_without_rib_cage(defaults):
    """A T1-L1 spine-alone specimen under a pure moment about a world axis: every joint carries
    the same moment M e, of which its own axis f sees M (f·e); the joints are diagonal in their
    frames, so each segment's ROM about its axis is the single-segment ROM times f·e (linear
    theory). What is left is the geometric nonlinearity of rotations of θ ≈ 0.1 rad (half the
    ROM), of relative size θ²/2 ≈ 5e-3: the tolerance. (Measured: within 1.2e-3.)"""
    seg, spec, spine = defaults
    for ax in AXES:
        e = np.eye(3)[fx.AXES[ax]]
        for n in seg[ax]:
            j = fx._joint_index(spine, *n.split("-"))
            projection = spine.joint_frame[j, fx.AXES[ax]] @ e
            assert 0.9 < projection <= 1.0  # the joint axes are within ~25° of the world axes
            assert spec["spine"][ax][n] == pytest.approx(seg[ax][n] * projection, rel=5e-3), (ax, n)
        # the projection matters: the plain single-segment ROM is off by more than the tolerance
        assert any(abs(spec["spine"][ax][n] / seg[ax][n] - 1) > 2e-2 for n in seg[ax]), ax


def _ratio(spec, ax, segments):
    return sum(spec["ribcage"][ax][n] for n in segments) / sum(spec["spine"][ax][n] for n in segments)


@pytest.mark.parametrize("ax", AXES)
def test_rib_cage_stiffens_thoracic_spine(defaults, ax):
    """ROM with the rib cage (ribs and sternum) below the spine alone's in every group, and the
    upper half (T1-T7) stabilised more than the lower (Liebsch et al. 2017; Mannen et al. 2018)."""
    _, spec, _ = defaults
    g0, g1 = fx.group_rom(spec["spine"][ax]), fx.group_rom(spec["ribcage"][ax])
    for g in g0:
        assert g1[g] < g0[g], (ax, g)
    assert _ratio(spec, ax, UPPER) < _ratio(spec, ax, LOWER), ax


@pytest.mark.parametrize("ax", AXES)
def test_rib_cage_ratio_in_the_literature_band(defaults, ax):
    """ROM(rib cage) / ROM(spine alone) of the whole thoracic spine, T1 against T12 (both studies
    measured T1-T12 specimens; the model's specimen is potted at L1, whose T12-L1 segment the rib
    cage does not reach), between the two studies' ratios (tests/literature.py; the band between
    them is the spread of the data, no margin added)."""
    _, spec, _ = defaults
    lo, hi = rib_cage_band(ax)
    ratio = spec["ribcage"][ax]["thoracic"] / spec["spine"][ax]["thoracic"]
    assert lo <= ratio <= hi, (ax, ratio, (lo, hi))
    # T1 against T12 is about the sum of the eleven thoracic segments' rotations about their own
    # axes (which are within ~25 deg of the loaded one, and couple: measured within 3.3 %)
    for sc in ("spine", "ribcage"):
        seg_sum = sum(spec[sc][ax][n] for n in THORACIC)
        assert spec[sc][ax]["thoracic"] == pytest.approx(seg_sum, rel=0.05), (sc, ax)


def test_current_defaults_spine_alone_in_vitro(subject):
    """The default pipeline's joints: two segments, one per region, in Wilke's ranges (lateral
    bending and flexion/extension; axial rotation is the known deviation above)."""
    # adult joints (the specimens' age): the default pipeline without the subject's age factor
    trunk = fx.build_scene(*subject, load_pipeline(None, {"anatomy.joints.scale_with_age": False}), "spine")
    table = fx.segment_table(trunk, ("lateral_bending", "flexion_extension"), segments=[("T3", "T4"), ("T9", "T10")],
                             moment_Nm=WILKE_MOMENT_NM)
    for (ax, region), (segments, (lo, hi)) in WILKE_ROM_DEG.items():
        if ax in table and region != "T1-T2":
            assert not outside(table[ax], [n for n in segments if n in table[ax]], lo, hi), (ax, region)


@pytest.mark.parametrize("ax", AXES)
def test_rib_cage_group_ratios_calibrated(defaults, ax):
    """The calibrated costal joints (docs/calibration.md): the intact rib cage lowers the mean
    segmental ROM of T1-T7 and of T7-T12 to 0.6-0.75 of the spine alone's in every plane
    (Liebsch et al. 2017: 0.70 LB, 0.66 FE, 0.51 AR; Mannen et al. 2018: 0.61, 0.61, 0.63)."""
    _, spec, _ = defaults
    g0, g1 = fx.group_rom(spec["spine"][ax]), fx.group_rom(spec["ribcage"][ax])
    for g in g0:
        assert 0.6 <= g1[g] / g0[g] <= 0.75, (ax, g, g1[g] / g0[g])


def test_pushed_rib_loads_the_spine(subject):
    """A lateral push on the lateral point of rib 8 (with counter-forces on T4 and L1) lowers the
    Cobb angle through the rib cage (the rib does not swing on its head)."""
    cfg = _cfg(None)
    rc = fx.build_scene(*subject, cfg, "ribcage")
    r = fx.lateral_stiffness(rc, fx.rib_push_loads(force_N=50.0), move_origin={"rib8_R": "lateral"})
    assert r["cobb_change_deg"] < -1.0, r["cobb_change_deg"]


def test_costovertebral_joint_is_compliant_about_the_rib_neck_only(subject):
    """A pure moment on one rib held only by its costovertebral joint (its vertebra fixed) turns
    it by M / k about the rib-neck axis (frame row 2, from the tubercle to the head) and about a
    normal axis, k_neck < k_normal (docs/calibration.md)."""
    trunk = fx.build_scene(*subject, _cfg(None), "costovertebral")
    rib = trunk.bone_index("rib6_L")
    j = int(np.flatnonzero((np.asarray(trunk.joint_bone_b) == rib)
                           & (np.array(trunk.joint_kind) == "costovertebral"))[0])
    t = copy.copy(trunk)
    for name in ("joint_bone_a", "joint_bone_b", "joint_anchor", "joint_frame", "joint_k_translation",
                 "joint_k_rotation"):
        setattr(t, name, np.asarray(getattr(trunk, name))[[j]])
    t.joint_kind, t.scene_cfg = ["costovertebral"], trunk.scene_cfg
    k, F = t.joint_k_rotation[0], t.joint_frame[0]
    assert k[2] < k[0] and k[2] < k[1]
    assert np.allclose(F @ F.T, np.eye(3), atol=1e-12) and np.linalg.det(F) == pytest.approx(1.0)
    free = np.zeros(t.n_bones, bool)
    free[rib] = True
    for axis in (0, 2):
        M = 0.02
        _, st, _ = fx.solve_scene(t, free, [{"bone": "rib6_L", "moment_Nm": list(M * F[axis])}])
        R = st.R[rib] @ t.rest_rotation[rib].T
        angle = np.arccos(np.clip(0.5 * (np.trace(R) - 1.0), -1.0, 1.0))
        assert angle == pytest.approx(M / k[axis], rel=0.02), (axis, angle, M / k[axis])
