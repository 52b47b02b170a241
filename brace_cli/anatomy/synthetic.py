"""Synthetic trunk anatomy from subject parameters (docs/design.md section 3.2).

``build_anatomy(subject, cfg)`` turns a validated subject dict (height, main curve, optional
secondary curves, sagittal profile) into rigid bones (17 vertebrae T1..L5, 24 ribs, sternum,
pelvis) with surface sample points, compliant joints and a closed skin surface, composed from
one module per part: ``spine``, ``ribs``, ``sternum``, ``pelvis``, ``skin``, ``samples`` and
``joints``. Everything is deterministic given (subject, cfg). ``cfg`` is the ``anatomy:``
section of the resolved pipeline (``pipelines/default.yaml`` holds every default and its
source is docs/anatomy.md); the skin vertices and sample points lie on the ``geometry.grid``
grid, so the tetrahedral mesh does not depend on last-bit differences of the arithmetic.

Conventions: metres; x lateral (+x = patient's left), y up, z anterior; origin at the
centre of the S1 endplate.  Rotations are 3x3 world-from-body matrices.
"""
from __future__ import annotations

import copy
import functools
from dataclasses import dataclass, field

import numpy as np

from brace_cli.anatomy.joints import age_factor, build_joints
from brace_cli.anatomy.pelvis import pelvis_points
from brace_cli.anatomy.ribs import N_PAIRS, build_ribs
from brace_cli.anatomy.samples import SampleSet, clear_of_skin, drop_close_pairs
from brace_cli.anatomy.skin import build_skin, trunk_profile
from brace_cli.anatomy.spine import NV, build_spine, parse_curves, vertebra_samples
from brace_cli.anatomy.sternum import build_sternum
from brace_cli.geometry.grid import snap
from brace_cli.io.config import VERTEBRAE, load_pipeline

__all__ = ["VERTEBRAE", "Anatomy", "anatomy_config", "build_anatomy", "bone_names"]

IDX_STERNUM = NV + 2 * N_PAIRS  # 41
IDX_PELVIS = IDX_STERNUM + 1    # 42


def bone_names() -> list[str]:
    """T1..L5 (0..16), rib1_L, rib1_R, ..., rib12_R (17..40), sternum (41), pelvis (42)."""
    ribs = [f"rib{k}_{s}" for k in range(1, N_PAIRS + 1) for s in ("L", "R")]
    return VERTEBRAE + ribs + ["sternum", "pelvis"]


def rib_index(k: int, side: str) -> int:
    """Bone index of rib k (1..12), side 'L' or 'R'."""
    return NV + 2 * (k - 1) + (0 if side == "L" else 1)


@functools.lru_cache(maxsize=1)
def _pipeline_anatomy() -> dict:
    return load_pipeline(None)["anatomy"]


def anatomy_config(overrides: dict | None = None) -> dict:
    """The ``anatomy:`` section of pipelines/default.yaml with ``overrides`` merged recursively.

    Raises KeyError("section.key") for a key that is not in the defaults, and
    TypeError when a section (dict) is overridden by a non-dict.
    """
    cfg = copy.deepcopy(_pipeline_anatomy())

    def merge(dst: dict, src: dict, path: str) -> None:
        for k, v in src.items():
            p = f"{path}.{k}" if path else str(k)
            if k not in dst:
                raise KeyError(p)
            if isinstance(dst[k], dict):
                if not isinstance(v, dict):
                    raise TypeError(f"{p} is a section; got {type(v).__name__}")
                merge(dst[k], v, p)
            else:
                dst[k] = copy.deepcopy(v)

    if overrides:
        merge(cfg, overrides, "")
    return cfg


@dataclass
class Anatomy:
    """Rest geometry of a trunk (fields per docs/design.md 3.2 / 7)."""
    bone_names: list
    bone_kind: list
    rest_translation: np.ndarray   # (nb,3) body origin
    rest_rotation: np.ndarray      # (nb,3,3) world-from-body
    fixed: np.ndarray              # (nb,) bool
    sample_points: np.ndarray      # (ns,3)
    sample_bone: np.ndarray        # (ns,) int
    spine_bone_index: np.ndarray   # (17,)
    endplate_sup: np.ndarray       # (17,3) body frame
    endplate_inf: np.ndarray       # (17,3) body frame
    vertebra_centres: np.ndarray   # (17,3)
    skin_vertices: np.ndarray      # (nv,3)
    skin_faces: np.ndarray         # (nf,3)
    joint_bone_a: np.ndarray
    joint_bone_b: np.ndarray
    joint_anchor: np.ndarray       # (nj,3)
    joint_frame: np.ndarray        # (nj,3,3) rows = axes
    joint_k_translation: np.ndarray  # (nj,3) N/m
    joint_k_rotation: np.ndarray     # (nj,3) N m/rad
    joint_kind: list
    spine_names: list = field(default_factory=lambda: list(VERTEBRAE))
    skin_level_y: np.ndarray = None  # (n_levels,) heights of the skin cross-sections
    landmarks_y: dict = None         # named heights (m): waist, chest, armpit, ...
    cobb_deg: float = 0.0            # measured rest Cobb angle (cobb.cobb_angle)
    cobb_ends: tuple = ("", "")      # measured end vertebrae
    apex: str = ""
    info: dict = None                # construction diagnostics


def _height(subject):
    H = float(subject["height_cm"]) / 100.0
    if not (1.0 <= H <= 2.3):
        raise ValueError(f"height_cm {subject['height_cm']} outside 100..230 cm")
    return H


def build_anatomy(subject: dict, cfg: dict | None = None) -> Anatomy:
    """Build the rest anatomy of a synthetic subject (deterministic).

    subject: validated subject dict (docs/design.md 3.1); cfg: the resolved ``anatomy:``
    pipeline section (default: ``anatomy_config()``).  Raises ValueError for inconsistent
    curves (ends/apex order, overlapping curves, a secondary curve not smaller than the main).
    """
    cfg = anatomy_config(None) if cfg is None else cfg
    sk, sa = cfg["skin"], cfg["samples"]
    H = _height(subject)
    spine = build_spine(subject, H, parse_curves(subject, cfg["spine"]), cfg["spine"])
    trunk = trunk_profile(spine, sk)
    sternum = build_sternum(spine, trunk, cfg["sternum"])
    ribs = dict(zip(range(NV, IDX_STERNUM), build_ribs(spine, trunk, sternum, cfg["ribs"])))

    samples = SampleSet()
    clr_rib = sk["rib_hump_clearance_over_height"] * H
    clr_oth = sk["other_clearance_over_height"] * H
    for i, P in enumerate(vertebra_samples(spine, sa)):
        samples.add(P, i, clr_oth)
    for bi, rib in ribs.items():
        samples.add(rib.samples, bi, clr_rib)
    samples.add(sternum.points, IDX_STERNUM, clr_oth)
    samples.add(pelvis_points(spine, trunk, cfg["pelvis"]), IDX_PELVIS, clr_oth)
    pts, pbone, pclr = samples.arrays()

    # points of different bones closer than the minimum: drop the later one; then the skin,
    # inflated where the kept points ask for room, and the exact clearance check of the
    # points as the mesh gets them
    keep = drop_close_pairs(pts, pbone, sa["min_other_bone_distance_m"])
    n_drop_bones = int((~keep).sum())
    skin = build_skin(trunk, pts[keep], pclr[keep], sk)
    pts = snap(pts)  # the mesh's input, like the skin vertices: on the grid (geometry/grid.py)
    bad = keep & ~clear_of_skin(pts, skin.vertices, skin.faces, sa["min_skin_distance_m"])
    keep &= ~bad
    pts, pbone = pts[keep], pbone[keep]

    nb = len(bone_names())
    T = np.zeros((nb, 3))
    Rr = np.tile(np.eye(3), (nb, 1, 1))
    T[:NV], Rr[:NV] = spine.centres, spine.R
    for bi, rib in ribs.items():
        T[bi], Rr[bi] = rib.head, rib.rotation
    T[IDX_STERNUM] = sternum.points.mean(axis=0)
    T[IDX_PELVIS] = 0.0  # pelvis frame at the S1 endplate centre (world origin)
    fixed = np.zeros(nb, bool)
    fixed[IDX_PELVIS] = True
    jt = build_joints(spine, ribs, sternum, IDX_STERNUM, IDX_PELVIS, cfg["joints"])
    f_age = age_factor(subject.get("age_years"), cfg["joints"])

    main, vy, ym = spine.main, spine.centres[:, 1], trunk.y_marks
    iu, il = spine.cobb_ends
    landmarks = {"skin_bottom": float(trunk.y_bottom), "skin_top": float(trunk.y_top),
                 "waist": float(ym[1]), "chest": float(ym[2]), "armpit": float(ym[3]),
                 "shoulder": float(ym[4]), "sternum_top": float(sternum.y_top),
                 "sternum_bottom": float(sternum.y_bottom), "apex": float(vy[main["apex"]]),
                 "upper_end": float(vy[main["up"]]), "lower_end": float(vy[main["lo"]])}
    info = {"n_points_generated": len(keep), "n_dropped_bone_overlap": n_drop_bones,
            "n_dropped_skin_clearance": int(bad.sum()), "max_bulge_m": skin.max_bulge_m,
            "theta_deg": np.degrees(spine.theta).tolist(), "psi_deg": np.degrees(spine.psi).tolist(),
            "gamma_deg": np.degrees(spine.gamma).tolist()}
    ep = np.tile([1.0, 0.0, 0.0], (NV, 1))
    return Anatomy(
        bone_names=bone_names(), bone_kind=["vertebra"] * NV + ["rib"] * (2 * N_PAIRS) + ["sternum", "pelvis"],
        rest_translation=T, rest_rotation=Rr, fixed=fixed, sample_points=pts,
        sample_bone=pbone.astype(np.int64), spine_bone_index=np.arange(NV), endplate_sup=ep,
        endplate_inf=ep.copy(), vertebra_centres=spine.centres.copy(), skin_vertices=skin.vertices,
        skin_faces=skin.faces, joint_bone_a=jt.bone_a, joint_bone_b=jt.bone_b, joint_anchor=jt.anchor,
        joint_frame=jt.frame, joint_k_translation=f_age * jt.k_translation, joint_k_rotation=f_age * jt.k_rotation,
        joint_kind=jt.kind, skin_level_y=skin.level_y, landmarks_y=landmarks,
        cobb_deg=float(np.degrees(spine.cobb)), cobb_ends=(VERTEBRAE[iu], VERTEBRAE[il]),
        apex=VERTEBRAE[main["apex"]], info=info)
