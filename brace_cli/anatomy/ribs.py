"""The synthetic ribs: 12 pairs of arcs from the vertebrae around the trunk section.

Rib k hangs on vertebra T_k. Its arc starts at the head beside the vertebral body and runs
around the section ellipse (skin_margin inside the skin) to its anterior end: ribs 1-7 at the
sternum (the column at sternal_end_x), ribs 8-10 toward the xiphoid (false ribs), ribs 11-12
free (floating). The arc descends mostly anteriorly (descent exponent). The vertebra's
scoliotic rotation carries the posterior half of the rib fully (the rib hump) and fades to
nothing toward the costal cartilage, which holds the front. Sources: docs/anatomy.md.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from brace_cli.anatomy.skin import TrunkShape
from brace_cli.anatomy.spine import Spine
from brace_cli.anatomy.sternum import Sternum
from brace_cli.geometry.polylines import resample_polyline
from brace_cli.geometry.rotations import axis_rotation

N_PAIRS = 12  # thoracic vertebrae = rib pairs
N_ARC = 160   # points of the dense arc before resampling


@dataclass
class Rib:
    k: int               # 1..12
    side: str            # "L" (+x) or "R"
    samples: np.ndarray  # (n,3) head first, anterior end last
    rotation: np.ndarray  # (3,3) frame: that of its vertebra
    tubercle: np.ndarray = None  # (3,) the costotransverse joint: the start of the arc after the head

    @property
    def head(self):
        return self.samples[0]

    @property
    def end(self):
        return self.samples[-1]


def _anterior_end(k, i, spine, rb, y_true):
    """(y_end, x_end or None, phi_end or None) of rib k: sternal, false or floating."""
    H, vy, seg = spine.H, spine.centres[:, 1], spine.seg
    if k <= 7:
        return y_true[k - 1], rb["sternal_end_x_over_height"] * H, None
    if k <= 10:
        return vy[i] - rb["false_rib_drop_levels"][k - 8] * seg[i], rb["false_rib_end_x_over_height"][k - 8] * H, None
    return vy[i] - rb["floating_rib_drop_levels"][k - 11] * seg[i], None, \
        np.radians(rb["floating_rib_end_angle_deg"][k - 11])


def build_rib(k, side, spine: Spine, trunk: TrunkShape, rb: dict, y_true) -> Rib:
    """Rib k (1..12) on side 'L' or 'R'; ``y_true`` the heights of the 7 sternal rib ends.

    The arc at angle phi (0 = posterior) is (cx +- (a - m) sin phi, y, cz - (b - m) cos phi)
    from phi_0 (tubercle_offset lateral of the body side) to the end angle, descending
    y = y_head - (y_head - y_end) t^descent, t the fraction of the angle; rotated about the
    vertebra centre by Rz(w theta) Ry(w psi), w = 1 behind the lateral point and a cosine
    fade to 0 at the front (ribs 1-10).
    """
    H, prof = spine.H, trunk.profile
    i = k - 1
    sgn = 1.0 if side == "L" else -1.0
    hw, hd, c, vy = spine.half_width[i], spine.half_depth[i], spine.centres[i], spine.centres[i, 1]
    m_rib = rb["skin_margin_over_height"] * H
    head_loc = np.array([sgn * (hw + rb["head_gap_over_height"] * H), 0.0, -0.3 * hd])
    # un-rotated (anatomical, sagittal profile only) head and rib arc
    head0 = c + axis_rotation(0, spine.gamma[i]) @ head_loc
    a0 = prof.a(vy) - m_rib
    phi0 = np.arcsin(np.clip((hw + rb["tubercle_offset_over_height"] * H) / a0, 0, 1))
    y_end, x_end, phi_e = _anterior_end(k, i, spine, rb, y_true)
    a_end = prof.a(y_end) - m_rib
    if phi_e is None:
        phi_e = np.pi - np.arcsin(np.clip(x_end / a_end, 0, 1))
    phi = np.linspace(phi0, phi_e, N_ARC)
    tt = (phi - phi0) / (phi_e - phi0)
    y = vy - (vy - y_end) * tt ** rb["descent_exponent"]
    cx, cz = prof.centre(y)
    P0 = np.stack([cx + sgn * (prof.a(y) - m_rib) * np.sin(phi), y,
                   cz - (prof.b(y) - m_rib) * np.cos(phi)], 1)
    P0 = np.concatenate([head0[None], P0])
    # blend weight of the vertebra's scoliotic rotation: full on the posterior
    # half (rib hump), fading to 0 where the cartilage holds the rib's front
    if k <= 10:
        w = np.where(phi <= 0.5 * np.pi, 1.0,
                     0.5 * (1 + np.cos(np.pi * (phi - 0.5 * np.pi) / (phi_e - 0.5 * np.pi))))
    else:
        w = np.ones_like(phi)
    w = np.concatenate([[1.0], w])
    Rb = axis_rotation(2, w * spine.theta[i]) @ axis_rotation(1, w * spine.psi[i])
    P = c + np.einsum("nij,nj->ni", Rb, P0 - c)
    S = resample_polyline(P, rb["sample_spacing_over_height"] * H)
    return Rib(k, side, S, spine.R[i], tubercle=P[1].copy())


def build_ribs(spine: Spine, trunk: TrunkShape, sternum: Sternum, rb: dict) -> list[Rib]:
    """All ribs in bone order: rib1_L, rib1_R, ..., rib12_R."""
    y_true = np.linspace(sternum.y_top, sternum.y_bottom, 7)
    return [build_rib(k, side, spine, trunk, rb, y_true) for k in range(1, N_PAIRS + 1) for side in ("L", "R")]
