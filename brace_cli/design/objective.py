"""The objective L = L_Cobb + λ L_contact (Eqs. 7–9) and its reduced functional L(p) with the
adjoint gradient (Eq. 15).

L_Cobb = (Ψ/Ψ0)², Ψ the Cobb angle with the end vertebrae held fixed during one evaluation;
L_contact = ∫ k_c² neg(φ)² dS̄ = 2 k_c W_contact, so L = (Ψ/Ψ0)² + λ 2 k_c W_contact
(`Objective.value`, the one place it is written).

Adjoint, with H = ∂²W/∂x² (exact, at the converged equilibrium; f = −∂W/∂x):
    H v = (∂L/∂x)ᵀ,     dL/dp = ∂L/∂p − vᵀ ∂²W/∂x∂p,
which is Eq. 15 with u = −v (mechanics/sensitivity.py). ∂L/∂p at fixed DoFs is that of the
contact term's energy (through the brace points, and any direct dependence on p).

`ReducedObjective` is the function of the design alone, pyadjoint style: `rf(p)` solves the
equilibrium at p and returns L; `rf.derivative()` is dL/dp there by the adjoint. At a given
equilibrium state: `value(state, ends)`, `gradient(state, ends)`, `metrics(state)`.
"""
import math

import numpy as np

from brace_cli.anatomy.cobb import cobb_angle, cobb_angle_fixed
from brace_cli.design.equilibrium import Equilibrium
from brace_cli.design.metrics import SPINE_MEASURES, contact_sum, identity, power
from brace_cli.design.objective_terms import configured_terms
from brace_cli.errors import InputError
from brace_cli.mechanics.sensitivity import adjoint_gradient, energy_parameter_gradient
from brace_cli.mechanics.sparse import sum_rows

CONTACT = "contact"  # the term whose energy L_contact measures
PRESSURE_UNIT = 1e3  # Pa: the p-norm's integrand (p/1 kPa)^q stays far from overflow
ENERGY_TERMS = ("tissue", "joints", "contact", "strap", "reg")  # written as metrics W_<name>_J


def objective_lambda(cfg):
    """λ from the paper's rule: 75% of the rest Cobb angle weighs as much as 250 N of force.

    (0.75)² = λ L_contact(F_ref), and a force F spread evenly over an area A has
    L_contact = ∫ p² dS = F²/A, so λ = 0.75² A / F²  (units 1/(Pa² m²)).
    """
    o = cfg["objective"]
    if o["lambda_per_Pa2_m2"] is not None:
        return float(o["lambda_per_Pa2_m2"])
    return o["reference_cobb_fraction"] ** 2 * o["reference_area_m2"] / o["reference_force_N"] ** 2


class Objective:
    """L = Σ_t ℓ_t(m_t) of one model (design/objective_terms.py): by default the paper's
    (Ψ/Ψ0)² + λ 2 k_c W_contact, Ψ0 its rest Cobb angle; `extra` terms (e.g. the Pareto stage's
    constraints) are added to those of `objective.terms`."""

    def __init__(self, model, extra=(), lam=None, terms=None):
        """`lam`: λ instead of the configuration's; `terms`: {name: {key: value}} over
        `objective.terms` (e.g. {"contact": {"weight": 0.0}})."""
        o = model.cfg["objective"]
        self.lam = objective_lambda(model.cfg) if lam is None else float(lam)
        self.k_c = float(model.cfg["contact"]["k_contact_N_per_m3"])
        self.contact_weight = self.lam * 2 * self.k_c  # ∂L/∂W_contact of the paper's L
        t = model.trunk
        self.psi0, _, _ = cobb_angle(t.rest_rotation[t.spine_bone_index], t.endplate_sup, t.endplate_inf)
        if math.degrees(self.psi0) < 1.0:
            source = model.source or t.subject.get("id", "subject")
            raise InputError(source, "subject curve.cobb_deg",
                             f"rest Cobb angle {math.degrees(self.psi0):.2f} deg is below 1 deg: nothing to correct")
        self.rest = model.rest_measures()
        self.pressure_order = float(o["pressure_norm"]["exponent"])
        self.pressure_area = float(o["pressure_norm"]["area_m2"])
        cfg_terms = {k: dict(v, **(terms or {}).get(k, {})) for k, v in o["terms"].items()}
        self.terms = configured_terms(cfg_terms, self.psi0, self.contact_weight, self.rest) + list(extra)
        self.measures = tuple(dict.fromkeys(t.measure for t in self.terms))

    def value(self, m):
        """L at the measures m (name -> value, internal units) of an evaluation."""
        return sum(t.fn(m[t.measure])[0] for t in self.terms)


class ReducedObjective:
    """L(p) = L(x(p), p), x(p) the equilibrium at design p, and dL/dp by the adjoint.

    `equilibrium` (design/equilibrium.Equilibrium) solves and caches; `objective` is the formula.
    """

    def __init__(self, model, settings=None, extra=(), lam=None, terms=None):
        self.model = model
        self.objective = Objective(model, extra, lam, terms)
        self.equilibrium = Equilibrium(model, settings)
        self.point = None  # (state, ends) of the last `__call__`

    # -- pyadjoint-style interface --------------------------------------------------------
    def __call__(self, p, start=None, continuation=True, evaluation=None):
        """L at design p: the equilibrium from `start` (default: the last one; `continuation`,
        `evaluation`: as `Equilibrium.solve`), end vertebrae chosen there (the pair of largest
        Cobb angle) and held for `derivative`."""
        state, _ = self.equilibrium.solve(p, state=start, continuation=continuation, evaluation=evaluation)
        self.point = (state, self.end_vertebrae(state))
        return self.value(*self.point)

    def derivative(self):
        """dL/dp at the design of the last call, by the adjoint."""
        return self.gradient(*self.point)[1]

    # -- at an equilibrium state of the current design -------------------------------------
    def end_vertebrae(self, state):
        """The indices (upper, lower) of the end vertebrae of the largest Cobb angle at `state`."""
        t = self.model.trunk
        return cobb_angle(state.R[t.spine_bone_index], t.endplate_sup, t.endplate_inf)[1:]

    def _cobb(self, ev, ends):
        """Ψ with the end vertebrae `ends`, and its derivatives by the two endplate directions."""
        m = self.model
        qs, qi = m.q_sup[ends[0]], m.q_inf[ends[1]]
        psi, dsup, dinf = cobb_angle_fixed(ev.Y[qs], ev.Y[qi])
        return psi, (qs, dsup), (qi, dinf)

    def value(self, state, ends=None):
        """L at an equilibrium; the end vertebrae default to the current maximising pair."""
        ends = self.end_vertebrae(state) if ends is None else ends
        ev = self.equilibrium.evaluation(state)
        return self.objective.value(self.measures(ev, ends, self.objective.measures))

    # -- the measures L reads (design/objective_terms.py), at an evaluation ----------------------
    def measures(self, ev, ends, names):
        """{name: value} (internal units) of the measures `names` at evaluation `ev`."""
        return {name: self._measure(ev, ends, name) for name in names}

    def contact_measure(self, c_ev, name, gradient=False, design=False):
        """The contact measure `name` at a contact evaluation `c_ev`: the total force (N,
        `force`) or the pressure p-norm P_q (Pa, `pressure_norm`), by `metrics.contact_sum`; with
        `gradient` also its quantity rows (index, ∂/∂y), with `design` its partial ∂/∂p at fixed
        DoFs (S = 0: P_q = 0 with zero derivatives)."""
        obj, c = self.objective, self.model.contact
        if name == "force":
            return contact_sum(c, c_ev, identity, gradient, design)
        q = obj.pressure_order
        out = contact_sum(c, c_ev, power(q, PRESSURE_UNIT), gradient, design)
        S = out[0] if isinstance(out, tuple) else out
        P = PRESSURE_UNIT * (S / obj.pressure_area) ** (1 / q) if S > 0 else 0.0
        if not isinstance(out, tuple):
            return P
        k = P / (q * S) if S > 0 else 0.0  # dP/dS
        rest = [(idx, None if g is None else k * g) for idx, g in out[1:2]] if gradient else []
        return (P, *rest, *([k * out[-1]] if design else []))

    def _measure(self, ev, ends, name):
        if name == "cobb":
            return self._cobb(ev, ends)[0]
        if name == "contact":
            return ev.energies.get(CONTACT, 0.0)
        if name in SPINE_MEASURES:
            return self.model.spine.value(name, ev.Y)
        c_ev = ev.term_evals.get(CONTACT)
        return 0.0 if c_ev is None else self.contact_measure(c_ev, name)

    def _add_gradient(self, ev, ends, name, slope, gLy, dLdp):
        """gLy += slope ∂m/∂y, dLdp += slope ∂m/∂p of measure `name` (in place)."""
        sysm = self.model.system
        if name == "cobb":
            _, (qs, dsup), (qi, dinf) = self._cobb(ev, ends)
            gLy[qs] += slope * dsup
            gLy[qi] += slope * dinf
            return
        if name in SPINE_MEASURES:
            gLy += slope * self.model.spine.gradient(name, ev.Y)[1]
            return
        c_ev = ev.term_evals.get(CONTACT)
        if c_ev is None:
            return
        if name == "contact":
            if c_ev.grad_index is not None and len(c_ev.grad_index):
                gLy += sum_rows(c_ev.grad_index, slope * c_ev.grad, len(gLy))
            if sysm.n_parameters:
                dLdp += slope * energy_parameter_gradient(sysm, ev, (CONTACT,))
            return
        _, (idx, g), dp = self.contact_measure(c_ev, name, gradient=True, design=sysm.n_parameters > 0)
        if g is not None and len(idx):
            gLy += sum_rows(idx, slope * g, len(gLy))
        dLdp += slope * dp

    def partials(self, ev, ends, terms=None):
        """(L, ∂L/∂y (nq,3), ∂L/∂p at fixed DoFs) of the objective's `terms` (default all) at
        evaluation `ev` with the end vertebrae `ends`."""
        terms = self.objective.terms if terms is None else terms
        m = self.measures(ev, ends, tuple(dict.fromkeys(t.measure for t in terms)))
        gLy = np.zeros_like(ev.gy)  # each measure through its quantities
        dLdp = np.zeros(self.model.system.n_parameters)
        slopes = {}
        for t in terms:
            slopes[t.measure] = slopes.get(t.measure, 0.0) + t.fn(m[t.measure])[1]
        for name, slope in slopes.items():
            self._add_gradient(ev, ends, name, slope, gLy, dLdp)
        return sum(t.fn(m[t.measure])[0] for t in terms), gLy, dLdp

    def gradient(self, state, ends=None, corrected=False):
        """(L, dL/dp) at an equilibrium `state` by the adjoint method; with `corrected`, L with
        the adjoint-weighted residual correction −vᵀg (mechanics/sensitivity.py): L at the exact
        equilibrium to second order in `state`'s residual g, where L(state) is off to first order."""
        ends = self.end_vertebrae(state) if ends is None else ends
        sysm = self.model.system
        ev = self.equilibrium.evaluation(state)
        L, gLy, dLdp = self.partials(ev, ends)
        if corrected:
            g, dL = adjoint_gradient(sysm, ev, gLy, dLdp, correction=True)
            return L + dL, g
        if sysm.n_parameters == 0:
            return L, np.zeros(0)
        return L, adjoint_gradient(sysm, ev, gLy, dLdp)

    def metrics(self, state):
        """Cobb angle (free end vertebrae), force, peak pressure, strap tension, energies,
        objective, the spine measures braced and at rest at a state: the /metrics attributes."""
        t = self.model.trunk
        psi, i, j = cobb_angle(state.R[t.spine_bone_index], t.endplate_sup, t.endplate_inf)
        ev = self.equilibrium.evaluation(state)  # total_force and pressure read this evaluation
        m = self.measures(ev, (i, j), self.objective.measures)
        out = {"cobb_rest_deg": math.degrees(self.objective.psi0), "cobb_deg": math.degrees(psi),
               "cobb_upper_end": t.spine_names[i], "cobb_lower_end": t.spine_names[j],
               "total_force_N": self.total_force(),
               "objective": self.objective.value(m),
               "residual_N": float(np.max(np.abs(ev.grad))) if ev.grad.size else 0.0}
        c = self.contact_record()
        if c is not None:
            out["peak_pressure_kPa"] = float(c["pressure_Pa"].max(initial=0.0)) / 1e3
            out["peak_pressure_pnorm_kPa"] = self.contact_measure(ev.term_evals[CONTACT], "pressure_norm") / 1e3
            out["strap_tension_N"] = float(self.model.strap.tensions(ev.Y).max(initial=0.0))
        for name in ENERGY_TERMS:
            out[f"W_{name}_J"] = float(ev.energies.get(name, 0.0))
        if self.model.spine is not None:
            braced = self.model.spine.values(ev.Y)
            for name, value in braced.items():
                unit, k = ("mm", 1e3) if name == "trunk_shift" else ("deg", 180 / math.pi)
                out[f"{name}_{unit}"] = k * value
                out[f"{name}_rest_{unit}"] = k * self.objective.rest[name]
        return out

    # -- the contact's results in the last equilibrium's (or metrics') evaluation -----------
    def _contact_eval(self):
        ev = self.equilibrium.last_evaluation
        return None if ev is None else ev.term_evals.get(CONTACT)

    def total_force(self):
        c = self._contact_eval()
        return 0.0 if c is None else self.model.contact.total_force(c)

    def contact_record(self):
        """The skin points' positions, areas, window and pressure (`ContactTerm.record`)."""
        c = self._contact_eval()
        return None if c is None else self.model.contact.record(c)
