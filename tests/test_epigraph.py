"""The epigraph form of the Cobb angle's maximum (design/epigraph.py): the tilts and their
derivatives against closed forms and finite differences, the competing pairs, the direct
derivatives against the adjoint and against independent solves, and the optimiser against
L-BFGS-B where L is smooth (coarse S1, one curve)."""
import numpy as np
import pytest

from brace_cli.anatomy.cobb import tilts_and_gradients
from brace_cli.design.epigraph import EpigraphProblem, competing_pairs, conditioned, damped_bfgs
from brace_cli.design.objective import Objective, ReducedObjective
from brace_cli.design.optimization import REASONS, DesignProblem, cobb_form, optimize
from brace_cli.design.problem import adjoint_tolerance
from brace_cli.errors import InputError
from brace_cli.io.config import pipeline_defaults
from brace_cli.stages.engine import model_of


def test_tilts_and_gradients_closed_form():
    """α = atan(v_y/v_x) of hand-built directions, the gradient against central differences
    (rate 2); a direction perpendicular to the frontal plane is refused."""
    ang = np.radians([-40.0, -5.0, 0.0, 12.5, 60.0])
    V = np.stack([np.cos(ang), np.sin(ang), np.full(5, 0.3)], axis=1) * np.array([[2.0], [1.0], [0.5], [1.0], [3.0]])
    V[1] *= -1  # the endplate line has no orientation: v and −v give the same tilt
    a, G = tilts_and_gradients(V)
    assert np.allclose(a, ang, atol=1e-12)
    with pytest.raises(ValueError, match="perpendicular"):
        tilts_and_gradients(np.array([[0.0, 0.0, 1.0]]))
    d = np.random.default_rng(0).normal(size=V.shape)
    errs = []
    for h in (1e-3, 1e-4):
        fd = (tilts_and_gradients(V + h * d)[0] - tilts_and_gradients(V - h * d)[0]) / (2 * h)
        errs.append(np.max(np.abs(fd - np.einsum("ni,ni->n", G, d))))
    assert errs[1] < errs[0] / 50  # second-order remainder: 100x per decade


def test_competing_pairs_holds_the_largest_and_the_margin():
    a_sup = np.radians([10.0, 9.0, 2.0, -8.0])
    a_inf = np.radians([9.5, 1.0, -8.5, -7.0])
    i, j, s = competing_pairs(a_sup, a_inf, margin=0.1)
    psi = np.abs(a_sup[:, None] - a_inf[None, :])
    best = np.degrees(max(psi[r, c] for r in range(4) for c in range(r, 4)))
    assert best == pytest.approx(np.degrees(cobb_angle_from_tilts(a_sup, a_inf)))
    got = {(int(r), int(c)) for r, c in zip(i, j)}
    want = {(r, c) for r in range(4) for c in range(r, 4) if np.degrees(psi[r, c]) >= 0.9 * best}
    assert got == want and (0, 2) in got and all(r <= c for r, c in got)
    assert np.all(s == np.sign(a_sup[i] - a_inf[j]))


def cobb_angle_from_tilts(a_sup, a_inf):
    d = np.abs(a_sup[:, None] - a_inf[None, :])
    return max(d[r, c] for r in range(len(d)) for c in range(r, len(d)))


@pytest.fixture(scope="module")
def coarse_rf(coarse_s1):
    model = model_of(coarse_s1 / "brace.h5")
    rf = ReducedObjective(model)
    rf.equilibrium.settings.tolerance_N = 1e-8
    return rf


def _design(rf, frac=0.05, seed=1):
    b = rf.model.brace
    p0 = np.asarray(b["design_initial"], float)
    lo, hi = np.asarray(b["design_bounds"], float).T
    return p0 + frac * (hi - lo) * np.random.default_rng(seed).uniform(-1, 1, len(p0)), hi - lo


def test_direct_derivatives_match_the_adjoint_and_independent_solves(coarse_rf):
    """At an interior design: L_rest + ℓ(Ψ) with the largest pair, from the direct derivatives,
    equals L and the adjoint dL/dp; every output's derivative along a direction agrees with
    central differences of independent solves (1e-4 relative to the largest); the end
    vertebrae's tilts equal the Cobb angle."""
    rf = coarse_rf
    p, span = _design(rf)
    prob = EpigraphProblem(rf, "adjoint", predict=False)
    y, J = prob.evaluate(p)
    _, state, m, L, g = prob.last
    L_adj, g_adj = rf.gradient(state)
    nv = len(prob.q_sup)
    i, j = rf.end_vertebrae(state)
    psi = abs(y[1 + i] - y[1 + nv + j])
    assert np.degrees(psi) == pytest.approx(m["cobb_deg"], rel=1e-12)
    assert y[0] + prob.cobb_part(psi / prob.psi0)[0] == pytest.approx(L_adj, rel=1e-12)
    assert np.allclose(g, g_adj, rtol=0, atol=1e-7 * np.max(np.abs(g_adj)))
    d = np.random.default_rng(2).normal(size=len(p)) * 0.01 * span
    h = 1e-3
    yp, _ = EpigraphProblem(rf, "adjoint", predict=False).evaluate(p + h * d)
    ym, _ = EpigraphProblem(rf, "adjoint", predict=False).evaluate(p - h * d)
    fd, an = (yp - ym) / (2 * h), J @ d
    assert np.max(np.abs(fd - an)) <= 1e-4 * np.max(np.abs(an)), np.max(np.abs(fd - an)) / np.max(np.abs(an))
    assert np.any(np.abs(an[1:]) > 1e-3 * np.max(np.abs(an)))  # the tilts move with the design


def test_fd_outputs_match_the_direct_ones(coarse_rf):
    """With finite differences (Eq. 11, central) the same outputs' derivatives as the direct
    method, to the step's truncation."""
    rf = coarse_rf
    p, _ = _design(rf, seed=3)
    y, J = EpigraphProblem(rf, "adjoint", predict=False).evaluate(p)
    y_fd, J_fd = EpigraphProblem(rf, "fd", fd_eps=1e-5, fd_scheme="central", predict=False).evaluate(p)
    assert np.allclose(y_fd, y, rtol=0, atol=1e-9)
    assert np.max(np.abs(J_fd - J)) <= 1e-4 * np.max(np.abs(J)), np.max(np.abs(J_fd - J)) / np.max(np.abs(J))


def test_epigraph_reaches_the_lbfgsb_optimum_where_L_is_smooth(coarse_rf):
    """Coarse S1 has one curve: L is smooth near its optimum, where L-BFGS-B ends on the
    gradient. The epigraph form reaches an L no higher (to 1e-4), the same Cobb angle and force
    within 0.05° and 1 %, and its result is the iterate of least L in its history."""
    rf = coarse_rf
    b = rf.model.brace
    opt = dict(pipeline_defaults()["optimizer"])
    base = optimize(rf, b["design_initial"], b["design_bounds"], "adjoint", dict(opt, cobb="fixed_ends"))
    rf.equilibrium.start_from(rf.model.rest_state(), None)
    epi = optimize(rf, b["design_initial"], b["design_bounds"], "adjoint", dict(opt, cobb="epigraph"))
    assert base["reason"] == "gradient" and epi["reason"] in REASONS
    Lb, Le = base["last"][3], epi["last"][3]
    assert Le <= Lb + 1e-4 * abs(Lb), (Le, Lb)
    mb, me = base["last"][2], epi["last"][2]
    assert abs(me["cobb_deg"] - mb["cobb_deg"]) < 0.05
    assert abs(me["total_force_N"] - mb["total_force_N"]) < 0.01 * mb["total_force_N"]
    h = epi["history"]
    assert Le == pytest.approx(np.min(h[:, 0]), rel=1e-12) and h[-1, 0] == Le  # the last row is the result
    assert len(h) == epi["steps"] + 1 and h[-1, 5] == epi["evaluations"]
    assert h[-1, 3] == pytest.approx(np.linalg.norm(epi["last"][4]), rel=1e-14)
    assert epi["hess_inv"] is None and np.all(np.isfinite(h)) and h[-1, 6] < 0.1 * h[0, 6]
    assert epi["steps"] <= base["steps"] + 5, (epi["steps"], base["steps"])  # about L-BFGS-B's steps


def test_auto_is_the_epigraph_with_the_adjoint_and_lbfgsb_with_fd():
    assert pipeline_defaults()["optimizer"]["cobb"] == "auto"
    assert cobb_form({"cobb": "auto"}, "adjoint") == "epigraph" and cobb_form({"cobb": "auto"}, "fd") == "fixed_ends"
    assert cobb_form({"cobb": "epigraph"}, "fd") == "epigraph" and cobb_form({}, "adjoint") == "epigraph"


def test_stall_criterion_and_evaluation_cap_end_the_run(coarse_rf):
    """`epigraph_rtol` ends a run once L fell by less than rtol in each of 2 iterations (reason
    ftol, converged), `max_evaluations` once that many designs were evaluated; the history
    stays one row per step with the result last."""
    rf = coarse_rf
    b = rf.model.brace
    opt = dict(pipeline_defaults()["optimizer"], cobb="epigraph")
    full = optimize(rf, b["design_initial"], b["design_bounds"], "adjoint", opt)
    for extra, reason in (({"epigraph_rtol": 1e-3}, "ftol"), ({"max_evaluations": 4}, "max_evaluations")):
        rf.equilibrium.start_from(rf.model.rest_state(), None)
        r = optimize(rf, b["design_initial"], b["design_bounds"], "adjoint", dict(opt, **extra))
        h = r["history"]
        assert r["reason"] == reason and r["converged"] == (reason == "ftol")
        assert r["steps"] < full["steps"] and len(h) == r["steps"] + 1 and h[-1, 0] == r["last"][3]
        if reason == "ftol":  # stopped near the optimum: within a few rtol of the full run's L
            assert r["last"][3] <= full["last"][3] + 3e-3 * abs(full["last"][3])
        else:
            assert r["evaluations"] <= 5


def test_epigraph_refuses_a_cobb_term_that_decreases(coarse_rf):
    """The epigraph form equals min L only when the Cobb terms are nondecreasing in Ψ."""
    rf = coarse_rf
    b = rf.model.brace
    obj = rf.objective
    saved = list(obj.terms)
    try:
        t = next(t for t in obj.terms if t.measure == "cobb")
        t_bad = type(t)(t.name, t.measure, lambda m: (-m, -1.0))
        obj.terms = [t_bad if x is t else x for x in obj.terms]
        with pytest.raises(InputError, match="optimizer.cobb"):
            optimize(rf, b["design_initial"], b["design_bounds"], "adjoint",
                     dict(pipeline_defaults()["optimizer"], cobb="epigraph"))
    finally:
        obj.terms = saved
    assert isinstance(DesignProblem(rf), DesignProblem)


def test_damped_bfgs_secant_condition_and_positive_definiteness():
    """Powell's damped update: with positive curvature (sᵀy ≥ 0.2 sᵀBs) the new B meets the
    secant condition B s = y exactly; with negative curvature it stays symmetric positive
    definite and meets it for the damped r instead; on a quadratic, steps along n conjugate
    directions (exact line searches) recover its Hessian."""
    rng = np.random.default_rng(1)
    n = 5
    M = rng.normal(size=(n, n))
    A = M @ M.T + n * np.eye(n)
    B = np.eye(n)
    s = rng.normal(size=n)
    B1 = damped_bfgs(B, s, A @ s)
    assert np.allclose(B1 @ s, A @ s, rtol=1e-12) and np.allclose(B1, B1.T)
    B2 = damped_bfgs(B1, s, -A @ s)  # negative curvature: damped
    assert np.allclose(B2, B2.T) and np.min(np.linalg.eigvalsh(B2)) > 0
    assert s @ B2 @ s == pytest.approx(0.2 * (s @ B1 @ s), rel=1e-10)  # sᵀr = 0.2 sᵀBs
    # BFGS with exact line searches on ½ zᵀAz from z0: after n steps B = A
    z, B = rng.normal(size=n), np.eye(n)
    for _ in range(n):
        d = -np.linalg.solve(B, A @ z)
        step = -(d @ (A @ z)) / (d @ A @ d) * d
        B = damped_bfgs(B, step, A @ step)
        z = z + step
    assert np.allclose(B, A, rtol=1e-8, atol=1e-8)


def test_conditioned_keeps_a_metric_usable():
    """A metric that lost definiteness (round-off in many damped updates) or conditioning gets
    its eigenvalues raised to 1e-8 × the largest (or to an absolute floor), keeping its
    eigenvectors; a non-finite one is refused (None: the run falls back to SLSQP's identity)."""
    rng = np.random.default_rng(2)
    Q, _ = np.linalg.qr(rng.normal(size=(4, 4)))
    B = (Q * np.array([3.0, 1.0, 1e-12, -5e-10])) @ Q.T
    C = conditioned(B)
    w = np.linalg.eigvalsh(C)
    assert np.allclose(C, C.T) and w.min() == pytest.approx(3e-8, rel=1e-6) and w.max() == pytest.approx(3.0)
    assert np.allclose(C @ Q[:, :2], Q[:, :2] * [3.0, 1.0])
    np.linalg.cholesky(C)  # raises if not positive definite
    w = np.linalg.eigvalsh(conditioned(B, absolute=0.3))  # the carried metric's floor
    assert np.allclose(np.sort(w), [0.3, 0.3, 1.0, 3.0])
    assert conditioned(np.full((3, 3), np.nan)) is None and conditioned(-np.eye(3)) is None


def test_metric_carries_curvature_to_a_nearby_problem(coarse_rf):
    """The epigraph run's `metric` (its Lagrangian-Hessian estimate) is symmetric positive
    definite; the identity as `metric` (the box as linear constraints) reaches the run without
    one's optimum; a nearby λ's optimisation from the first optimum reaches the same L with the
    metric as without it, in no more evaluations (the Pareto continuation's use)."""
    rf = coarse_rf
    b, lam0 = rf.model.brace, rf.objective.lam
    opt = dict(pipeline_defaults()["optimizer"], cobb="epigraph")
    rf.equilibrium.start_from(rf.model.rest_state(), None)
    first = optimize(rf, b["design_initial"], b["design_bounds"], "adjoint", opt)
    B = first["metric"]
    assert B.shape == (len(first["p"]) + 1,) * 2 and np.allclose(B, B.T) and np.min(np.linalg.eigvalsh(B)) > 0
    assert not np.allclose(B, np.eye(len(B)))
    rf.equilibrium.start_from(rf.model.rest_state(), None)
    ident = optimize(rf, b["design_initial"], b["design_bounds"], "adjoint", opt, metric=np.eye(len(B)))
    assert ident["last"][3] == pytest.approx(first["last"][3], rel=1e-6)
    for bad_metric in (np.full_like(B, np.nan), np.eye(3)):  # not finite; the wrong shape
        rf.equilibrium.start_from(rf.model.rest_state(), None)
        bad = optimize(rf, b["design_initial"], b["design_bounds"], "adjoint", opt, metric=bad_metric)
        assert bad["last"][3] == first["last"][3] and bad["evaluations"] == first["evaluations"]
    p1, state1 = first["p"], first["last"][1]
    out = {}
    try:
        rf.objective = Objective(rf.model, lam=1.5 * lam0)
        for name, metric in (("without", None), ("with", B)):
            rf.equilibrium.start_from(state1, p1)
            out[name] = optimize(rf, p1, b["design_bounds"], "adjoint", dict(opt, epigraph_rtol=1e-4), metric=metric)
    finally:
        rf.objective = Objective(rf.model, lam=lam0)
    Lw, Lo = out["with"]["last"][3], out["without"]["last"][3]
    assert out["with"]["converged"] and abs(Lw - Lo) <= 3e-4 * abs(Lo), (Lw, Lo)
    assert out["with"]["evaluations"] <= out["without"]["evaluations"], \
        (out["with"]["evaluations"], out["without"]["evaluations"])


def test_outputs_corrected_for_the_residual_to_second_order(coarse_rf):
    """Near the equilibrium x* of a design (1e-10 N), at x = x* ⊕ ε d (d a random DoF direction,
    ε = 1e-6 and 1e-7): L corrected by the adjoint-weighted residual (−vᵀg) and the epigraph's
    outputs corrected by the Newton step (y + (∂y/∂x) δ) are off by O(ε²), the uncorrected ones
    by O(ε): the correction removes at least 99 % of the error, and its own error falls about a
    hundredfold with ε tenfold (rate 2)."""
    rf = coarse_rf
    p, _ = _design(rf, seed=4)
    eq = rf.equilibrium
    with adjoint_tolerance(rf, {"adjoint_tolerance_N": 1e-10}, "adjoint"):
        x_ref, _ = eq.solve(p, state=rf.model.rest_state())
    prob = EpigraphProblem(rf, "adjoint", predict=False)
    ends = rf.end_vertebrae(x_ref)
    L_ref, y_ref = rf.value(x_ref, ends), prob._outputs(x_ref)
    d = np.random.default_rng(5).normal(size=eq.evaluation(x_ref).grad.size)
    err = []
    for eps in (1e-6, 1e-7):
        x = rf.model.system.apply(x_ref, eps * d / np.max(np.abs(d)))
        L, L_c = rf.value(x, ends), rf.gradient(x, ends, corrected=True)[0]
        y, y_c = prob._outputs(x), prob._direct(x, ends)[0]
        e, e_c = abs(L - L_ref), abs(L_c - L_ref)
        ey, ey_c = np.max(np.abs(y - y_ref)), np.max(np.abs(y_c - y_ref))
        assert e > 1e-9 * abs(L_ref) and ey > 1e-9, (eps, e, ey)  # far enough to show anything
        assert e_c <= 1e-2 * e and ey_c <= 1e-2 * ey, (eps, e, e_c, ey, ey_c)
        err.append((e, e_c, ey, ey_c))
    (e1, c1, ey1, cy1), (e2, c2, ey2, cy2) = err
    assert 0.05 < e2 / e1 < 0.2 and 0.05 < ey2 / ey1 < 0.2, err  # first order uncorrected
    assert c2 / c1 < 0.02 and cy2 / cy1 < 0.02, err  # second order corrected


@pytest.mark.parametrize("cobb", ["epigraph", "fixed_ends"])
def test_adjoint_tolerance_keeps_the_optimum_with_fewer_iterations(coarse_rf, cobb):
    """The adjoint optimiser's solves at `adjoint_tolerance_N` 1e-4 N (L and the outputs
    corrected for the residual) end at the optimum of solves at 1e-8 N (L to 1e-6 relative, the
    same reason) in fewer Newton iterations; the equilibrium's own tolerance is back afterwards;
    the result's L is L at its design's exact equilibrium (1e-10 N) to 1e-11, the stored
    state's own L a hundred times farther."""
    rf = coarse_rf
    b, eq = rf.model.brace, rf.equilibrium
    opt = dict(pipeline_defaults()["optimizer"], cobb=cobb)
    out = {}
    for tol in (1e-8, 1e-4):
        eq.start_from(rf.model.rest_state(), None)
        n0 = eq.newton_iterations
        res = optimize(rf, b["design_initial"], b["design_bounds"], "adjoint", dict(opt, adjoint_tolerance_N=tol))
        assert eq.settings.tolerance_N == 1e-8 and 0 < eq.info.residual_N <= tol
        out[tol] = (res, eq.newton_iterations - n0)
    (tight, n_tight), (loose, n_loose) = out[1e-8], out[1e-4]
    assert loose["reason"] == tight["reason"] and loose["converged"]
    assert loose["last"][3] == pytest.approx(tight["last"][3], rel=1e-6)
    assert n_loose < n_tight, (n_loose, n_tight)
    # the loose result's L is its design's L at the exact equilibrium (corrected), its state's is not
    p, state = loose["last"][0], loose["last"][1]
    r = float(np.max(np.abs(eq.evaluation(state).grad)))
    L_state = rf.value(state, rf.end_vertebrae(state))
    with adjoint_tolerance(rf, {"adjoint_tolerance_N": 1e-10}, "adjoint"):
        exact = rf(p, start=state)
    assert loose["last"][3] == pytest.approx(exact, rel=1e-11)
    assert r > 1e-8 and abs(L_state - exact) > 1e2 * abs(loose["last"][3] - exact), (r, L_state, exact)
