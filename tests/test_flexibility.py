"""Flexibility scenes vs in-vitro data (docs/design.md 4.2, 8): fast, no tissue mesh.

The published ranges are in tests/literature.py (with the citations), not taken from the
module under test.
"""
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
    return merge_checked(cfg, {"anatomy": {"joints": joints}}, "RECOMMENDED_JOINTS") if joints else cfg


@pytest.fixture(scope="module")
def subject():
    return load_subject(ROOT / "subjects" / "S1.yaml")


@pytest.fixture(scope="module")
def recommended(subject):
    """Spine-alone single segments and specimens of every scene, recommended joints."""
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
def test_spine_alone_segments_in_vitro_ranges(recommended, axis, region):
    """Every single thoracic segment (spine alone, ±7.5 N·m about its own axis) inside the range
    Wilke et al. 2017 report for its region; the range already spans the segments' means, so no
    margin is added."""
    seg, _, _ = recommended
    segments, (lo, hi) = WILKE_ROM_DEG[(axis, region)]
    assert not outside(seg[axis], segments, lo, hi), (axis, region, (lo, hi))


def test_specimen_matches_segments_without_rib_cage(recommended):
    """A T1-L1 spine-alone specimen under a pure moment about a world axis: every joint carries
    the same moment M e, of which its own axis f sees M (f·e); the joints are diagonal in their
    frames, so each segment's ROM about its axis is the single-segment ROM times f·e (linear
    theory). What is left is the geometric nonlinearity of rotations of θ ≈ 0.1 rad (half the
    ROM), of relative size θ²/2 ≈ 5e-3: the tolerance. (Measured: within 1.2e-3.)"""
    seg, spec, spine = recommended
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
def test_rib_cage_stiffens_thoracic_spine(recommended, ax):
    """ROM with the rib cage (ribs and sternum) below the spine alone's in every group, and the
    upper half (T1-T7) stabilised more than the lower (Liebsch et al. 2017; Mannen et al. 2018)."""
    _, spec, _ = recommended
    g0, g1 = fx.group_rom(spec["spine"][ax]), fx.group_rom(spec["ribcage"][ax])
    for g in g0:
        assert g1[g] < g0[g], (ax, g)
    assert _ratio(spec, ax, UPPER) < _ratio(spec, ax, LOWER), ax


RIB_CAGE_DEVIATIONS = {
    "lateral_bending": "T1-L1 ratio 0.759 (stiff costovertebral joints); Liebsch/Mannen: 0.61-0.70",
    "axial_rotation": "T1-L1 ratio 0.698 (stiff costovertebral joints); Liebsch/Mannen: 0.51-0.63",
}


@pytest.mark.parametrize("ax", [pytest.param(a, marks=[pytest.mark.xfail(strict=True, reason=RIB_CAGE_DEVIATIONS[a])]
                                             if a in RIB_CAGE_DEVIATIONS else []) for a in AXES])
def test_rib_cage_ratio_in_the_literature_band(recommended, ax):
    """ROM(rib cage) / ROM(spine alone) of the whole T1-L1 specimen (T1 against the fixed L1, as
    both studies measured whole thoracic spines) between the two studies' ratios
    (tests/literature.py; the band between them is the spread of the data, no margin added)."""
    _, spec, _ = recommended
    lo, hi = rib_cage_band(ax)
    ratio = spec["ribcage"][ax]["total"] / spec["spine"][ax]["total"]
    assert lo <= ratio <= hi, (ax, ratio, (lo, hi))


def test_current_defaults_spine_alone_in_vitro(subject):
    """The default pipeline's joints: two segments, one per region, in Wilke's ranges (lateral
    bending and flexion/extension; axial rotation is the known deviation above)."""
    trunk = fx.build_scene(*subject, load_pipeline(None), "spine")
    table = fx.segment_table(trunk, ("lateral_bending", "flexion_extension"), segments=[("T3", "T4"), ("T9", "T10")],
                             moment_Nm=WILKE_MOMENT_NM)
    for (ax, region), (segments, (lo, hi)) in WILKE_ROM_DEG.items():
        if ax in table and region != "T1-T2":
            assert not outside(table[ax], [n for n in segments if n in table[ax]], lo, hi), (ax, region)
