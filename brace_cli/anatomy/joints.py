"""Compliant joints of the synthetic trunk: discs, costovertebral, costosternal and intercostal.

Each joint ties bone a to bone b at an anchor (world) with a frame (rows = axes) and diagonal
translational (N/m) and rotational (N m/rad) stiffnesses in that frame. Thoracic segment
stiffnesses follow from the in-vitro ranges of motion at the test moment,
k = M / ROM (1 - r), r the share of the rib cage (docs/anatomy.md). The costovertebral joint
(rib head and costotransverse joint together) has the rib-neck frame: row 2 along the neck
(tubercle to head), so that it can be compliant about the neck axis only
(``costovertebral_frame: vertebra``: the vertebra's body axes instead). Every stiffness is
multiplied by the subject's age factor (``age_factor``; docs/calibration.md).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from brace_cli.anatomy.ribs import Rib
from brace_cli.anatomy.spine import NV, Spine
from brace_cli.anatomy.sternum import Sternum
from brace_cli.geometry.rotations import orthonormalize


@dataclass
class Joints:
    bone_a: np.ndarray       # (nj,) int
    bone_b: np.ndarray       # (nj,) int
    anchor: np.ndarray       # (nj,3)
    frame: np.ndarray        # (nj,3,3) rows = axes
    k_translation: np.ndarray  # (nj,3)
    k_rotation: np.ndarray     # (nj,3)
    kind: list


def _thoracic_rotational(jc):
    """(k_fe, k_ar, k_lb upper, k_lb lower) = M / ROM_target (1 - r) (rad)."""
    deg = np.pi / 180.0
    red = 1.0 - jc["rib_cage_rom_reduction_fraction"]
    M = jc["test_moment_Nm"]
    # k_spine = M / ROM_target * (1 - r): the rib cage then stiffens the segment by
    # 1/(1-r) so the segment WITH ribs shows the in-vitro range (see docs/anatomy.md)
    return (M / (jc["thoracic_flexion_extension_rom_deg"] * deg) * red,
            M / (jc["thoracic_axial_rotation_rom_deg"] * deg) * red,
            M / (jc["thoracic_upper_lateral_bending_rom_deg"] * deg) * red,
            M / (jc["thoracic_lower_lateral_bending_rom_deg"] * deg) * red)


def age_factor(age_years, jc):
    """Joint stiffness of a subject of `age_years` relative to the adult in-vitro values:
    piecewise linear over ``age_factor_ages_years`` / ``age_factor`` (held at both ends); 1 when
    ``scale_with_age`` is off or the age is unknown (None or NaN)."""
    if not jc["scale_with_age"] or age_years is None or not np.isfinite(age_years):
        return 1.0
    return float(np.interp(float(age_years), jc["age_factor_ages_years"], jc["age_factor"]))


def rib_neck_frame(rib: Rib) -> np.ndarray:
    """Rows: (row 1 x row 2, the vertebra's vertical axis made orthogonal to the neck, the neck
    axis from the tubercle to the head), right-handed."""
    neck = rib.head - rib.tubercle
    neck /= np.linalg.norm(neck)
    up = rib.rotation[:, 1] - (rib.rotation[:, 1] @ neck) * neck
    up /= np.linalg.norm(up)
    return np.stack([np.cross(up, neck), up, neck])


def _lateral_point(rib: Rib) -> np.ndarray:
    """The rib sample farthest from the mid-sagittal line of its head (the side of the chest)."""
    return rib.samples[int(np.argmax(np.abs(rib.samples[:, 0] - rib.head[0])))]


def build_joints(spine: Spine, ribs: dict[int, Rib], sternum: Sternum, i_sternum: int, i_pelvis: int,
                 jc: dict) -> Joints:
    """Intervertebral (T1-T2 .. L4-L5), lumbosacral (L5-pelvis), costovertebral (each rib on
    its vertebra), costosternal (ribs 1-10 to the sternum) and intercostal (rib k to rib k+1 of
    the same side, at the midpoint of their lateral points) joints; ``ribs`` by bone index.
    Stiffnesses of the adult in-vitro data; the caller applies the age factor."""
    ja, jb, anc, frm, kt, kr, kind = [], [], [], [], [], [], []
    R_v, sup_c, inf_c = spine.R, spine.sup_centres, spine.inf_centres
    k_fe, k_ar, k_lb_up, k_lb_lo = _thoracic_rotational(jc)
    for i in range(NV):
        lower = i + 1 if i + 1 < NV else i_pelvis
        Rl = R_v[i + 1] if i + 1 < NV else np.eye(3)
        p_low = sup_c[i + 1] if i + 1 < NV else np.zeros(3)
        ja.append(i)
        jb.append(lower)
        anc.append(0.5 * (inf_c[i] + p_low))
        frm.append(orthonormalize(0.5 * (R_v[i] + Rl)).T)
        kt.append(jc["intervertebral_k_trans_N_per_m"])
        if i < 11:  # thoracic segments T1-T2 .. T11-T12
            klb = k_lb_up if i < 6 else k_lb_lo
            kr.append([k_fe, k_ar, klb])
        else:       # T12-L1 and lumbar: lumbar values
            kr.append(jc["lumbar_k_rot_Nm_per_rad"])
        kind.append("intervertebral" if i + 1 < NV else "lumbosacral")
    for bi, rib in ribs.items():
        ja.append(rib.k - 1)
        jb.append(bi)
        anc.append(rib.head)
        frm.append(rib_neck_frame(rib) if jc["costovertebral_frame"] == "rib_neck" else R_v[rib.k - 1].T)
        kt.append(jc["costovertebral_k_trans_N_per_m"])
        kr.append(jc["costovertebral_k_rot_Nm_per_rad"])
        kind.append("costovertebral")
    for bi, rib in ribs.items():
        if rib.k > 10:
            continue
        if rib.k <= 7:  # true ribs: to the nearest point of the sternum column of their side
            col_pts = sternum.column(0 if rib.side == "L" else 1)
            target = col_pts[int(np.argmin(np.abs(col_pts[:, 1] - rib.end[1])))]
            kt.append(jc["costosternal_true_k_trans_N_per_m"])
            kr.append(jc["costosternal_true_k_rot_Nm_per_rad"])
        else:           # false ribs: through the costal margin to the xiphoid
            target = sternum.xiphoid
            kt.append(jc["costosternal_false_k_trans_N_per_m"])
            kr.append(jc["costosternal_false_k_rot_Nm_per_rad"])
        ja.append(bi)
        jb.append(i_sternum)
        anc.append(0.5 * (rib.end + target))
        frm.append(np.eye(3))
        kind.append("costosternal")
    by_level = {(rib.k, rib.side): bi for bi, rib in ribs.items()}
    with_ic = any(v > 0 for v in jc["intercostal_k_trans_N_per_m"] + jc["intercostal_k_rot_Nm_per_rad"])
    for (k, side), bi in by_level.items():
        below = by_level.get((k + 1, side))
        if below is None or not with_ic:  # no intercostal joints when all their stiffnesses are 0
            continue
        ja.append(bi)
        jb.append(below)
        anc.append(0.5 * (_lateral_point(ribs[bi]) + _lateral_point(ribs[below])))
        frm.append(np.eye(3))
        kt.append(jc["intercostal_k_trans_N_per_m"])
        kr.append(jc["intercostal_k_rot_Nm_per_rad"])
        kind.append("intercostal")
    return Joints(np.array(ja, np.int64), np.array(jb, np.int64), np.array(anc), np.array(frm),
                  np.array(kt, float), np.array(kr, float), kind)
