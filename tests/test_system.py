"""Assembly through the chain rule: total energy, gradient and Hessian in DoF space."""
import h5py
import numpy as np
import pytest
import scipy.sparse as sp
from taylor import assert_taylor, taylor_rates_vector
from toy import toy_config, toy_trunk

from brace_cli.design.scene import Model
from brace_cli.design.terms import JointTerm, RegTerm, StrapTerm, TissueTerm
from brace_cli.mechanics.energies.tissue_hessian import UPPER, element_hessian_blocks
from brace_cli.mechanics.hessian import Blocks, MappedCoupling, Scatter
from brace_cli.mechanics.layout import FreeNodes, Layout, MappedBody, RigidBodies, State
from brace_cli.mechanics.newton import SolverSettings, solve
from brace_cli.mechanics.pattern import Pattern
from brace_cli.mechanics.quantities import Quantities
from brace_cli.mechanics.sensitivity import force_parameter_jacobian
from brace_cli.mechanics.system import System
from brace_cli.stages.engine import model_of


def perturbed(model, rng, scale=0.01):
    s = model.rest_state()
    dx = rng.normal(size=model.layout.n) * scale
    return model.system.apply(s, dx)


def energy_remainders(system, state, d, order, hs):
    ev = system.evaluate(state, gradient=True, hessian=order >= 2, project=False)
    E0, g = ev.energy, ev.grad
    Hd = ev.hessian @ d if order >= 2 else None
    out = []
    for h in hs:
        E = system.evaluate(system.apply(state, h * d), gradient=False).energy
        r = E - E0 - h * g @ d
        if order >= 2:
            r -= 0.5 * h * h * d @ Hd
        out.append(abs(r))
    return np.array(out)


@pytest.fixture(scope="module")
def model():
    return Model(toy_trunk(), toy_config())


def test_toy_layout_counts(model):
    L = model.layout
    assert L.n_mapped == 0
    assert L.bone_free.sum() == 2
    assert L.n == 12 + 3 * int((model.node_bone < 0).sum())


@pytest.mark.parametrize("order,rate", [(1, 2.0), (2, 3.0)])
def test_energy_taylor_in_dof_space(model, order, rate):
    """E(x ⊕ h d) − E − h gᵀd = O(h²); minus ½h² dᵀHd = O(h³): chart, chain rule, geometric term."""
    rng = np.random.default_rng(1)
    state = perturbed(model, rng)
    hs = 1e-3 * 0.5 ** np.arange(6)
    for direction in range(3):
        d = rng.normal(size=model.layout.n)
        if direction == 2:  # the gradient direction
            d = model.system.evaluate(state).grad
            d /= np.abs(d).max()
        rem = energy_remainders(model.system, state, d, order, hs)
        rates = np.log2(rem[:-1] / rem[1:])
        assert np.median(rates) == pytest.approx(rate, abs=0.15), (rem, rates)


def test_rotation_only_direction(model):
    """A pure bone-rotation direction (where only the geometric term and -[w]x act): O(h³)."""
    rng = np.random.default_rng(2)
    state = perturbed(model, rng, 0.01)
    sysm = model.system
    d = np.zeros(model.layout.n)
    b = model.layout.bone_dof[1]
    d[b + 3:b + 6] = rng.normal(size=3)
    hs = 1e-3 * 0.5 ** np.arange(5)
    rem = energy_remainders(sysm, state, d, 2, hs)
    assert np.median(np.log2(rem[:-1] / rem[1:])) == pytest.approx(3.0, abs=0.15)


def convergence_orders(residuals, floor):
    """Observed orders q_k = log(r_{k+1}/r_k) / log(r_k/r_{k-1}) over the residuals above `floor`
    (q = 1 linear, q = 2 quadratic)."""
    r = np.asarray(residuals, float)
    r = r[r > floor]
    return np.log(r[2:] / r[1:-1]) / np.log(r[1:-1] / r[:-2])


# Round-off floor of a force residual: machine epsilon x ~1e3 summed terms x the 30 N load ≈ 7e-12 N.
RESIDUAL_FLOOR_N = 1e-11


def test_newton_converges_quadratically(model):
    """Exact Newton: every observed order q = log(r_{k+1}/r_k)/log(r_k/r_{k-1}) above the round-off
    floor is at least 1.8 (quadratic is 2; linear convergence, whatever its rate, gives q ≈ 1).
    The negative control, the PSD-projected Hessian only, converges linearly and shows it.
    (30 N, so that three residuals lie above the floor before convergence.)"""
    cfg_loads = toy_config(loads=[{"bone": "B", "force_N": [30.0, 0.0, 0.0]}])
    m = Model(toy_trunk(), cfg_loads)
    state, info = solve(m.system, m.rest_state(), SolverSettings(tolerance_N=1e-9, exact_below_N=100.0))
    assert info.converged and info.residual_N <= 1e-9
    r = np.array(info.residuals)
    # once in the quadratic regime each residual is below C r_prev^2 (ratios shrink fast)
    tail = r[-4:]
    assert tail[-1] < 1e-3 * tail[-3], r
    q = convergence_orders(r, RESIDUAL_FLOOR_N)
    assert len(q) >= 2 and np.all(q >= 1.8), (r, q)
    assert state.t[2, 0] > 0  # the load pushes B toward +x
    _, lin = solve(m.system, m.rest_state(), SolverSettings(tolerance_N=1e-9, exact_below_N=0.0, max_iterations=100))
    q_lin = convergence_orders(lin.residuals, RESIDUAL_FLOOR_N)
    assert lin.converged and len(lin.residuals) > len(r) and q_lin.min() < 1.2, (lin.residuals, q_lin)


def _pattern_inputs(monkeypatch, build):
    """The (n, groups, segments) every Assembler passed to Pattern.from_blocks while `build` ran."""
    seen, orig = [], Pattern.from_blocks.__func__

    def spy(cls, n, starts, segments):
        seen.append((n, starts, segments))
        return orig(cls, n, starts, segments)
    monkeypatch.setattr(Pattern, "from_blocks", classmethod(spy))
    build()
    monkeypatch.undo()
    return seen


def _assert_same_as_general(n, starts, segments):
    """The group-pair construction gives the general one's pattern and positions, bit for bit."""
    P, pos = Pattern.from_blocks(n, starts, segments)
    Pg = Pattern(n, np.concatenate([np.ravel(r) for r, _ in segments]),
                 np.concatenate([np.ravel(c) for _, c in segments]))
    assert P.nnz == Pg.nnz and P.indptr.dtype == Pg.indptr.dtype and P.indices.dtype == Pg.indices.dtype
    assert np.array_equal(P.indptr, Pg.indptr) and np.array_equal(P.indices, Pg.indices)
    assert np.array_equal(P.keys, Pg.keys)
    for (r, c), p in zip(segments, pos):
        assert np.array_equal(p, Pg.locate(r, c))


def test_block_pattern_equals_general_toy(model, monkeypatch):
    """Bones (6-DoF groups, their θθ sub-blocks) and free nodes."""
    seen = _pattern_inputs(monkeypatch, lambda: Model(toy_trunk(), toy_config()))
    assert seen
    for args in seen:
        _assert_same_as_general(*args)


def test_block_pattern_equals_general_braced(coarse_s1, monkeypatch):
    """The braced trunk: the brace's dense rows, bones, contact layer."""
    def build():
        model_of(coarse_s1 / "brace.h5")
    seen = _pattern_inputs(monkeypatch, build)
    assert seen and seen[0][0] > 7
    for args in seen:
        _assert_same_as_general(*args)


def test_block_pattern_partial_blocks_and_fallback():
    """Partial group blocks (a lone diagonal, one entry), empty segments, and inputs outside the
    group structure (a row crossing groups: the general construction) give the general result."""
    starts = np.array([0, 7, 13, 16, 19])   # brace 7, a bone 6, three nodes
    n = 22
    rng = np.random.default_rng(0)
    segs = [(np.arange(n)[:, None], np.arange(n)[:, None]),               # the diagonal
            (np.array([[8, 8, 9, 9]]), np.array([[10, 11, 10, 11]])),     # part of the bone block
            (np.array([[14]]), np.array([[20]])), (np.array([[20]]), np.array([[14]])),
            (np.zeros((0, 9), int), np.zeros((0, 9), int)),
            (np.broadcast_to(np.arange(7), (n, 7)), np.broadcast_to(np.arange(n)[:, None], (n, 7)))]
    r = rng.integers(0, 3, (5, 1)) * 3 + 13 + np.repeat(np.arange(3), 3)
    c = rng.integers(0, 3, (5, 1)) * 3 + 13 + np.tile(np.arange(3), 3)
    segs.append((r, c))
    _assert_same_as_general(n, starts, segs)
    crossing = segs + [(np.array([[6, 7]]), np.array([[15, 15]]))]
    _assert_same_as_general(n, starts, crossing)


def test_static_plan_without_search_equals_searched(coarse_s1):
    """The tissue plan from the pair indices found with the pattern equals the searched one."""
    sysm = model_of(coarse_s1 / "brace.h5").system
    A = sysm.assembler
    plan = A.plans["tissue"]
    tissue = next(t for t in sysm.terms if t.name == "tissue")
    A._static_pairs = []  # force the search
    searched = A.plan(tissue.Qe, "tissue_searched", (plan.pa, plan.pb), component_major=True)
    order = (3, 0, 1, 2)  # the scatter order of the tissue blocks
    assert np.array_equal(plan.flat_order(order), searched.flat_order(order))
    assert np.array_equal(plan.flat, searched.flat)


def braced_equilibrium(run):
    """(model, state) of the stored braced equilibrium of a `coarse_s1` run."""
    model = model_of(run / "sim.h5")
    with h5py.File(run / "sim.h5") as f:
        st = State(f["state/brace/dofs"][()], f["state/bones/translation"][()],
                   f["state/bones/rotation"][()], f["state/tissue/nodes"][()])
    return model, st


def test_braced_hessian_lower_triangle(coarse_s1):
    """The braced Hessian at the stored equilibrium (brace rows, bones, contact): only its lower
    triangle is stored, `@` is the symmetric product, and E(x ⊕ h d) − E − h gᵀd − ½h² dᵀHd =
    O(h³) (a missing mirror block or same-bone diagonal would leave O(h²))."""
    model, st = braced_equilibrium(coarse_s1)
    sysm = model.system
    ev = sysm.evaluate(st, gradient=True, hessian=True, project=False)
    H = ev.hessian
    assert sp.triu(H.lower, 1).nnz == 0 and H.lower.nnz == sysm.assembler.lower.nnz
    D = H.toarray()
    assert np.array_equal(D, D.T)
    rng = np.random.default_rng(0)
    hs = 2e-4 * 0.5 ** np.arange(6)
    for _ in range(3):
        d = rng.normal(size=model.layout.n)
        d /= np.abs(d).max()
        Hd = H @ d
        np.testing.assert_allclose(Hd, D @ d, rtol=0, atol=1e-13 * np.abs(Hd).max())
        rem = np.array([abs(sysm.evaluate(sysm.apply(st, h * d), gradient=False).energy - ev.energy
                            - h * ev.grad @ d - 0.5 * h * h * d @ Hd) for h in hs])
        rates = np.log2(rem[:-1] / rem[1:])
        assert np.median(rates[1:]) == pytest.approx(3.0, abs=0.2), (rem, rates)


def test_compiled_scatter_assembly_equals_blocks_assembly(coarse_s1, monkeypatch):
    """The exact braced Hessian assembled through the compiled loop (`Scatter`: the tissue's
    blocks, the trash skipped) is the one the numpy `Blocks` of the same blocks give, entry by
    entry (the contact's node pairs are `Blocks` on rows of the skin triangles' plan either way)."""
    model, st = braced_equilibrium(coarse_s1)
    sysm = model.system
    ev = sysm.evaluate(st, gradient=True)
    terms = {t.name: t for t in sysm.terms}
    kinds = {name: [type(H) for H in terms[name].hessian(ev.term_evals[name], ev.Y, st, False)]
             for name in ("tissue", "contact")}
    assert kinds == {"tissue": [Scatter], "contact": [Blocks, MappedCoupling, Blocks, MappedCoupling]}
    assert sum(len(r["active"]) for r in ev.term_evals["contact"].info["halves"]) > 10
    H_compiled = sysm.hessian(ev, project=False).lower

    tissue = terms["tissue"]

    def tissue_blocks(tev, Y, state, project):
        Hb = element_hessian_blocks(*tev.info["kin"], tissue.G, tissue.volume, tissue.mu_e, tissue.lam_e,
                                    project=False, GG=tissue.GG, Gt=tissue.cm.Gt)
        return [Blocks(tissue.Qe, Hb, *UPPER, key=tissue.plan_key, component_major=True)]

    monkeypatch.setattr(tissue, "hessian", tissue_blocks)
    H_numpy = sysm.hessian(ev, project=False).lower
    assert np.array_equal(H_compiled.indices, H_numpy.indices)
    scale = np.abs(H_numpy.data).max()
    np.testing.assert_allclose(H_compiled.data, H_numpy.data, rtol=0, atol=1e-14 * scale)


class ShiftMap:
    """A mapped body of 3 DoFs that is not the brace: points X = (1 + p₀) r + q (a translation,
    reference points scaled by one parameter)."""
    n_dofs = 3

    def __init__(self, ref, p):
        self.ref, self.n_points = np.asarray(ref, float), len(ref)
        self.set_parameters(p)

    def set_parameters(self, p):
        self.parameters = np.array(p, float)

    def frame(self, q):
        return ShiftFrame(self, np.asarray(q, float))


class ShiftFrame:
    def __init__(self, m, q):
        self.m, self.X = m, (1 + m.parameters[0]) * m.ref + q

    def jacobian(self, i):
        return np.broadcast_to(np.eye(3), (len(i), 3, 3)).copy()

    def grad(self, g):
        return g.sum(axis=0)

    def geometric(self, g):
        return np.zeros((3, 3))

    def apply(self, v):
        return np.broadcast_to(v, self.X.shape).copy()

    def parameter_grad(self, g):
        return np.array([np.sum(g * self.m.ref)])

    def parameter_jacobian(self):
        return self.m.ref[:, :, None].copy()

    def parameter_mixed_matrix(self, g):
        return np.zeros((3, 1))

    def parameter_mixed(self, g, v):
        return np.zeros(1)


@pytest.fixture(scope="module")
def shift_scene():
    """The toy trunk with a ShiftMap body last in the layout (its DoFs after the nodes'), springs
    from its points to tissue nodes and a quadratic penalty on its DoFs."""
    trunk = toy_trunk()
    t0, R0 = trunk.rest_translation, trunk.rest_rotation
    nb = np.asarray(trunk.attached_bone)
    local = np.zeros_like(trunk.nodes)
    att = nb >= 0
    local[att] = np.einsum("nji,nj->ni", R0[nb[att]], trunk.nodes[att] - t0[nb[att]])
    free = np.flatnonzero(nb < 0)[::40][:6]
    smap = ShiftMap(trunk.nodes[free] + [0.0, 0.0, 0.02], [0.1])
    layout = Layout([RigidBodies(~np.asarray(trunk.fixed, bool)), FreeNodes(nb < 0), MappedBody(smap)])
    Q = Quantities(layout)
    node_q = Q.add_nodes(nb, local)
    m = trunk.material
    terms = [TissueTerm(node_q, trunk.nodes, trunk.tets, m["mu_Pa"], m["lambda_Pa"]), JointTerm(Q, trunk, t0, R0)]
    mq = Q.add_mapped()
    terms += [StrapTerm(mq, node_q[free], 300.0), RegTerm(np.array([5.0, 6.0, 7.0]), layout.mapped_dofs)]
    Q.finalize()
    sysm = System(layout, Q, terms, nb, local)
    state = State(np.zeros(3), t0.copy(), R0.copy(), trunk.nodes.copy())
    return sysm, state


def test_a_mapped_body_that_is_not_the_brace(shift_scene):
    """Layout width from the groups (3 for this body), its DoFs at the end; the exact Hessian with
    its mapped rows and DoF-space block (E(x ⊕ hd) − E − h gᵀd − ½h² dᵀHd = O(h³)), and ∂g/∂p
    through the map (O(h²))."""
    sysm, state = shift_scene
    L = sysm.layout
    assert L.n_mapped == 3 and np.array_equal(L.mapped_dofs, np.arange(L.n - 3, L.n)) and L.width == 6
    rng = np.random.default_rng(11)
    st = sysm.apply(state, 1e-3 * rng.standard_normal(L.n))
    for _ in range(2):
        d = rng.standard_normal(L.n)
        rem = energy_remainders(sysm, st, d, 2, 1e-3 * 0.5 ** np.arange(5))
        assert np.median(np.log2(rem[:-1] / rem[1:])) == pytest.approx(3.0, abs=0.15), rem
    ev = sysm.evaluate(st, gradient=True)
    M = force_parameter_jacobian(sysm, ev)

    def g(p):
        sysm.set_parameters(p)
        return sysm.evaluate(st, gradient=True).grad
    assert_taylor(*taylor_rates_vector(g, lambda p, dp: M @ dp, np.array([0.1]), np.array([1.0]), h0=0.05),
                  label="∂g/∂p through a mapped body")
    sysm.set_parameters([0.1])
