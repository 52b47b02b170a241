"""Model-parameter scales θ and the first-order sensitivities of an equilibrium to them.

θ are multiplicative scales on stiffnesses the model takes from the literature
(docs/uncertainty.md): `tissue` (μ and λ of every tet together), `joints_intervertebral`
(the intervertebral and lumbosacral joints: both stiffnesses), `joints_costal` (every other
joint: the rib cage's), `contact` (k_c) and `strap` (k_strap, hence the strap pre-load: the
strap has zero rest length). θ = 1 is the model as built. Each scaled term's energy is linear
in its scale, W_t(x; θ_t) = θ_t W_t(x; 1), so at fixed DoFs

    ∂g_x/∂θ_t = g_x,t(x; θ_t) / θ_t

(the term's own DoF-space gradient, for a joint family only that family's rows). At an
equilibrium g_x(x(θ), θ) = 0 the implicit function theorem gives H dx/dθ = −∂g_x/∂θ, and for a
function Q(x) of the equilibrium, with H λ = ∂Q/∂x (the adjoint),

    dQ/dθ = ∂Q/∂θ − λᵀ ∂g_x/∂θ,

H the exact Hessian (one factorisation). `scale_force_jacobian` is ∂g_x/∂θ,
`cobb_scale_gradient` dΨ/dθ by the adjoint, `state_scale_sensitivity` dx/dθ (the direct form,
P back-substitutions) and `force_scale_gradient` dF/dθ of the contact force from it.
"""
import numpy as np

from brace_cli.errors import ConvergenceError
from brace_cli.mechanics.newton import CholmodNotPositiveDefiniteError, Factorizer
from brace_cli.mechanics.sparse import sum_rows

PARAMETERS = ("tissue", "joints_intervertebral", "joints_costal", "contact", "strap")
TERM_OF = dict(zip(PARAMETERS, ("tissue", "joints", "joints", "contact", "strap")))  # the scaled term
INTERVERTEBRAL_KINDS = ("intervertebral", "lumbosacral")


def check_names(names, source="scales"):
    """The names, checked to be among PARAMETERS (ValueError naming the first unknown)."""
    names = tuple(names)
    for n in names:
        if n not in PARAMETERS:
            raise ValueError(f"{source}: unknown parameter {n!r} (expected one of {', '.join(PARAMETERS)})")
    return names


def joint_family(trunk, name):
    """(nj,) bool: the joints of family `name` (joints_intervertebral | joints_costal)."""
    iv = np.isin(np.asarray(trunk.joint_kind, dtype=object), INTERVERTEBRAL_KINDS)
    return iv if name == "joints_intervertebral" else ~iv


def _term(model, name):
    for t in model.system.terms:
        if t.name == TERM_OF[name]:
            return t
    return None


def current_scales(model):
    """The scales the model is at (all 1 for a model never scaled)."""
    return dict(getattr(model, "scales", None) or dict.fromkeys(PARAMETERS, 1.0))


def set_scales(model, scales):
    """Move the model's terms to the scales θ (`scales`: name -> value; names not given keep
    their current value). Terms the scene lacks (no brace: no contact, no strap) are skipped.
    Invalidates nothing itself: solve afresh (a new `Equilibrium`, or `fresh` evaluations)."""
    theta = current_scales(model)
    for name, value in scales.items():
        check_names([name])
        if not (np.isfinite(value) and value > 0):
            raise ValueError(f"scale {name}: expected a positive number, got {value!r}")
        theta[name] = float(value)
    model.scales = theta
    for name in ("tissue", "contact", "strap"):
        t = _term(model, name)
        if t is not None:
            t.set_scale(theta[name])
    joints = _term(model, "joints_intervertebral")
    if joints is not None and len(model.trunk.joint_kind):
        iv = joint_family(model.trunk, "joints_intervertebral")
        joints.set_scale(np.where(iv, theta["joints_intervertebral"], theta["joints_costal"]))
    return theta


def _term_gy(model, ev, name):
    """The quantity-space gradient (Q.n,3) of the energy scaled by θ_name at evaluation `ev`."""
    n = model.system.Q.n
    tev = ev.term_evals.get(TERM_OF[name])
    if tev is None or tev.grad_index is None or not len(tev.grad_index):
        return np.zeros((n, 3))
    idx, g = np.asarray(tev.grad_index), np.asarray(tev.grad)
    if name.startswith("joints_"):
        keep = np.repeat(joint_family(model.trunk, name), len(idx) // max(len(model.trunk.joint_kind), 1))
        idx, g = idx[keep], g[keep]
    return sum_rows(idx, g, n)


def scale_force_jacobian(model, ev, names):
    """∂g_x/∂θ (n, P) at fixed DoFs from an evaluation `ev` with its gradient, for the scales
    `names` (module doc: each column is the scaled energy's gradient divided by its scale)."""
    theta = current_scales(model)
    sysm = model.system
    cols = [sysm.to_dofs(_term_gy(model, ev, n), ev.frame) / theta[n] for n in names]
    return np.stack(cols, axis=1) if cols else np.zeros((sysm.layout.n, 0))


def exact_factor(model, ev):
    """CHOLMOD factor of the exact Hessian at the evaluation (a fresh factorisation: the result
    depends on nothing solved before, so samples are reproducible in any order)."""
    H = model.system.hessian(ev, project=False)
    try:
        return Factorizer().factor(H)
    except CholmodNotPositiveDefiniteError as exc:
        raise ConvergenceError(f"sensitivity: exact Hessian not positive definite at the equilibrium ({exc})") \
            from None


def cobb_gradient_y(rf, ev, ends):
    """(Ψ, ∂Ψ/∂y (Q.n,3)): the Cobb angle (rad) with end vertebrae `ends` and its gradient."""
    psi, (qs, dsup), (qi, dinf) = rf._cobb(ev, ends)
    g = np.zeros_like(ev.gy)
    g[qs] += dsup
    g[qi] += dinf
    return psi, g


def cobb_scale_gradient(rf, state, names, ends=None):
    """(Ψ rad, dΨ/dθ (P,) rad): the Cobb angle of the equilibrium `state` of `rf`
    (design/objective.ReducedObjective) and its derivative by the adjoint, end vertebrae
    `ends` held (default: the pair of largest Cobb angle at `state`)."""
    model = rf.model
    ends = rf.end_vertebrae(state) if ends is None else ends
    ev = rf.equilibrium.evaluation(state)
    psi, gy = cobb_gradient_y(rf, ev, ends)
    lam = exact_factor(model, ev)(model.system.to_dofs(gy, ev.frame))
    return psi, -lam @ scale_force_jacobian(model, ev, names)


def state_scale_sensitivity(model, ev, names):
    """dx/dθ (n, P) at the equilibrium of evaluation `ev`: H dx/dθ = −∂g_x/∂θ."""
    return -exact_factor(model, ev)(scale_force_jacobian(model, ev, names))


def force_scale_gradient(rf, state, S, names):
    """dF/dθ (P,) of the total contact force at the equilibrium `state`, from dx/dθ `S`:
    ∂F/∂θ (F is linear in k_c: F/θ_contact for `contact`) plus ∂F/∂x · dx/dθ, with the exact
    ∂F/∂x of `design/metrics.contact_sum` (the pressure's derivative through the gap and the
    window, pulled back to the DoFs)."""
    model, sysm = rf.model, rf.model.system
    if model.contact is None:
        return np.zeros(len(names))
    theta = current_scales(model)
    ev = rf.equilibrium.evaluation(state)
    F0, (idx, g) = rf.contact_measure(ev.term_evals["contact"], "force", gradient=True)
    gy = np.zeros_like(ev.gy)
    if g is not None and len(idx):
        gy += sum_rows(idx, g, len(gy))
    out = sysm.to_dofs(gy, ev.frame) @ S
    for j, name in enumerate(names):
        if name == "contact":
            out[j] += F0 / theta["contact"]
    return out
