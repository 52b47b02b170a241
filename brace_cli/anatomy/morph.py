"""Personalised anatomy: the synthetic template fitted to a user's landmarks and skin scan.

``build_user_anatomy(subject, cfg, geometry, source)`` (method and limits: docs/user-data.md):

1. **Template parameters.** The main curve is the subject file's ``curve`` if given, else the
   one measured on the landmarks (``cobb.main_curve``: Cobb angle and end vertebrae from the
   endplates, apex = most deviated vertebra, convex side). The template height is the
   subject's height scaled by (landmark T1-L5 centre polyline length) / (the template's), so
   vertebra sizes, rib spacing and trunk size match the landmark spine. Sagittal profile and
   secondary curves come from the subject file (defaults otherwise).
2. **Synthetic template** ``anatomy.build_anatomy`` for those parameters (bones, samples,
   joints, stiffnesses).
3. **Vertebrae**: each template vertebra is moved rigidly to the landmark centre, rotated by
   the smallest rotation Q_i that takes its (lateral axis, spine tangent) frame to the
   landmark's (lateral axis = mean endplate direction, tangent from the centres). Its endplate
   directions in the body frame are the landmark directions mapped into the new frame, so
   ``cobb.py`` measures exactly the landmarks' endplates.
4. **Ribs, sternum, pelvis** follow a smooth displacement field: a thin-plate spline
   (``scipy.interpolate.RBFInterpolator``) through the vertebra sample points (rigid motions
   of step 3), the posterior halves of the ribs (moved rigidly with their vertebra, as the
   synthetic builder rotates them) and pairs of points where the same horizontal ray from
   the section axis (shifted with the spine for the user) meets the template and the user's
   skin. Rib frames (origin at the head) move with their vertebra; joint anchors move with
   their bones.
5. **Skin** = the user's scan. Bone sample points outside the skin or closer than
   ``samples.min_skin_distance_m`` are pulled inside along the closest-point direction (a
   warning says how many and how far); a pull over ``MAX_PULL_M`` is an error (the
   landmarks and the skin do not belong together). Points of different bones closer than
   ``samples.min_other_bone_distance_m`` are then dropped as in the synthetic builder.

Rest is stress-free by construction (joints and tissue are measured from this geometry).
"""
from __future__ import annotations

import copy
import logging

import numpy as np
from scipy.interpolate import RBFInterpolator

from brace_cli.anatomy.cobb import cobb_angle, main_curve
from brace_cli.anatomy.samples import drop_close_pairs
from brace_cli.anatomy.synthetic import VERTEBRAE, Anatomy, build_anatomy
from brace_cli.errors import InputError
from brace_cli.geometry.grid import snap
from brace_cli.geometry.polylines import polyline_length
from brace_cli.geometry.rotations import orthonormalize
from brace_cli.geometry.triangles import closest_points, face_normals, inside, ray_first_hit

log = logging.getLogger("brace.morph")

_NV = len(VERTEBRAE)
MAX_PULL_M = 0.03            # largest distance a bone point may be pulled to get inside the skin
PULL_DEPTH_FACTOR = 1.25     # pulled points end this many clearances inside the skin
HEIGHT_WARN_FRACTION = 0.10  # warn when the landmark spine implies another height
RESCALE_TOLERANCE = 1e-3     # template height kept when the spine lengths agree this well
STRAIGHT_TEMPLATE = {"cobb_deg": 0.05, "apex": "T8", "upper_end": "T5", "lower_end": "T12",
                     "convex_side": "right"}
RBF_KERNEL = "thin_plate_spline"


def _tangents(c):
    """Upward spine tangent at each centre: central differences, one-sided at T1 and L5."""
    t = np.empty_like(c)
    t[1:-1] = c[:-2] - c[2:]
    t[0], t[-1] = c[0] - c[1], c[-2] - c[-1]
    return t / np.linalg.norm(t, axis=1, keepdims=True)


def _frames(lateral, tangent):
    """Orthonormal frames (n,3,3), columns (lateral, tangent made orthogonal, lateral x tangent)."""
    l = lateral / np.linalg.norm(lateral, axis=1, keepdims=True)
    tp = tangent - np.einsum("ni,ni->n", tangent, l)[:, None] * l
    nt = np.linalg.norm(tp, axis=1)
    tp = tp / np.maximum(nt, 1e-300)[:, None]
    return np.stack([l, tp, np.cross(l, tp)], axis=-1), nt


def measured_curve(lm):
    """Main curve of the landmarks (same Cobb routine as the synthetic subjects)."""
    I = np.tile(np.eye(3), (_NV, 1, 1))
    return main_curve(I, lm.sup, lm.inf, lm.centres, lm.names)


def template_subject(subject, lm, source):
    """The subject dict the synthetic template is built from, and notes for provenance."""
    notes = {}
    tsub = {k: copy.deepcopy(v) for k, v in subject.items() if k != "geometry"}
    measured = measured_curve(lm)
    notes["measured_curve"] = measured
    if subject.get("curve") is not None:
        c = subject["curve"]
        keys = ("upper_end", "apex", "lower_end", "convex_side")
        if abs(c["cobb_deg"] - measured["cobb_deg"]) > 0.5 or any(c[k] != measured[k] for k in keys):
            log.warning("warning: %s: curve says %.2f deg %s-%s-%s %s, the landmarks measure %.2f deg %s-%s-%s %s; "
                        "the landmarks define the spine, the file's curve only the template and the design "
                        "heights", source, c["cobb_deg"], *(c[k] for k in keys), measured["cobb_deg"],
                        *(measured[k] for k in keys))
        notes["template_curve_from"] = "subject file"
    elif measured["apex"] is None or measured["cobb_deg"] < STRAIGHT_TEMPLATE["cobb_deg"]:
        tsub["curve"] = dict(STRAIGHT_TEMPLATE)
        notes["template_curve_from"] = "straight (no measurable curve in the landmarks)"
    else:
        tsub["curve"] = {k: measured[k] for k in ("cobb_deg", "apex", "upper_end", "lower_end", "convex_side")}
        tsub["curve"]["cobb_deg"] = min(tsub["curve"]["cobb_deg"], 89.0)
        notes["template_curve_from"] = "landmarks"
    notes["template_curve"] = dict(tsub["curve"])
    return tsub, notes


def _build(tsub, cfg, source):
    try:
        return build_anatomy(tsub, cfg)
    except ValueError as exc:
        raise InputError(source, "curve", f"cannot build the template: {exc}") from None


def fit_template(subject, cfg, lm, source):
    """Template anatomy scaled to the landmark spine length."""
    tsub, notes = template_subject(subject, lm, source)
    T = _build(tsub, cfg, source)
    ratio = polyline_length(lm.centres) / polyline_length(T.vertebra_centres)
    H = float(subject["height_cm"])
    if abs(ratio - 1.0) > HEIGHT_WARN_FRACTION:
        log.warning("warning: %s: the landmark spine (T1-L5 %.3f m) implies a height of %.0f cm, the "
                    "subject file says %.0f cm; the template is scaled to the landmarks", source,
                    polyline_length(lm.centres), H * ratio, H)
    if abs(ratio - 1.0) > RESCALE_TOLERANCE:
        tsub["height_cm"] = float(np.clip(H * ratio, 100.0, 230.0))
        T = _build(tsub, cfg, source)
    notes["template_height_cm"] = float(tsub["height_cm"])
    return T, notes


def vertebra_transforms(T, lm):
    """Per vertebra (Q_i, c_t_i, c_i): new pose p -> c_i + Q_i (p - c_t_i), new rotation Q_i R_t_i."""
    Rt = T.rest_rotation[:_NV]
    ct = T.vertebra_centres
    lat_t = np.einsum("nij,nj->ni", Rt, T.endplate_sup + T.endplate_inf)
    s = np.where(np.einsum("ni,ni->n", lm.sup, lm.inf) < 0, -1.0, 1.0)
    lat = lm.sup + s[:, None] * lm.inf
    lat *= np.where(np.einsum("ni,ni->n", lat, lat_t) < 0, -1.0, 1.0)[:, None]
    Ft, _ = _frames(lat_t, _tangents(ct))
    F, nt = _frames(lat, _tangents(lm.centres))
    for i in np.flatnonzero(nt < 0.3):
        raise InputError(lm.path, f"{lm.row(i)}, columns sup_*,inf_*",
                         "degenerate endplate direction: nearly parallel to the spine (the line through "
                         "the neighbouring centres); expected a lateral direction")
    Q = F @ np.transpose(Ft, (0, 2, 1))
    return Q, ct, lm.centres.copy()


def _rigid(Q, ct, c, i, p):
    return c[i] + (np.atleast_2d(p) - ct[i]) @ Q[i].T


def rigid_owner(T):
    """Vertebra whose rigid motion carries each sample point, -1 for the displacement field.

    A vertebra's own points, and the posterior part of each rib (behind the coronal plane of
    its vertebra's body centre): the synthetic builder rotates exactly that part rigidly
    with the vertebra (the rib hump, docs/anatomy.md step 7) while costal cartilage holds the
    front, so the front follows the field.
    """
    owner = np.where(T.sample_bone < _NV, T.sample_bone, -1)
    for b, name in enumerate(T.bone_names):
        if T.bone_kind[b] != "rib":
            continue
        k = int(name[3:].split("_")[0]) - 1
        m = T.sample_bone == b
        ant = (T.sample_points[m] - T.vertebra_centres[k]) @ T.rest_rotation[k][:, 2]
        owner[np.flatnonzero(m)[ant < 0.0]] = k
    return owner


def _spine_shift(T, c_new):
    """Displacement of the spine centre line as a function of the template height y.

    The S1 origin (pelvis) does not move: both frames put it at the origin (docs/design.md 3.2).
    """
    yt = np.concatenate([[0.0], T.vertebra_centres[::-1, 1]])
    dv = np.concatenate([[np.zeros(3)], (c_new - T.vertebra_centres)[::-1]])
    order = np.argsort(yt)
    yt, dv = yt[order], dv[order]
    return lambda y: np.stack([np.interp(y, yt, dv[:, k]) for k in range(3)], axis=-1)


def skin_correspondences(T, cfg, skin, shift):
    """Pairs of points (template skin, user skin) hit by the same horizontal ray.

    The rays start on the template's section axis (the centroid of each skin ring, at the
    ring heights; the end rings are moved a quarter level inward, off the flat caps), in
    n_around uniform directions; for the user's skin the ray origin is shifted with the
    spine (``shift``). Rays whose origin is outside the user's skin or that hit nothing are
    skipped. Returns (template points, user points, number skipped).
    """
    na, nl = cfg["skin"]["n_around"], cfg["skin"]["n_levels"]
    axis = T.skin_vertices[:na * nl].reshape(nl, na, 3).mean(axis=1)
    y = axis[:, 1].copy()
    y[0] += 0.25 * (y[1] - y[0])
    y[-1] -= 0.25 * (y[-1] - y[-2])
    ax = np.stack([np.interp(y, axis[:, 1], axis[:, 0]), y, np.interp(y, axis[:, 1], axis[:, 2])], 1)
    ang = 2.0 * np.pi * (np.arange(na) + 0.5) / na
    d = np.tile(np.stack([np.cos(ang), np.zeros(na), np.sin(ang)], 1), (nl, 1))
    o_t = np.repeat(ax, na, axis=0)
    o_u = o_t + shift(o_t[:, 1])
    t_t = ray_first_hit(o_t, d, T.skin_vertices, T.skin_faces)
    ok = np.isfinite(t_t) & inside(o_u, skin.vertices, skin.faces)
    t_u = np.full(len(o_u), np.nan)
    if ok.any():
        t_u[ok] = ray_first_hit(o_u[ok], d[ok], skin.vertices, skin.faces)
    ok &= np.isfinite(t_u)
    return (o_t + t_t[:, None] * d)[ok], (o_u + t_u[:, None] * d)[ok], int((~ok).sum())


def _pull_inside(P, bone, skin, clearance, names, source):
    """Move points outside or within `clearance` of the skin to PULL_DEPTH_FACTOR clearances inside.

    The points returned lie on the ``geometry.grid`` grid, checked there (``still``: those that
    stay outside or within the clearance)."""
    V, F = skin.vertices, skin.faces
    P = P.copy()
    moved = np.zeros(len(P), bool)
    pull_total = np.zeros(len(P))
    for _ in range(3):
        is_in = inside(P, V, F)
        q, d, face, _ = closest_points(P, V, F)
        bad = ~is_in | (d < clearance)
        if not bad.any():
            break
        fn = face_normals(V, F[face])
        fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-300)
        with np.errstate(invalid="ignore", divide="ignore"):
            n_in = np.where(is_in[:, None], P - q, q - P) / d[:, None]
        n_in = np.where((d > 1e-9)[:, None], n_in, -fn)
        target = q + PULL_DEPTH_FACTOR * clearance * n_in
        pull = np.linalg.norm(target - P, axis=1)
        pull_total[bad] += pull[bad]
        worst = int(np.argmax(np.where(bad, pull_total, -1.0)))
        if pull_total[worst] > MAX_PULL_M:
            where = "outside the skin" if not is_in[worst] else f"{d[worst] * 1000:.1f} mm under the skin"
            raise InputError(source, "geometry",
                             f"the fitted {names[bone[worst]]} lies {where} at "
                             f"{np.round(P[worst], 3).tolist()} m and would need a pull of "
                             f"{pull_total[worst] * 100:.1f} cm (limit {MAX_PULL_M * 100:g} cm): "
                             "do the landmarks and the skin belong to the same subject, frame and units?")
        P[bad] = target[bad]
        moved |= bad
    P = snap(P)  # the mesh's input: on the grid (geometry/grid.py)
    is_in = inside(P, V, F)
    _, d, _, _ = closest_points(P, V, F)
    still = ~is_in | (d < clearance)
    return P, moved, pull_total, still


class _VertebraMotion:
    """The rigid motions of the vertebrae, p -> c_i + Q_i (p - c_t_i), and the smooth field."""

    def __init__(self, Q, ct, c_new, field=None):
        self.Q, self.ct, self.c = Q, ct, c_new
        self.field = field

    def rigid(self, i, p):
        return _rigid(self.Q, self.ct, self.c, i, p)

    def warp(self, p):
        p = np.atleast_2d(p)
        return p + self.field(p)


def displacement_field(T, cfg, skin, motion, owner):
    """Thin-plate spline field through the rigidly carried samples, the vertebra centres and
    the skin correspondences. Returns (field, number of correspondences, rays missed)."""
    ct, c_new = motion.ct, motion.c
    src_v = np.concatenate([T.sample_points[owner == i] for i in range(_NV)] + [ct])
    dst_v = np.concatenate([motion.rigid(i, T.sample_points[owner == i]) for i in range(_NV)] + [c_new])
    shift = _spine_shift(T, c_new)
    sk_src, sk_dst, n_miss = skin_correspondences(T, cfg, skin, shift)
    X = np.concatenate([src_v, sk_src])
    D = np.concatenate([dst_v, sk_dst]) - X
    return RBFInterpolator(X, D, kernel=RBF_KERNEL, degree=1), len(sk_src), n_miss


def move_bones(T, motion):
    """Bone poses: vertebrae at the landmarks, ribs with their vertebra (origin at the head),
    the sternum with the field, the pelvis fixed (frame at the S1 origin). Returns (Tr, Rr)."""
    names, kinds = T.bone_names, T.bone_kind
    R_v = motion.Q @ T.rest_rotation[:_NV]
    Tr = T.rest_translation.copy()
    Rr = T.rest_rotation.copy()
    Tr[:_NV], Rr[:_NV] = motion.c, R_v
    for i in (i for i, k in enumerate(kinds) if k == "rib"):
        v = int(names[i][3:].split("_")[0]) - 1   # rib k hangs on vertebra T_k at its head
        Tr[i] = motion.rigid(v, T.rest_translation[i])[0]
        Rr[i] = R_v[v]
    st = kinds.index("sternum")
    Tr[st] = motion.warp(T.rest_translation[st])[0]
    return Tr, Rr


def move_joints(T, motion, Tr, Rr):
    """Anchors move with their bones, frames as the synthetic builder makes them."""
    R_v = Rr[:_NV]
    anc = T.joint_anchor.copy()
    frm = T.joint_frame.copy()
    for j, kind in enumerate(T.joint_kind):
        a, b = int(T.joint_bone_a[j]), int(T.joint_bone_b[j])
        if kind in ("intervertebral", "lumbosacral"):
            pa = motion.rigid(a, T.joint_anchor[j])[0]
            pb = motion.rigid(b, T.joint_anchor[j])[0] if b < _NV else T.joint_anchor[j]
            anc[j] = 0.5 * (pa + pb)
            Rl = R_v[b] if b < _NV else np.eye(3)
            frm[j] = orthonormalize(0.5 * (R_v[a] + Rl)).T
        elif kind == "costovertebral":  # the rib-neck frame turns with the vertebra (Q_a)
            anc[j] = Tr[b]
            frm[j] = T.joint_frame[j] @ motion.Q[a].T
        elif kind == "intercostal":     # between two ribs, each carried by its vertebra
            va, vb = (int(T.bone_names[i][3:].split("_")[0]) - 1 for i in (a, b))
            anc[j] = 0.5 * (motion.rigid(va, T.joint_anchor[j])[0] + motion.rigid(vb, T.joint_anchor[j])[0])
        else:  # costosternal
            anc[j] = motion.warp(T.joint_anchor[j])[0]
    return anc, frm


def keep_inside(P, pbone, skin, sa, names, kinds, source):
    """The skin is the scan: pull bone points inside, then keep bones apart (with warnings).

    Returns (points kept, their bones, pulled mask, pull lengths, still-too-close mask,
    number dropped for overlap); masks over the points given.
    """
    clearance = sa["min_skin_distance_m"]
    P, moved, pull, still = _pull_inside(P, pbone, skin, clearance, names, source)
    keep = ~still
    if moved.any():
        which = sorted({names[b] for b in pbone[moved]}, key=names.index)
        log.warning("warning: %s: pulled %d bone sample points (%s) up to %.1f mm inward to keep %.0f mm "
                    "inside the skin", source, int(moved.sum()),
                    ", ".join(which[:8]) + (", ..." if len(which) > 8 else ""),
                    float(pull[moved].max()) * 1000, clearance * 1000)
    if still.any():
        log.warning("warning: %s: dropped %d bone sample points that stay within %.0f mm of the skin",
                    source, int(still.sum()), clearance * 1000)
    kept = drop_close_pairs(P, pbone, sa["min_other_bone_distance_m"], keep)
    n_overlap = int((keep & ~kept).sum())
    if n_overlap:
        log.info("%s: dropped %d bone sample points closer than %.0f mm to another bone", source,
                 n_overlap, sa["min_other_bone_distance_m"] * 1000)
    P, pbone = P[kept], pbone[kept]
    empty = [names[b] for b in range(len(names)) if not (pbone == b).any() and kinds[b] != "pelvis"]
    if empty:
        log.warning("warning: %s: %s kept no sample points (held only by their joints)", source, ", ".join(empty))
    return P, pbone, moved, pull, still, n_overlap


def build_user_anatomy(subject, cfg, geometry, source="subject"):
    """The template anatomy morphed onto the user's landmarks and skin (see the module doc)."""
    lm, skin = geometry.landmarks, geometry.skin
    T, notes = fit_template(subject, cfg, lm, source)
    names, kinds = list(T.bone_names), list(T.bone_kind)
    motion = _VertebraMotion(*vertebra_transforms(T, lm))
    owner = rigid_owner(T)
    motion.field, n_corr, n_miss = displacement_field(T, cfg, skin, motion, owner)
    Tr, Rr = move_bones(T, motion)
    R_v = Rr[:_NV]
    P = T.sample_points.copy()
    for i in range(_NV):
        m = owner == i
        P[m] = motion.rigid(i, T.sample_points[m])
    P[owner < 0] = motion.warp(T.sample_points[owner < 0])
    displacement = np.linalg.norm(P - T.sample_points, axis=1)
    anc, frm = move_joints(T, motion, Tr, Rr)
    P, pbone, moved, pull, still, n_overlap = keep_inside(P, T.sample_bone.copy(), skin, cfg["samples"], names,
                                                          kinds, source)

    ep_sup = np.einsum("nji,nj->ni", R_v, lm.sup)   # R^T v: body-frame endplate directions
    ep_inf = np.einsum("nji,nj->ni", R_v, lm.inf)
    cobb, iu, il = cobb_angle(R_v, ep_sup, ep_inf)
    curve = subject.get("curve") or notes["template_curve"]
    info = dict(T.info or {})
    info.update({
        "template": notes, "n_skin_correspondences": int(n_corr), "n_skin_rays_missed": n_miss,
        "max_bone_displacement_m": float(displacement.max()),
        "n_points_pulled_inside": int(moved.sum()), "max_pull_m": float(pull[moved].max()) if moved.any() else 0.0,
        "n_dropped_skin_clearance_user": int(still.sum()), "n_dropped_bone_overlap_user": n_overlap,
        "skin_repairs": list(skin.repairs),
    })
    template = "{cobb_deg:.2f} deg {upper_end}-{apex}-{lower_end} {convex_side}".format(**notes["template_curve"])
    log.info("%s: template %s (%s), height %.1f cm; bones moved up to %.1f mm; %d skin correspondences",
             source, template, notes["template_curve_from"], notes["template_height_cm"],
             displacement.max() * 1000, n_corr)
    yv = motion.c[:, 1]
    landmarks_y = {"skin_bottom": float(skin.vertices[:, 1].min()), "skin_top": float(skin.vertices[:, 1].max()),
                   "apex": float(yv[VERTEBRAE.index(curve["apex"])]) if curve.get("apex") else float("nan"),
                   "upper_end": float(yv[iu]), "lower_end": float(yv[il])}
    return Anatomy(
        bone_names=names, bone_kind=kinds, rest_translation=Tr, rest_rotation=Rr,
        fixed=np.asarray(T.fixed).copy(), sample_points=P, sample_bone=pbone.astype(np.int64),
        spine_bone_index=np.arange(_NV), endplate_sup=ep_sup, endplate_inf=ep_inf,
        vertebra_centres=motion.c.copy(), skin_vertices=skin.vertices.copy(), skin_faces=skin.faces.copy(),
        joint_bone_a=T.joint_bone_a.copy(), joint_bone_b=T.joint_bone_b.copy(), joint_anchor=anc,
        joint_frame=frm, joint_k_translation=T.joint_k_translation.copy(),
        joint_k_rotation=T.joint_k_rotation.copy(), joint_kind=list(T.joint_kind),
        skin_level_y=None, landmarks_y=landmarks_y, cobb_deg=float(np.degrees(cobb)),
        cobb_ends=(VERTEBRAE[iu], VERTEBRAE[il]), apex=curve.get("apex") or "", info=info)
