"""The contact term in the engine (design/terms.ContactTerm; docs/contact.md): Taylor remainder rates
of its energy, gradient and exact Hessian in every variable — the skin nodes, the brace DoFs (through
the halves' frames), all DoFs together, the design p — on the coarse S1 mesh; its assembled Hessian
against dense per-point elements; the projected Hessian is PSD; the frame quantities do not depend
on p; the compiled fields against the numpy jets; path independence of the equilibrium; the C²
penalty."""
import h5py
import numpy as np
import pytest
from taylor import assert_taylor, taylor_rates, taylor_rates_vector

from brace_cli.brace import surface_kernel
from brace_cli.brace.design_map import DesignInterpolation
from brace_cli.brace.surface import half_frames
from brace_cli.design.objective import ReducedObjective
from brace_cli.mechanics.energies.gap_contact import element_arrays, frame_pullback, penalty
from brace_cli.mechanics.hessian import Dense, PlanRows
from brace_cli.mechanics.layout import State
from brace_cli.mechanics.sensitivity import energy_parameter_gradient, force_parameter_jacobian
from brace_cli.mechanics.system import System
from brace_cli.stages.engine import model_of


@pytest.fixture(scope="module")
def scene(coarse_s1):
    """(model, its contact alone as a System, the stored braced equilibrium)."""
    model = model_of(coarse_s1 / "sim.h5")
    with h5py.File(coarse_s1 / "sim.h5") as f:
        st = State(f["state/brace/dofs"][()], f["state/bones/translation"][()],
                   f["state/bones/rotation"][()], f["state/tissue/nodes"][()])
    csys = System(model.layout, model.Q, [model.contact], model.node_bone, model.node_local)
    return model, csys, st


def _active(ev):
    return [len(r["active"]) for r in ev.term_evals["contact"].info["halves"]]


def _direction(model, which, rng):
    """A DoF direction on the skin nodes, the brace DoFs or all (largest entry 1)."""
    L = model.layout
    d = np.zeros(L.n)
    if which in ("nodes", "all"):
        d[L.node_start:] = rng.normal(size=L.n - L.node_start)
    if which in ("brace", "all"):
        d[L.mapped_dofs] = rng.normal(size=L.n_mapped)
    return d / np.abs(d).max()


@pytest.mark.parametrize("which", ["nodes", "brace", "all"])
def test_energy_gradient_and_hessian_taylor_in_the_dofs(scene, which):
    """E(x ⊕ hd) − E − h gᵀd = O(h²) and g(x ⊕ hd) − g − h H d = O(h²) (exact Hessian, with the
    frame's geometric term) along skin-node, brace and mixed directions, at an equilibrium where
    points of both halves penetrate."""
    model, csys, st = scene
    ev = csys.evaluate(st, gradient=True, hessian=True, project=False)
    assert min(_active(ev)) > 10 and ev.energy > 0
    rng = np.random.default_rng({"nodes": 0, "brace": 1, "all": 2}[which])
    for _ in range(2):
        d = _direction(model, which, rng)
        x0 = np.zeros(model.layout.n)
        E = lambda x: csys.evaluate(csys.apply(st, x), gradient=False).energy  # noqa: E731
        g = lambda x: csys.evaluate(csys.apply(st, x), gradient=True).grad  # noqa: E731
        rp, r1 = taylor_rates(E, lambda x: ev.grad, x0, d, h0=1e-5, steps=11)  # plain rate 1 needs h ≪ |gᵀd|/|dᵀHd|
        assert_taylor(rp, r1, label=f"contact energy along {which}")
        Hd = ev.hessian @ d
        rp, r1 = taylor_rates_vector(g, lambda x, v: Hd, x0, d, h0=1e-5, steps=7)
        assert_taylor(rp, r1, label=f"contact gradient along {which}")


def test_design_derivatives_taylor(scene):
    """At a fixed state, W(p) with ∂W/∂p and g_x(p) with ∂g_x/∂p (the gap field and the window
    depend on p through the inverse design map), at p0 and at a general design."""
    model, csys, st = scene
    p0 = model.brace["design_initial"].astype(float)
    rng = np.random.default_rng(3)
    K = len(p0) // 2
    for p in (p0, p0 + np.r_[0.03 * rng.uniform(-1, 1, K), 0.006 * rng.uniform(-1, 1, K)]):
        dp = np.r_[0.05 * rng.standard_normal(K), 0.01 * rng.standard_normal(K)]

        def at(q, gradient):
            csys.set_parameters(q)
            return csys.evaluate(st, gradient=gradient)

        try:
            ev = at(p, True)
            dW = energy_parameter_gradient(csys, ev, ("contact",))
            Jp = force_parameter_jacobian(csys, ev)
            rp, r1 = taylor_rates(lambda q: at(q, False).energy, lambda q: dW, p, dp, h0=2e-3, steps=7)
            assert_taylor(rp, r1, label="W(p)")
            rp, r1 = taylor_rates_vector(lambda q: at(q, True).grad, lambda q, v: Jp @ v, p, dp, h0=2e-3, steps=7)
            assert_taylor(rp, r1, label="g_x(p)")
        finally:
            csys.set_parameters(p0)


def test_assembled_hessian_equals_dense_point_elements(scene, monkeypatch):
    """The exact Hessian assembled from node-pair Blocks and the frames' MappedCoupling equals the
    one of full 21 × 21 elements [n₀, n₁, n₂, o, u₁, u₂, u₃] per point (hessian.Dense, whose
    mapped slots go through the brace map's Jacobian per element)."""
    model, csys, st = scene
    c = model.contact
    ev = csys.evaluate(st, gradient=True)
    H = csys.hessian(ev, project=False).toarray()
    tev = ev.term_evals["contact"]

    def dense(tev, Y, state, project):
        out = []
        halves = c._halves(tev.info["geo"], 2, False, [r["active"] for r in tev.info["halves"]])
        for b, r in enumerate(halves):
            i = r["active"]
            el = element_arrays(r, c.bary[i])
            Q = np.concatenate([c.point_q[i], np.broadcast_to(c.frame_q[b], (len(i), 4))], axis=1)
            out.append(Dense(Q, el["H"], PlanRows(c.plan_key, c.tri[i])))
        return out

    monkeypatch.setattr(c, "hessian", dense)
    H_dense = csys.hessian(ev, project=False).toarray()
    assert tev is ev.term_evals["contact"]
    scale = np.abs(H).max()
    assert scale > 0
    np.testing.assert_allclose(H, H_dense, rtol=0, atol=1e-11 * scale)


def test_projected_hessian_is_psd(scene):
    """The Newton matrix's contact part (Gauss–Newton form with [∇²_ℓ E]₊, the frames' geometric
    term projected by the System) is positive semi-definite, the exact one is not."""
    model, csys, st = scene
    ev = csys.evaluate(st, gradient=True)
    L = model.layout
    skin = L.node_dof[np.arange(len(model.trunk.skin_vertices))]
    touched = np.r_[L.mapped_dofs, (skin[skin >= 0][:, None] + np.arange(3)).ravel()]  # brace and skin DoFs
    for project, sign in ((True, 1), (False, -1)):
        H = csys.hessian(ev, project=project).toarray()[np.ix_(touched, touched)]
        w = np.linalg.eigvalsh(H)
        if sign > 0:
            assert w.min() >= -1e-10 * w.max(), w[:3]
        else:
            assert w.min() < -1e-6 * w.max(), w[:3]


def test_frames_do_not_depend_on_the_design(scene):
    """The halves' frame quantities (o, u_1, u_2, u_3) are the hinge point moved and the halves'
    axes (surface.half_frames), whatever the design; only the strap ends move with p."""
    model, csys, st = scene
    bm = model.brace_map
    q = np.array([0.01, -0.02, 0.005, 0.03, -0.02, 0.04, 0.2])
    fr = bm.frame(q)
    for b, (side, o, u) in enumerate(half_frames(q, bm.hinge)):
        np.testing.assert_allclose(fr.X[bm.frame_index[b, 0]], o, atol=1e-15)
        np.testing.assert_allclose(fr.X[bm.frame_index[b, 1:]], u, atol=1e-15)
    J = fr.parameter_jacobian()
    assert np.all(J[bm.frame_index.ravel()] == 0)
    assert np.abs(J[:bm.n_design_points]).max() > 0
    # the directions' Jacobian has no translation part; the points' does
    Jq = fr.jacobian(bm.frame_index.ravel())
    assert np.all(Jq[1:4, :, :3] == 0) and np.array_equal(Jq[0, :, :3], np.eye(3))


def test_smoothed_penalty_is_c2_and_consistent():
    """ψ, ψ', ψ'' of the C² penalty: derivatives by central differences, continuity at 0 and −δ."""
    d = 5e-4
    phi = np.concatenate([np.linspace(-3e-3, -1e-6, 400), [-d, -d * (1 + 1e-9), -d * (1 - 1e-9)]])
    h = 1e-8
    p0, g0, k0 = penalty(phi, d)
    pp, gp, _ = penalty(phi + h, d)
    pm, gm, _ = penalty(phi - h, d)
    assert np.allclose((pp - pm) / (2 * h), g0, atol=1e-9)
    assert np.allclose((gp - gm) / (2 * h), k0, atol=1e-6)
    z = penalty(np.array([-1e-12]), d)
    assert abs(z[0][0]) < 1e-30 and abs(z[1][0]) < 1e-20 and abs(z[2][0]) < 1e-8
    quad = penalty(phi, 0.0)
    assert np.allclose(quad[0], 0.5 * phi ** 2)


@pytest.mark.parametrize("kind", ["rounded", "spline"])
def test_compiled_fields_equal_the_numpy_jets(scene, kind):
    """surface_kernel.fields (the compiled loop Newton uses; the design along the height
    evaluated in the loop for `rounded`, given as jets otherwise) equals BraceSurface.fields
    (generic numpy jets): the same points, φ and w with their ℓ-derivatives to 1e-12, at every
    order, active points only and all points with w > 0, at a general design."""
    model, csys, st = scene
    c = model.contact
    interp = DesignInterpolation(model.brace["heights"], kind)
    p = model.brace["design_initial"] + np.r_[0.03, -0.02, 0.01, 0.004, -0.006, 0.003]
    ell = c._geometry(csys.Q.values(st))["ell"]
    for order, active, compiled_kernel in ((0, False, True), (0, True, True), (1, True, True), (2, True, True),
                                           (2, True, False)):
        rows = slice(None) if compiled_kernel else slice(None, None, 8)  # the plain Python loop: fewer points
        ref = c.surface.fields(ell[rows], p, interp, c.sides[rows], order, False, active)
        got = surface_kernel.fields(c.surface, ell[rows], p, interp, c.sides[rows], order, active, compiled_kernel)
        assert np.array_equal(ref[0], got[0]) and len(ref[0]) > 100
        for A, B in zip(ref[1:], got[1:]):
            for q in range(order + 1):
                np.testing.assert_allclose(B[q], A[q], rtol=0, atol=1e-12 * np.abs(A[q]).max())


def test_frame_block_sums_equal_the_per_point_blocks(scene):
    """frame_pullback(sum_ff=True) (the frame's block summed before it is formed) is the sum of
    the per-point blocks."""
    rng = np.random.default_rng(4)
    n = 50
    e1, e2 = rng.normal(size=(n, 3)), rng.normal(size=(n, 3, 3))
    e2 = e2 + np.swapaxes(e2, 1, 2)
    x, o = rng.normal(size=(n, 3)), rng.normal(size=3)
    u = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    each = frame_pullback(e1, e2, x, o, u)
    summed = frame_pullback(e1, e2, x, o, u, sum_ff=True)
    np.testing.assert_allclose(summed["H_ff"], each["H_ff"].sum(0), rtol=0, atol=1e-12 * np.abs(each["H_ff"]).max())
    assert np.array_equal(summed["H_xf"], each["H_xf"])


def test_path_independence(coarse_s1):
    """One design solved from rest, from the initial design's equilibrium and from the
    equilibrium of a far design (a corner of the box) gives the same state to 1e-9 m and the
    same L to 1e-10 relative (no state but the DoFs: Newton at 1e-9 N)."""
    model = model_of(coarse_s1 / "brace.h5", overrides={"solver.tolerance_N": 1e-9})
    rf = ReducedObjective(model)
    eq = rf.equilibrium
    p0 = model.brace["design_initial"].astype(float)
    p = p0 + np.r_[0.05, -0.03, 0.02, 0.008, -0.006, 0.004]
    far = np.where(np.arange(6) % 2 == 0, model.brace["design_bounds"][:, 0], model.brace["design_bounds"][:, 1])
    starts = {"rest": model.rest_state()}
    starts["p0"] = eq.solve(p0, state=model.rest_state())[0]
    starts["far"] = eq.solve(far, state=model.rest_state())[0]
    out = {}
    for name, s0 in starts.items():
        s, info = eq.solve(p, state=s0)
        out[name] = (s, rf.value(s), info.iterations)
    s_ref, L_ref, _ = out["rest"]
    for name, (s, L, its) in out.items():
        dx = max(np.abs(s.x - s_ref.x).max(), np.abs(s.t - s_ref.t).max(), np.abs(s.q - s_ref.q).max())
        assert dx <= 1e-9, (name, dx)
        assert abs(L - L_ref) <= 1e-10 * abs(L_ref), (name, L, L_ref)
    assert out["p0"][2] < out["rest"][2]  # the start only saves iterations
