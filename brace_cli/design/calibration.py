"""Per-patient stiffness: the flexibility tests' scenes and the least-squares fit of a scale.

The model's rest shape is the standing radiograph's and carries no load. The test scenes
(docs/personalisation.md; the pelvis fixed as in every scene, no brace):

* `side_bending`: the patient bends toward the convex side; a pure lateral moment on T1
  (`calibration.side_bending.lateral_moment_Nm`, 7.5 N·m: the moment whose in-vitro ranges of motion
  match in-vivo ones, the moment the model's joints are fitted at), signed so that it bends the
  trunk toward the convex side.
* `supine`: lying down removes the standing gravity, which the rest shape already contains; to
  first order the supine shape is the rest shape under each body segment's weight applied
  upward (+y): head, neck and arms (m_a g) on T1, the trunk from T1 to L5 (m_t g) spread evenly
  over the 17 vertebrae, the pelvis and legs on the fixed pelvis (no effect); m = BMI · height²
  with the segment fractions of `calibration.supine`. The table's antero-posterior support does
  not bend the spine in the frontal plane and is left out.

The measured quantity is the Cobb angle between the standing curve's end vertebrae (the
bending film is measured between the standing ends), signed: positive on the standing curve's
side, so an overcorrected (reversed) curve is negative and the fit is smooth through zero.

The fit: one common factor c on the scales `calibration.scales` (by default tissue and both
joint families: the trunk's stiffness). With one measured angle only one combination of
stiffnesses is identifiable; the fit keeps the listed families' ratios as built and finds
their common factor. scipy's `least_squares` on u = ln c, residual Ψ(c) − Ψ_measured (deg),
Jacobian c dΨ/dc from the adjoint (design/parameters.py).
"""
import math

import numpy as np
from scipy.optimize import least_squares

from brace_cli.anatomy.cobb import cobb_angle, cobb_angle_fixed, frontal_tilt, main_curve
from brace_cli.design.objective import ReducedObjective
from brace_cli.design.parameters import check_names, cobb_gradient_y, exact_factor, scale_force_jacobian, set_scales
from brace_cli.errors import ConvergenceError

N_VERTEBRAE = 17


def body_mass_kg(subject, test_cfg):
    """m = BMI · height² (kg) from the subject's height and the pipeline's BMI."""
    h = float(subject["height_cm"]) / 100.0
    return float(test_cfg["body_mass_index_kg_per_m2"]) * h * h


def supine_loads(trunk, test_cfg):
    """The supine scene's loads (scene.loads entries): the standing weights, upward (module doc)."""
    m = body_mass_kg(trunk.subject, test_cfg)
    g = float(test_cfg["gravity_m_per_s2"])
    above = test_cfg["above_T1_mass_fraction"] * m * g
    per_level = test_cfg["trunk_T1_L5_mass_fraction"] * m * g / N_VERTEBRAE
    loads = []
    for name in trunk.spine_names:
        f = per_level + (above if name == "T1" else 0.0)
        loads.append({"bone": name, "force_N": [0.0, float(f), 0.0], "moment_Nm": [0.0, 0.0, 0.0]})
    return loads


def convex_side(trunk):
    """The main curve's convex side (right | left) measured on the rest spine."""
    R = trunk.rest_rotation[trunk.spine_bone_index]
    c = trunk.rest_translation[trunk.spine_bone_index]
    return main_curve(R, trunk.endplate_sup, trunk.endplate_inf, c, trunk.spine_names)["convex_side"]


def side_bending_loads(trunk, test_cfg):
    """The side-bending scene's load: a pure moment about z (anterior) on T1 toward the convex
    side (+M_z bends the top toward −x, the patient's right)."""
    m = float(test_cfg["lateral_moment_Nm"]) * (1.0 if convex_side(trunk) == "right" else -1.0)
    return [{"bone": "T1", "force_N": [0.0, 0.0, 0.0], "moment_Nm": [0.0, 0.0, m]}]


TESTS = {"supine": supine_loads, "side_bending": side_bending_loads}


def flexibility_scene_config(cfg, trunk, test):
    """The configuration of the test scene `test`: `cfg` without the brace, with its loads."""
    comps = [c for c in cfg["scene"]["components"] if c != "brace"]
    loads = TESTS[test](trunk, cfg["calibration"][test])
    return dict(cfg, scene=dict(cfg["scene"], components=comps, loads=loads))


class FlexibilityScene:
    """Ψ(θ) of the test scene: the signed Cobb angle between the rest end vertebrae, and its
    derivative by the adjoint. `model`: the scene's design/scene.Model (no brace)."""

    def __init__(self, model):
        self.model = model
        self.rf = ReducedObjective(model)
        t = model.trunk
        _, i, j = cobb_angle(t.rest_rotation[t.spine_bone_index], t.endplate_sup, t.endplate_inf)
        self.ends = (i, j)
        self.sign = 1.0
        self.sign = math.copysign(1.0, self._signed_at(model.rest_state())[0])
        self.solves = 0

    def _signed_at(self, state):
        ev = self.rf.equilibrium.evaluation(state)
        m = self.model
        qs, qi = m.q_sup[self.ends[0]], m.q_inf[self.ends[1]]
        d = float(frontal_tilt(ev.Y[qs]) - frontal_tilt(ev.Y[qi]))
        return self.sign * d, ev

    def solve(self, scales):
        """The equilibrium at scales θ (name -> value), from the last one."""
        set_scales(self.model, scales)
        eq = self.rf.equilibrium
        eq._last = None  # the cached evaluation belongs to the previous scales
        state, _ = eq.solve()
        self.solves += 1
        return state

    def cobb(self, scales, names=(), gradient=False):
        """Ψ (deg, signed) at θ, and with `gradient` dΨ/dθ of `names` (deg per unit scale)."""
        state = self.solve(scales)
        psi, ev = self._signed_at(state)
        if not gradient:
            return math.degrees(psi), None
        _, gy = cobb_gradient_y(self.rf, ev, self.ends)
        m = self.model
        qs, qi = m.q_sup[self.ends[0]], m.q_inf[self.ends[1]]
        _, s = self._abs_sign(ev, qs, qi)
        gx = m.system.to_dofs(gy * (self.sign * s), ev.frame)
        lam = exact_factor(m, ev)(gx)
        return math.degrees(psi), np.degrees(-lam @ scale_force_jacobian(m, ev, names))

    @staticmethod
    def _abs_sign(ev, qs, qi):
        """(|d|, sign of d) of cobb_angle_fixed at the evaluation."""
        psi, _, _ = cobb_angle_fixed(ev.Y[qs], ev.Y[qi])
        d = float(frontal_tilt(ev.Y[qs]) - frontal_tilt(ev.Y[qi]))
        return psi, (-1.0 if d < 0 else 1.0)


def fit(scene, names, measured_deg, base, bounds, tol_deg, max_iterations):
    """Least-squares fit of one common factor c on the scales `names` (module doc): the test
    scene's Ψ(c · base) = measured. Returns a dict: factor, scales, calibrated_cobb_deg,
    residual_deg, iterations, evaluations, status, message, history (rows c, Ψ, dΨ/dc)."""
    names = check_names(names, "calibration.scales")
    base = {n: float(base.get(n, 1.0)) for n in names}
    history, cache = [], {}

    def at(u):
        key = float(u[0])
        if key not in cache:
            c = math.exp(key)
            try:
                psi, g = scene.cobb({n: c * base[n] for n in names}, names, gradient=True)
            except ConvergenceError as exc:
                raise ConvergenceError(f"calibration: no equilibrium of the test scene at the factor c = {c:.4g} "
                                       f"(toward {measured_deg:g} deg; {exc})") from None
            dpsi_dc = float(sum(g[k] * base[n] for k, n in enumerate(names)))
            cache[key] = (psi, dpsi_dc)
            history.append((c, psi, dpsi_dc))
        return cache[key]

    lo, hi = (math.log(b) for b in bounds)
    res = least_squares(lambda u: [at(u)[0] - measured_deg], [0.0], jac=lambda u: [[math.exp(u[0]) * at(u)[1]]],
                        bounds=([lo], [hi]), method="trf", xtol=1e-12, ftol=1e-12, gtol=1e-14,
                        max_nfev=max_iterations, x_scale=1.0)
    c = float(math.exp(res.x[0]))
    psi, _ = at(res.x)
    if abs(psi - measured_deg) > tol_deg:
        raise ConvergenceError(f"calibration: the test scene reaches {psi:.3f} deg at the bound c = {c:.4g} "
                               f"of calibration.bounds, the radiograph {measured_deg:.3f} deg "
                               f"(residual {psi - measured_deg:.3g} deg above calibration.tolerance_deg)")
    return {"factor": c, "scales": {n: c * base[n] for n in names}, "calibrated_cobb_deg": psi,
            "measured_cobb_deg": float(measured_deg), "residual_deg": psi - measured_deg,
            "iterations": int(res.nfev), "evaluations": len(history), "status": int(res.status),
            "message": str(res.message), "history": np.array(history, float).reshape(-1, 3)}
