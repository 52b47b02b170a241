"""Derivatives with respect to the System's parameters p, and the adjoint of a function of an equilibrium.

W depends on p through the mapped points X(q; p) and, for terms that say so
(`Term.parameter_derivatives`), directly. At a fixed state (DoFs x), from an evaluation with
its gradient:

    ∂g_x/∂p = Jᵀ δg + (∂²X/∂q∂p)ᵀ g_X + Jᵀ ∂g_y/∂p|direct,   δg = H_e ∂X/∂p

(δg over the elements that touch mapped points: `Term.element_hessians`), and for a direction v,
vᵀ ∂²W/∂x∂p = Σ_b (δg_b · ∂X_b/∂p + g_b · ∂²X_b/∂q∂p v_q) + Σ_y (J v)_y · ∂g_y/∂p|direct,
with δg = H_e J_e v.

At an equilibrium g_x(x(p), p) = 0: dx/dp = −H⁻¹ ∂g_x/∂p (`state_sensitivity`), and for a
function L(x, p), with H v = (∂L/∂x)ᵀ (the adjoint), dL/dp = ∂L/∂p − vᵀ ∂²W/∂x∂p
(`adjoint_gradient`). H is the exact Hessian; the adjoint solve is conjugate gradients
preconditioned with the last factorisation (`newton.Factorizer.solve_near`), so it costs about
one assembly and a few back-substitutions.

A state x solved to a residual g ≠ 0 is one Newton step δ = −H⁻¹g from the equilibrium x*
(to second order), so L(x*) = L(x) + (∂L/∂x) δ + O(‖g‖²) = L(x) − vᵀg + O(‖g‖²): the adjoint-
weighted residual correction (Pierce & Giles 2000), free once v is known (`adjoint_gradient`
with `correction`), and for many outputs at once through δ (`state_sensitivity` with
`newton_step`).
"""
import numpy as np

from brace_cli.errors import ConvergenceError
from brace_cli.mechanics.newton import CholmodNotPositiveDefiniteError, Factorizer
from brace_cli.mechanics.sparse import sum_rows


def _element_hessians(system, ev):
    """(Qe, H_e): the exact element Hessians at evaluation `ev` of the terms whose elements
    touch the mapped points."""
    for term in system.terms:
        out = term.element_hessians(ev.term_evals[term.name])
        if out is not None and len(out[0]):
            yield out


def _direct(system, ev, names=None):
    """The terms' own `ParameterDerivatives` at evaluation `ev` (those of `names`, default all)."""
    for term in system.terms:
        if names is not None and term.name not in names:
            continue
        d = term.parameter_derivatives(ev.term_evals[term.name])
        if d is not None:
            yield d


def force_parameter_jacobian(system, ev):
    """∂g_x/∂p (n, P): how the DoF-space gradient at a fixed state changes with p, from an
    evaluation `ev` with its gradient. vᵀ force_parameter_jacobian = mixed_parameter_product(v)."""
    Q, fr, gy, P = system.Q, ev.frame, ev.gy, system.n_parameters
    if P == 0:
        return np.zeros((system.layout.n, 0))
    dg = np.zeros((Q.n, 3, P))
    m = Q.idx_mapped
    if fr.mapped is not None:
        dY = np.zeros((Q.n, 3, P))
        dY[m] = fr.mapped.parameter_jacobian()                 # (nm,3,P)
        for Qe, He in _element_hessians(system, ev):
            d = He @ dY[Qe].reshape(len(Qe), -1, P)            # (ne,3k,P)
            dg += sum_rows(Qe.ravel(), d.reshape(-1, 3, P), Q.n)
    for d in _direct(system, ev):
        if d.grad is not None and len(d.grad_index):
            dg += sum_rows(d.grad_index, d.grad, Q.n)
    M = np.stack([system.to_dofs(dg[:, :, j], fr) for j in range(P)], axis=1)
    if fr.mapped is not None:
        m0, nm = system.layout.mapped_dofs[0], system.layout.n_mapped
        M[m0:m0 + nm] += fr.mapped.parameter_mixed_matrix(gy[m])
    return M


def mixed_parameter_product(system, ev, v):
    """vᵀ ∂²W/∂x∂p = −vᵀ ∂f/∂p (P,) from an evaluation `ev` with its gradient."""
    Q, fr, gy, L = system.Q, ev.frame, ev.gy, system.layout
    dy = system.tangent(v, fr)                             # J v
    out = np.zeros(system.n_parameters)
    if fr.mapped is not None:
        dg = np.zeros_like(gy)
        for Qe, He in _element_hessians(system, ev):
            dge = np.einsum("eij,ej->ei", He, dy[Qe].reshape(len(Qe), -1)).reshape(len(Qe), -1, 3)
            dg += sum_rows(Qe.ravel(), dge.reshape(-1, 3), len(dg))
        m, m0 = Q.idx_mapped, L.mapped_dofs[0]
        out = fr.mapped.parameter_grad(dg[m]) + fr.mapped.parameter_mixed(gy[m], v[m0:m0 + L.n_mapped])
    for d in _direct(system, ev):
        if d.grad is not None and len(d.grad_index):
            out = out + np.einsum("mi,mip->p", dy[d.grad_index], d.grad)
    return out


def energy_parameter_gradient(system, ev, names):
    """∂W/∂p (P,) at fixed DoFs of the terms `names` (the others' energies excluded), from an
    evaluation `ev` with its gradient: through the mapped points, and the terms' direct part."""
    Q, fr = system.Q, ev.frame
    out = np.zeros(system.n_parameters)
    if fr.mapped is not None:
        g = np.zeros((Q.n, 3))
        for name in names:
            tev = ev.term_evals.get(name)
            if tev is not None and tev.grad_index is not None and len(tev.grad_index):
                g += sum_rows(tev.grad_index, tev.grad, Q.n)
        out = fr.mapped.parameter_grad(g[Q.idx_mapped])
    for d in _direct(system, ev, names):
        if d.energy is not None:
            out = out + d.energy
    return out


def _exact_hessian(system, ev):
    H = ev.exact_hessian
    if H is None:
        H = system.hessian(ev, project=False)
    if system.factorizer is None:
        system.factorizer = Factorizer()
    return H


def state_sensitivity(system, ev, newton_step=False):
    """dx/dp (n, P) at the equilibrium of evaluation `ev`: H dx/dp = −∂g/∂p, with the exact
    Hessian (one factorisation, P back-substitutions); with `newton_step` also δ = −H⁻¹g (n,),
    the step from ev's state to the equilibrium (module doc), in the same solve. Raises
    CholmodNotPositiveDefiniteError if H is not positive definite."""
    H = _exact_hessian(system, ev)
    F = system.factorizer.factor(H)
    J = force_parameter_jacobian(system, ev)
    if not newton_step:
        return -F(J)
    X = -F(np.column_stack([J, ev.grad]))
    return X[:, :-1], X[:, -1]


def adjoint_gradient(system, ev, gLy, dLdp, correction=False):
    """dL/dp (P,) of a function L(x, p) of the equilibrium of evaluation `ev`: gLy (nq,3) its
    quantity-space gradient ∂L/∂y, dLdp (P,) its partial ∂L/∂p at fixed DoFs. With
    `correction`: (dL/dp, −vᵀg), the second term L(x*) − L(x) to second order in ev's residual g
    (module doc)."""
    if system.n_parameters == 0 and not correction:
        return np.zeros(0)
    gLx = system.to_dofs(gLy, ev.frame)
    H = _exact_hessian(system, ev)
    try:
        v = system.factorizer.solve_near(H, gLx)
    except CholmodNotPositiveDefiniteError as exc:
        raise ConvergenceError(f"adjoint: exact Hessian not positive definite at the equilibrium ({exc})") from None
    g = dLdp - mixed_parameter_product(system, ev, v) if system.n_parameters else np.zeros(0)
    return (g, -float(v @ ev.grad)) if correction else g
