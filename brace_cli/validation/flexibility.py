"""In-vitro-like flexibility tests of the thoracic spine (docs/design.md 4.2 and 8).

Three scenes of the same subject (no tissue, no brace, so no tetrahedral mesh is built):

* ``spine``          vertebrae + pelvis
* ``costovertebral`` vertebrae + ribs + pelvis (the ribs hang on their costovertebral joints)
* ``ribcage``        vertebrae + ribs + sternum + pelvis (the intact rib cage)

and two kinds of specimen:

* **motion segment** (Wilke et al. 2017, PLoS ONE 12:e0177823): two adjacent vertebrae; the
  lower one and every other bone are fixed, the upper vertebra (and, in the rib scenes, its own
  rib pair) is free; a pure moment about one anatomical axis of the segment (the rows of the
  intervertebral joint frame: x flexion/extension, y axial rotation, z lateral bending).
* **multi-segment specimen** (Liebsch et al. 2017, PLoS ONE 12:e0178733): T1 down to a fixed
  lower end (default: L1 and everything below it fixed, like a T1-L1 specimen potted at L1);
  everything above is free (ribs, sternum); a pure moment about a world axis on the top
  vertebra; the ROM of every segment is its relative rotation about its own anatomical axis.

Full range of motion = rotation at +M minus rotation at -M (degrees), as in the experiments.
Rotations are read with ``energies.joints.joint_angles`` on the intervertebral joint frame
carried by each of the two vertebrae, i.e. the same angle the joint energy penalises, so a
single segment reproduces ROM = 2 M / k_rot (docs/design.md 8: "reproduces the stiffness it was
given") up to the small coupling of the anchor translation springs.

``lateral_stiffness`` answers a different question (how much lateral force bends the
scoliotic spine by how much) with the same cheap scenes: a lateral force on a vertebra or a
rib, the pelvis fixed, and the resulting displacement and Cobb-angle change.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass, field

import numpy as np

from brace_cli.anatomy.build import build_trunk
from brace_cli.anatomy.cobb import cobb_angle
from brace_cli.anatomy.synthetic import VERTEBRAE, anatomy_config
from brace_cli.design.scene import Model
from brace_cli.mechanics.energies.joints import joint_angles, joint_terms
from brace_cli.mechanics.newton import SolverSettings, solve

__all__ = ["SCENES", "AXES", "THORACIC_SEGMENTS", "IN_VITRO", "build_scene", "solve_scene",
           "segment_angles", "motion_segment_rom", "segment_table", "specimen_rom",
           "group_rom", "flexibility_study", "lateral_stiffness", "isolate_segment",
           "ISOTROPIC_JOINTS", "three_point_loads", "rib_push_loads"]

SCENES = {
    "spine": ["vertebrae", "pelvis"],
    "costovertebral": ["vertebrae", "ribs", "pelvis"],
    "ribcage": ["vertebrae", "ribs", "sternum", "pelvis"],
}
# anatomical axis -> row of the intervertebral joint frame (vertebra body axes x, y, z)
AXES = {"flexion_extension": 0, "axial_rotation": 1, "lateral_bending": 2}
THORACIC_SEGMENTS = [(f"T{i}", f"T{i + 1}") for i in range(1, 12)]   # T1-T2 .. T11-T12
GROUPS = {"T1-T7": [f"T{i}-T{i + 1}" for i in range(1, 7)],
          "T7-T12": [f"T{i}-T{i + 1}" for i in range(7, 12)]}

# Full ROM at +-7.5 N m, thoracic motion segments with costovertebral joints (Wilke et al.
# 2017), as (low, high) degrees; the rib cage lowers ROM by about 1/3 (Liebsch et al. 2017).
IN_VITRO = {
    ("lateral_bending", "T1-T7"): (10.0, 12.0),
    ("lateral_bending", "T7-T12"): (8.0, 9.0),
    ("flexion_extension", "T1-T7"): (6.0, 8.0),
    ("flexion_extension", "T7-T12"): (6.0, 8.0),
    ("axial_rotation", "T1-T7"): (7.0, 12.0),
    ("axial_rotation", "T7-T12"): (7.0, 12.0),
}
RIB_CAGE_ROM_REDUCTION = 1.0 / 3.0


def _default_settings():
    return SolverSettings(tolerance_N=1e-8, max_iterations=80)


def _test_moment(trunk, moment_Nm):
    """The given moment, or the one the joint stiffnesses were calibrated at (anatomy.joints)."""
    return trunk.scene_cfg["anatomy"]["joints"]["test_moment_Nm"] if moment_Nm is None else moment_Nm


def build_scene(subject, subject_yaml, cfg, scene="spine"):
    """Trunk of one flexibility scene (a key of SCENES or a component list); no tissue mesh.

    ``cfg``: a resolved pipeline; its ``anatomy`` section may be partial (overrides of the
    pipeline defaults, e.g. ``{"joints": ISOTROPIC_JOINTS}``) or None (the defaults).
    """
    comps = SCENES[scene] if isinstance(scene, str) else list(scene)
    c = copy.deepcopy(cfg)
    c["anatomy"] = anatomy_config(c.get("anatomy") or {})
    c["scene"]["components"] = [k for k in comps if k not in ("tissue", "brace")]
    c["scene"]["loads"] = []
    trunk, _ = build_trunk(subject, subject_yaml, c)
    trunk.scene_cfg = c
    return trunk


def _joint_index(trunk, upper, lower):
    a, b = trunk.bone_index(upper), trunk.bone_index(lower)
    for j, (ja, jb) in enumerate(zip(trunk.joint_bone_a, trunk.joint_bone_b)):
        if ja == a and jb == b:
            return j
    raise ValueError(f"no joint between {upper} and {lower}")


def solve_scene(trunk, free, loads, settings=None, state=None):
    """Equilibrium with only the bones in ``free`` (bool mask) free and ``loads`` applied.

    ``loads``: list of {bone, force_N, moment_Nm} (world axes).  Returns (model, state, info).
    """
    t = copy.copy(trunk)
    t.fixed = ~np.asarray(free, bool)
    cfg = copy.deepcopy(getattr(trunk, "scene_cfg"))
    cfg["scene"]["loads"] = [dict(l) for l in loads]
    m = Model(t, cfg)
    st, info = solve(m.system, state if state is not None else m.rest_state(),
                     settings or _default_settings(), label="flexibility")
    return m, st, info


def segment_angles(trunk, state, joints):
    """Relative rotation (rad, per joint-frame axis) of bone a w.r.t. bone b of each joint."""
    joints = np.atleast_1d(joints)
    a, b = trunk.joint_bone_a[joints], trunk.joint_bone_b[joints]
    F = trunk.joint_frame[joints]                       # rows = axes, world, at rest
    R0 = trunk.rest_rotation
    dRa = np.einsum("nij,nkj->nik", state.R[a], R0[a])  # R R0^T
    dRb = np.einsum("nij,nkj->nik", state.R[b], R0[b])
    ua = np.einsum("nij,nkj->nki", dRa, F)              # axis k carried by a
    ub = np.einsum("nij,nkj->nki", dRb, F)
    return joint_angles(ua, ub)


def _rib_bones(trunk, vertebra):
    k = int(vertebra[1:]) if vertebra.startswith("T") else None
    if k is None:
        return []
    return [trunk.bone_index(n) for n in (f"rib{k}_L", f"rib{k}_R") if n in trunk.bone_names]


def isolate_segment(trunk, upper, lower):
    """Copy of the trunk keeping only the joints of the specimen upper-lower.

    Kept: the intervertebral joint upper-lower and every joint of the two vertebrae's own
    ribs (costovertebral; costosternal when the scene has a sternum).  Bones of the rest of
    the trunk stay in the model but are fixed and unconnected, so the specimen is cut out as
    in vitro (no neighbour above the upper vertebra).
    """
    t = copy.copy(trunk)
    ia, ib = trunk.bone_index(upper), trunk.bone_index(lower)
    ribs = set(_rib_bones(trunk, upper) + _rib_bones(trunk, lower))
    keep = []
    for j, (a, b) in enumerate(zip(trunk.joint_bone_a, trunk.joint_bone_b)):
        kind = trunk.joint_kind[j]
        own = (a in ribs and b in ribs) if kind == "intercostal" else (a in ribs or b in ribs)
        keep.append((a == ia and b == ib) or (kind != "intervertebral" and kind != "lumbosacral" and own))
    keep = np.asarray(keep)
    for name in ("joint_bone_a", "joint_bone_b", "joint_anchor", "joint_frame",
                 "joint_k_translation", "joint_k_rotation"):
        setattr(t, name, np.asarray(getattr(trunk, name))[keep])
    t.joint_kind = [k for k, s in zip(trunk.joint_kind, keep) if s]
    t.scene_cfg = trunk.scene_cfg
    return t


def motion_segment_rom(trunk, upper, lower=None, axis="lateral_bending", moment_Nm=None,
                       settings=None, free_ribs=True):
    """Full ROM (deg) of one motion segment under +-moment_Nm about an anatomical axis.

    The lower vertebra and every other bone are fixed; the upper vertebra (and its own rib
    pair when ``free_ribs``) is free.  Returns a dict with ``rom_deg`` (about the loaded axis),
    ``plus_deg``/``minus_deg`` (3 axes each, FE/AR/LB) and ``iterations``.
    """
    lower = lower or VERTEBRAE[VERTEBRAE.index(upper) + 1]
    moment_Nm = _test_moment(trunk, moment_Nm)
    trunk = isolate_segment(trunk, upper, lower)
    j = _joint_index(trunk, upper, lower)
    ax = AXES[axis]
    free = np.zeros(trunk.n_bones, bool)
    free[trunk.bone_index(upper)] = True
    if free_ribs:
        free[_rib_bones(trunk, upper)] = True
    direction = trunk.joint_frame[j, ax]
    out, its = {}, 0
    for sign, key in ((1.0, "plus_deg"), (-1.0, "minus_deg")):
        _, st, info = solve_scene(trunk, free, [{"bone": upper, "moment_Nm": list(sign * moment_Nm * direction)}],
                                  settings)
        out[key] = np.degrees(segment_angles(trunk, st, [j])[0])
        its += info.iterations
    out["rom_deg"] = float(out["plus_deg"][ax] - out["minus_deg"][ax])
    out["iterations"] = its
    return out


def segment_table(trunk, axes=tuple(AXES), segments=THORACIC_SEGMENTS, moment_Nm=None, settings=None):
    """{axis: {"T1-T2": rom_deg, ...}} for single motion segments."""
    return {ax: {f"{u}-{l}": motion_segment_rom(trunk, u, l, ax, moment_Nm, settings)["rom_deg"]
                 for u, l in segments} for ax in axes}


def specimen_rom(trunk, axis="lateral_bending", moment_Nm=None, top="T1", fixed_from="L1",
                 settings=None, world_axis=True):
    """Segmental full ROM (deg) of a multi-segment specimen top..fixed_from.

    ``fixed_from`` and every vertebra below it and the pelvis are fixed; every other bone of
    the scene (vertebrae above, ribs, sternum) is free.  A pure moment +-moment_Nm about the
    world axis of ``axis`` (x FE, y AR, z LB; or the top segment's anatomical axis when
    ``world_axis`` is False) acts on ``top``.  Returns {"T1-T2": rom_deg, ...} for the free
    segments, each about its own anatomical axis, plus "total" (top vs fixed_from) and
    "thoracic" (top vs T12, about the loaded world axis: the range of a T1-T12 specimen).
    """
    ax = AXES[axis]
    moment_Nm = _test_moment(trunk, moment_Nm)
    i_top, i_fix = VERTEBRAE.index(top), VERTEBRAE.index(fixed_from)
    free = np.ones(trunk.n_bones, bool)
    for name in VERTEBRAE[i_fix:] + ["pelvis"]:
        if name in trunk.bone_names:
            free[trunk.bone_index(name)] = False
    segs = [(VERTEBRAE[i], VERTEBRAE[i + 1]) for i in range(i_top, i_fix)]
    joints = [_joint_index(trunk, u, l) for u, l in segs]
    direction = np.eye(3)[ax] if world_axis else trunk.joint_frame[joints[0], ax]
    ang = {}
    for sign in (1.0, -1.0):
        _, st, _ = solve_scene(trunk, free, [{"bone": top, "moment_Nm": list(sign * moment_Nm * direction)}],
                               settings)
        ang[sign] = np.degrees(segment_angles(trunk, st, joints))
        # total rotation of the top relative to the fixed end, about the loaded world axis, and
        # relative to the lowest thoracic vertebra (a T1-T12 specimen's range)
        dR = {b: st.R[trunk.bone_index(b)] @ trunk.rest_rotation[trunk.bone_index(b)].T for b in (top, "T12")}
        ang[(sign, "total")] = np.degrees(joint_angles(dR[top].T[None], np.eye(3)[None])[0])
        ang[(sign, "thoracic")] = np.degrees(joint_angles((dR["T12"].T @ dR[top]).T[None], np.eye(3)[None])[0])
    out = {f"{u}-{l}": float(ang[1.0][n, ax] - ang[-1.0][n, ax]) for n, (u, l) in enumerate(segs)}
    out["total"] = float(ang[(1.0, "total")][ax] - ang[(-1.0, "total")][ax])
    out["thoracic"] = float(ang[(1.0, "thoracic")][ax] - ang[(-1.0, "thoracic")][ax])
    return out


def group_rom(rom, groups=GROUPS):
    """Mean segmental ROM over each group (Wilke et al. 2017 report T1-T7 and T7-T12)."""
    return {g: float(np.mean([rom[s] for s in segs if s in rom])) for g, segs in groups.items()}


@dataclass
class FlexibilityResult:
    segment: dict = field(default_factory=dict)    # scene -> axis -> segment -> ROM (single segments)
    specimen: dict = field(default_factory=dict)   # scene -> axis -> segment -> ROM (T1-L1 specimen)


def flexibility_study(subject, subject_yaml, cfg, scenes=("spine", "costovertebral", "ribcage"),
                      axes=tuple(AXES), moment_Nm=None, segment_scenes=("spine",), settings=None):
    """Single-segment ROMs for ``segment_scenes`` and specimen ROMs for every scene."""
    res = FlexibilityResult()
    for sc in scenes:
        trunk = build_scene(subject, subject_yaml, cfg, sc)
        if sc in segment_scenes:
            res.segment[sc] = segment_table(trunk, axes, moment_Nm=moment_Nm, settings=settings)
        res.specimen[sc] = {ax: specimen_rom(trunk, ax, moment_Nm, settings=settings) for ax in axes}
    return res


def _cobb(trunk, state):
    R = state.R[trunk.spine_bone_index]
    a, i, j = cobb_angle(R, trunk.endplate_sup, trunk.endplate_inf)
    return float(np.degrees(a)), VERTEBRAE[i], VERTEBRAE[j]


def lateral_stiffness(trunk, loads, settings=None, move_origin=None):
    """Whole-spine response to lateral loads with the pelvis fixed (everything else free).

    ``loads``: [{bone, force_N, moment_Nm}].  A force acts at the bone's origin; for a rib the
    origin is its head (next to the vertebra), so ``move_origin={"rib8_R": "lateral"}`` moves
    that bone's origin to its most lateral sample point (where a brace pad pushes) -- the
    bone's frame origin is arbitrary for a rigid body, joint anchors are stored in world
    coordinates, so nothing else changes.  Returns displacements of the loaded bones' origins
    (m), the Cobb angle before/after and the joint energy per joint kind.
    """
    t = copy.copy(trunk)
    T0 = trunk.rest_translation.copy()
    for name, where in (move_origin or {}).items():
        b = trunk.bone_index(name)
        pts = trunk.sample_points[trunk.sample_bone == b]
        if where == "lateral":
            T0[b] = pts[np.argmax(np.abs(pts[:, 0] - T0[b, 0]))]
        else:
            T0[b] = np.asarray(where, float)
    t.rest_translation = T0
    t.scene_cfg = trunk.scene_cfg
    free = ~np.asarray(trunk.fixed, bool)
    m, st, info = solve_scene(t, free, loads, settings)
    cobb0 = _cobb(t, m.rest_state())
    cobb1 = _cobb(t, st)
    disp = {l["bone"]: (st.t[t.bone_index(l["bone"])] - T0[t.bone_index(l["bone"])]).tolist() for l in loads}
    # energy per joint kind
    F, R0 = t.joint_frame, t.rest_rotation
    a, b = t.joint_bone_a, t.joint_bone_b
    Ra = np.einsum("nij,nkj->nik", st.R[a], R0[a])
    Rb = np.einsum("nij,nkj->nik", st.R[b], R0[b])
    pa = st.t[a] + np.einsum("nij,nj->ni", Ra, t.joint_anchor - T0[a])
    pb = st.t[b] + np.einsum("nij,nj->ni", Rb, t.joint_anchor - T0[b])
    ua = np.einsum("nij,nkj->nki", Ra, F)
    ub = np.einsum("nij,nkj->nki", Rb, F)
    E, _, _ = joint_terms(pa, pb, ua, ub, t.joint_k_translation, np.zeros_like(t.joint_k_rotation))
    Er, _, _ = joint_terms(pa, pb, ua, ub, np.zeros_like(t.joint_k_translation), t.joint_k_rotation)
    energy = {}
    for k in sorted(set(t.joint_kind)):
        sel = np.array([kk == k for kk in t.joint_kind])
        energy[k] = {"translation_J": float(E[sel].sum()), "rotation_J": float(Er[sel].sum())}
    return {"displacement_m": disp, "cobb_rest": cobb0, "cobb": cobb1,
            "cobb_change_deg": cobb1[0] - cobb0[0], "joint_energy": energy,
            "iterations": info.iterations, "state": st}


# The costovertebral joint without its rib-neck anisotropy, for comparison with the defaults
# (docs/validation_flexibility.md): every axis as compliant as the neck axis (docs/calibration.md),
# as overrides of anatomy.joints.
ISOTROPIC_JOINTS = {
    "costovertebral_k_rot_Nm_per_rad": [1.7, 1.7, 1.7],
}


# Three-point lateral load (correcting a right-convex curve with apex T8): push the apex
# toward +x (patient's left), counter-push at the upper and lower ends; self-equilibrated.
def three_point_loads(apex="T8", upper="T4", lower="L1", force_N=50.0, side=1.0):
    return [{"bone": apex, "force_N": [side * force_N, 0.0, 0.0]},
            {"bone": upper, "force_N": [-0.5 * side * force_N, 0.0, 0.0]},
            {"bone": lower, "force_N": [-0.5 * side * force_N, 0.0, 0.0]}]


def rib_push_loads(rib="rib8_R", upper="T4", lower="L1", force_N=50.0, side=1.0):
    """Three-point load with the middle force on a rib (pass ``move_origin={rib: "lateral"}`` to
    ``lateral_stiffness`` so it acts on the rib's lateral point, where a brace pad pushes)."""
    return [{"bone": rib, "force_N": [side * force_N, 0.0, 0.0]},
            {"bone": upper, "force_N": [-0.5 * side * force_N, 0.0, 0.0]},
            {"bone": lower, "force_N": [-0.5 * side * force_N, 0.0, 0.0]}]
