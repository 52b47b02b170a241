"""Objective L = L_Cobb + λ L_contact (Eqs. 7–9) and its adjoint gradient (Eq. 15).

L_Cobb = (Ψ/Ψ0)², Ψ the Cobb angle with the end vertebrae held fixed during one evaluation;
L_contact = ∫ k_c² neg(φ)² dS̄ = 2 k_c W_contact.

Adjoint, with H = ∂²W/∂x² (exact, at the converged equilibrium; f = −∂W/∂x):
    H v = (∂L/∂x)ᵀ,     dL/dp = ∂L/∂p − vᵀ ∂²W/∂x∂p,
which is Eq. 15 with u = −v. W depends on p only through the brace points X(q, p), so
    vᵀ ∂²W/∂x∂p = Σ_b (δg_b · ∂X_b/∂p + g_b · ∂²X_b/∂q∂p v_q),
with g_b the point-space gradient at brace point b and δg_b its change along v
(δg = H_e J_e v for every element touching the brace).
"""
import math
import time

import numpy as np

from .cobb import cobb_angle, cobb_angle_fixed
from .errors import ConvergenceError, InputError
from .newton import SolverSettings, solve


def objective_lambda(cfg):
    """λ from the paper's rule: 75% of the rest Cobb angle weighs as much as 250 N of force.

    (0.75)² = λ L_contact(F_ref), and a force F spread evenly over an area A has
    L_contact = ∫ p² dS = F²/A, so λ = 0.75² A / F²  (units 1/(Pa² m²)).
    """
    o = cfg["objective"]
    if o["lambda_per_Pa2_m2"] is not None:
        return float(o["lambda_per_Pa2_m2"])
    return o["reference_cobb_fraction"] ** 2 * o["reference_area_m2"] / o["reference_force_N"] ** 2


class Evaluator:
    """Equilibrium solves and objective evaluations of one model, warm-started."""

    def __init__(self, model, settings=None, cobb_rest_deg=None):
        self.model = model
        self.settings = settings or SolverSettings.from_config(model.cfg["solver"])
        self.lam = objective_lambda(model.cfg)
        self.k_c = float(model.cfg["contact"]["k_contact_N_per_m3"])
        t = model.trunk
        R = t.rest_rotation[t.spine_bone_index]
        psi0, _, _ = cobb_angle(R, t.endplate_sup, t.endplate_inf)
        self.psi0 = psi0
        if math.degrees(psi0) < 1.0:
            source = getattr(model, "source", None) or t.subject.get("id", "subject")
            raise InputError(source, "subject curve.cobb_deg",
                             f"rest Cobb angle {math.degrees(psi0):.2f} deg is below 1 deg: nothing to correct")
        self.state = model.rest_state()
        self.solves = 0
        self.max_reassign = 12
        self.freeze_below_N = 1.0
        self.freeze_contacts = False
        self.newton_iterations = 0
        self.t_solve = 0.0

    # -- forward ---------------------------------------------------------------------------
    def equilibrium(self, p=None, state=None):
        if p is not None:
            self.model.set_design(p)
        t0 = time.perf_counter()
        state = self.state if state is None else state
        contact = getattr(self.model, "contact", None)
        iterations = 0
        refresh = None
        if contact is not None and self.freeze_contacts:
            contact = None  # keep the current assignments: the energy is one smooth function
        if contact is not None:  # far from equilibrium, follow the contacts at every iteration
            def refresh(s, residual):
                if residual <= self.freeze_below_N:
                    return False
                return contact.reassign(self.model.system.Q.update(s)[0]) > 0
        for outer in range(self.max_reassign + 1):
            if contact is not None:
                Y = self.model.system.Q.update(state)[0]
                changed = contact.reassign(Y)
                if outer > 0 and changed == 0:
                    break
            state, info = solve(self.model.system, state, self.settings, refresh=refresh)
            iterations += info.iterations
            if contact is None:
                break
        else:
            raise ConvergenceError(f"contact assignments still changing after {self.max_reassign} "
                                   f"re-solves ({changed} points moved to another tetrahedron)")
        info.iterations = iterations
        self.t_solve += time.perf_counter() - t0
        self.solves += 1
        self.newton_iterations += info.iterations
        self.state, self.info = state, info
        return state, info

    def metrics(self, state):
        """Cobb angle (free end vertebrae), force, energies, objective at a state."""
        m = self.model
        t = m.trunk
        R = state.R[t.spine_bone_index]
        psi, i, j = cobb_angle(R, t.endplate_sup, t.endplate_inf)
        ev = m.system.evaluate(state, gradient=True)
        terms = ev["terms"]
        W_contact = terms.get("contact", 0.0)
        out = {"cobb_rest_deg": math.degrees(self.psi0), "cobb_deg": math.degrees(psi),
               "cobb_upper_end": t.spine_names[i], "cobb_lower_end": t.spine_names[j],
               "total_force_N": self.total_force(),
               "objective": (psi / self.psi0) ** 2 + self.lam * 2 * self.k_c * W_contact,
               "residual_N": float(np.max(np.abs(ev["grad"]))) if ev["grad"].size else 0.0}
        for name in ("tissue", "joints", "contact", "strap", "reg"):
            out[f"W_{name}_J"] = float(terms.get(name, 0.0))
        out["_ends"] = (i, j)
        return out

    def total_force(self):
        c = getattr(self.model, "contact", None)
        if c is None or c.last is None:
            return 0.0
        return float(c.last["total_force"])

    def pressure(self):
        c = self.model.contact
        return np.asarray(c.last["pressure"]) if c.last is not None else None

    # -- objective and gradient ------------------------------------------------------------
    def objective(self, state, ends=None):
        """L at an equilibrium; the end vertebrae default to the current maximising pair."""
        m = self.model
        t = m.trunk
        if ends is None:
            ends = cobb_angle(state.R[t.spine_bone_index], t.endplate_sup, t.endplate_inf)[1:]
        ev = m.system.evaluate(state, gradient=False)
        Y = ev["Y"]
        psi = cobb_angle_fixed(Y[m.q_sup[ends[0]]], Y[m.q_inf[ends[1]]])[0]
        return (psi / self.psi0) ** 2 + self.lam * 2 * self.k_c * ev["terms"].get("contact", 0.0), ends

    def gradient(self, state, ends=None):
        """(L, dL/dp) at an equilibrium `state` by the adjoint method."""
        m = self.model
        sysm = m.system
        t = m.trunk
        if ends is None:
            ends = cobb_angle(state.R[t.spine_bone_index], t.endplate_sup, t.endplate_inf)[1:]
        ev = sysm.evaluate(state, gradient=True, hessian=True, project=False, keep=True)
        Y, J, gy = ev["Y"], ev["J"], ev["gy"]
        # ∂L/∂y: Cobb through the two end-vertebra endplate vectors, contact through W_contact
        qs, qi = m.q_sup[ends[0]], m.q_inf[ends[1]]
        psi, dsup, dinf = cobb_angle_fixed(Y[qs], Y[qi])
        dL_dpsi = 2 * psi / self.psi0 ** 2
        gLy = np.zeros_like(gy)
        gLy[qs] += dL_dpsi * dsup
        gLy[qi] += dL_dpsi * dinf
        c_ev = ev["evals"].get("contact")
        wc = self.lam * 2 * self.k_c
        if c_ev is not None and c_ev.grad_index is not None:
            np.add.at(gLy, c_ev.grad_index, wc * c_ev.grad)
        gLx = sysm.to_dofs(gLy, J)
        L = (psi / self.psi0) ** 2 + wc * ev["terms"].get("contact", 0.0)
        if not m.with_brace:
            return L, np.zeros(0)
        try:
            F = sysm.factorizer.factor(ev["hessian"])
        except Exception as exc:
            raise ConvergenceError(f"adjoint: exact Hessian not positive definite at the equilibrium ({exc})") from None
        v = F(gLx)
        brace = ev["brace"]
        b = m.Q.idx_brace
        # ∂L/∂p (contact depends on p directly through the brace points)
        gcy = np.zeros_like(gy)
        if c_ev is not None and c_ev.grad_index is not None:
            np.add.at(gcy, c_ev.grad_index, c_ev.grad)
        dLdp = wc * np.einsum("ni,nip->p", gcy[b], brace["dX_dp"])
        mixed = design_mixed(m, ev, v)
        return L, dLdp - mixed


def design_mixed(model, ev, v):
    """vᵀ ∂²W/∂x∂p = −vᵀ ∂f/∂p from a `keep=True, hessian=True` evaluation `ev`.

    Σ_b δg_b·∂X_b/∂p + g_b·(∂²X_b/∂q∂p v_q), δg = H_e J_e v over the elements that touch
    the brace (contact, strap): W depends on p only through the brace points X_b.
    """
    Q = model.Q
    J, gy, brace = ev["J"], ev["gy"], ev["brace"]
    keep = Q.dofs >= 0
    dy = np.where(keep[:, None, :], J * v[np.where(keep, Q.dofs, 0)][:, None, :], 0.0).sum(axis=2)
    dg = np.zeros_like(gy)
    for name in ("contact", "strap"):
        e = ev["evals"].get(name)
        if e is None or e.info.get("H_e") is None or len(e.info["Qe"]) == 0:
            continue
        Qe, He = e.info["Qe"], e.info["H_e"]
        dge = np.einsum("eij,ej->ei", He, dy[Qe].reshape(len(Qe), -1)).reshape(len(Qe), -1, 3)
        np.add.at(dg, Qe, dge)
    b = Q.idx_brace
    return np.einsum("ni,nip->p", dg[b], brace["dX_dp"]) + \
        np.einsum("ni,nimp,m->p", gy[b], brace["d2X_dqdp"], v[:7])
