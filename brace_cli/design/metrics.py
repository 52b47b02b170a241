"""Clinical measures of an equilibrium for /metrics and the objective terms, each with its exact
derivative (docs/objective.md, "Clinical metrics").

* `SpineMeasures`: apical axial rotation, kyphosis, lordosis and trunk shift (anatomy/
  spine_metrics.py) as functions of a few quantities the scene carries (endplate frames of T4,
  T12, L1, L5, the apex's lateral axis, the T1 and S1 centres, the pelvis axes). Registered on
  the scene's `Quantities` when the model is built; `values(Y)` in radians and metres,
  `gradient(name, Y)` its quantity rows.
* `contact_sum`: Σ_k Σ_halves a_k f(w p) over the skin's contact points, f(s) = s the total
  force, f(s) = s^q for the p-norm of the pressure, with its gradient in quantity space and its
  partial in the design p (the design enters w and φ directly, the contact's frame quantities do
  not depend on it).
"""
import numpy as np

from brace_cli.anatomy.cobb import main_curve
from brace_cli.anatomy.spine_metrics import (
    axial_rotation,
    endplate_frames,
    lateral_axis,
    lateral_offset,
    sagittal_angle,
)
from brace_cli.io.config import VERTEBRAE
from brace_cli.mechanics.energies.gap_contact import contact_penalty, frame_pullback

#: the spine measures (internal units: rad, m) and the vertebrae they read
SPINE_MEASURES = ("apical_rotation", "kyphosis", "lordosis", "trunk_shift")
KYPHOSIS_LEVELS, LORDOSIS_LEVELS = ("T4", "T12"), ("L1", "L5")


class SpineMeasures:
    """The spine measures of a trunk, on the quantities of `Q` (registered here; call before
    `Q.finalize`). `apex`: the main curve's apical vertebra (`cobb.main_curve` at rest)."""

    def __init__(self, Q, trunk):
        names = list(trunk.spine_names)
        spine = np.asarray(trunk.spine_bone_index)
        sup, inf = np.asarray(trunk.endplate_sup, float), np.asarray(trunk.endplate_inf, float)
        R0, t0 = trunk.rest_rotation, trunk.rest_translation
        centres = t0[spine]
        main = main_curve(R0[spine], sup, inf, centres, names)
        apex = main["apex"] or names[(names.index(main["upper_end"]) + names.index(main["lower_end"])) // 2]
        self.apex = apex
        pelvis = trunk.bone_names.index("pelvis")
        q = {}

        def endplate(level, which):
            i = names.index(level)
            a, n = endplate_frames((sup if which == "sup" else inf)[i:i + 1])
            b = spine[i:i + 1]
            return Q.add_bone(b, n, vector=True)[0], Q.add_bone(b, a, vector=True)[0]

        q["T4"], q["T12"] = endplate("T4", "sup"), endplate("T12", "inf")
        q["L1"], q["L5"] = endplate("L1", "sup"), endplate("L5", "inf")
        ia = names.index(apex)
        q["apex"] = Q.add_bone(spine[ia:ia + 1], lateral_axis(sup[ia:ia + 1], inf[ia:ia + 1]), vector=True)[0]
        # pelvis axes: the world axes at rest, carried by the pelvis (local R0ᵀ e_i)
        P = Q.add_bone(np.full(3, pelvis), R0[pelvis].T, vector=True)
        q["Px"], q["Py"], q["Pz"] = P
        q["T1"] = Q.add_bone(spine[:1], np.zeros((1, 3)))[0]
        q["S1"] = Q.add_bone([pelvis], np.zeros((1, 3)))[0]  # the pelvis origin: the S1 endplate centre
        self.q = q

    @classmethod
    def of(cls, Q, trunk):
        """The measures of a trunk with the whole spine T1..L5 and the pelvis; None otherwise."""
        if "pelvis" not in trunk.bone_names or len(trunk.spine_bone_index) != len(VERTEBRAE):
            return None
        return cls(Q, trunk)

    def _parts(self, name, Y):
        """(value, [(quantity, gradient (3,))]) of one measure at quantity values Y."""
        q = self.q
        if name in ("kyphosis", "lordosis"):
            top, bottom = KYPHOSIS_LEVELS if name == "kyphosis" else LORDOSIS_LEVELS
            gt, dnt, dat, dpt = sagittal_angle(Y[q[top][0]], Y[q[top][1]], Y[q["Pz"]])
            gb, dnb, dab, dpb = sagittal_angle(Y[q[bottom][0]], Y[q[bottom][1]], Y[q["Pz"]])
            s = 1.0 if name == "kyphosis" else -1.0  # kyphosis γ(T4) − γ(T12), lordosis γ(L5) − γ(L1)
            return s * (gt - gb), [(q[top][0], s * dnt), (q[top][1], s * dat), (q[bottom][0], -s * dnb),
                                   (q[bottom][1], -s * dab), (q["Pz"], s * (dpt - dpb))]
        if name == "apical_rotation":
            v, dl, dx, dy, dz = axial_rotation(Y[q["apex"]], Y[q["Px"]], Y[q["Py"]], Y[q["Pz"]])
            return v, [(q["apex"], dl), (q["Px"], dx), (q["Py"], dy), (q["Pz"], dz)]
        if name == "trunk_shift":
            v, dt, db, dx = lateral_offset(Y[q["T1"]], Y[q["S1"]], Y[q["Px"]])
            return v, [(q["T1"], dt), (q["S1"], db), (q["Px"], dx)]
        raise KeyError(name)

    def values(self, Y):
        """{name: value} of every measure (rad, m) at quantity values Y."""
        return {name: self._parts(name, Y)[0] for name in SPINE_MEASURES}

    def value(self, name, Y):
        return self._parts(name, Y)[0]

    def gradient(self, name, Y):
        """(value, d/dY (n,3)) of one measure: dense quantity-space gradient."""
        v, parts = self._parts(name, Y)
        g = np.zeros_like(Y)
        for i, gi in parts:
            g[i] += gi
        return v, g


def contact_sum(contact, c_ev, f, gradient=False, design=False):
    """S = Σ_k Σ_halves a_k f(w p) over the skin's contact points of the contact term's evaluation
    `c_ev` (p = −k_c ψ'(φ) the penalty pressure, w the window; only points with w > 0 and φ < 0
    carry any). `f(s)` returns (f(s), f'(s)) elementwise, f(0) = 0.

    Returns S, and with `gradient` the quantity rows (idx, g (m,3)) of ∂S/∂y, with `design`
    ∂S/∂p (P,) at fixed DoFs. ∇_ℓ(w p) = p ∇w − k_c w ψ'' ∇φ (and ∂_p alike), pulled back to
    the skin nodes and the half's frame quantities by `frame_pullback`."""
    geo, halves = c_ev.info["geo"], c_ev.info["halves"]
    active = [r["active"] for r in halves]
    order = 1 if (gradient or design) else 0
    fields = contact._fields(geo, order, design, active)
    k_c, a = contact.k_c, contact.area
    S, parts, dp = 0.0, [], np.zeros(len(contact.p))
    for (o, u), (i, phi, w) in zip(geo["frames"], fields):
        _, dpsi, d2psi = contact_penalty(phi.v, contact.delta)
        p, dp_dphi = -k_c * dpsi, -k_c * d2psi
        fv, df = f(w.v * p)
        S += float(np.sum(a[i] * fv))
        c = (a[i] * df)[:, None]
        if gradient:
            e1 = c * (p[:, None] * w.d1 + (w.v * dp_dphi)[:, None] * phi.d1)
            pb = frame_pullback(e1, None, geo["x"][i], o, u)
            parts.append((pb["grad_x"], pb["grad_f"].sum(0)))
        if design:
            dp = dp + np.sum(c * (p[:, None] * w.p + (w.v * dp_dphi)[:, None] * phi.p), axis=0)
    out = [S]
    if gradient:
        out.append(contact._rows([{"active": i} for i, _, _ in fields], parts))
    if design:
        out.append(dp)
    return tuple(out) if len(out) > 1 else S


def power(q, unit):
    """f(s) = (s/unit)^q and f'(s), for `contact_sum` (the p-norm's integrand)."""
    def f(s):
        r = s / unit
        return r ** q, q * r ** (q - 1) / unit
    return f


def identity(s):
    """f(s) = s, f' = 1: `contact_sum` is then the total force."""
    return s, np.ones_like(s)
