"""DoF layout, the quantities energies are written in, and assembly into a fixed CSC pattern.

Energy terms see only "quantities": world 3-vectors such as tissue node positions, points
and directions carried by bones, and points of the brace. Each quantity q has a Jacobian
J_q = ∂y_q/∂x (3 x at most 7 DoFs) and a second derivative that enters the Hessian as the
"geometric" term g_q · ∂²y_q/∂x². The assembler maps, for every element of every term,

    H_x += J_eᵀ H_e J_e          (element Hessian in quantity space -> DoF space)

and scatters the entries into one CSC matrix whose sparsity pattern is fixed when the system
is built (so CHOLMOD's symbolic analysis is done once). The solver knows nothing of anatomy.
"""
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from .rigid import exp_so3, geometric_block, orthonormalize, skew

FREE, POINT, VECTOR, BRACE, CONST = 0, 1, 2, 3, 4
WIDTH = 7  # most DoFs one quantity depends on (a brace point: 6 rigid + hinge)


@dataclass
class State:
    """Configuration: brace DoFs q, bone poses (t, R), tissue node positions x."""
    q: np.ndarray
    t: np.ndarray
    R: np.ndarray
    x: np.ndarray

    def copy(self):
        return State(self.q.copy(), self.t.copy(), self.R.copy(), self.x.copy())


class Layout:
    """x = (x_brace (7 or 0), bones (6 per free bone: Δt, θ), free tissue nodes (3 each))."""

    def __init__(self, n_brace, bone_free, node_free):
        self.n_brace = int(n_brace)
        self.bone_free = np.asarray(bone_free, bool)
        self.node_free = np.asarray(node_free, bool)
        nb, nn = len(self.bone_free), len(self.node_free)
        self.bone_dof = np.full(nb, -1)
        self.bone_dof[self.bone_free] = self.n_brace + 6 * np.arange(self.bone_free.sum())
        start = self.n_brace + 6 * int(self.bone_free.sum())
        self.node_dof = np.full(nn, -1)
        self.node_dof[self.node_free] = start + 3 * np.arange(self.node_free.sum())
        self.n = start + 3 * int(self.node_free.sum())

    def apply(self, state, dx, node_bone, node_local):
        """State after the step dx (incremental chart for bone rotations)."""
        s = state.copy()
        if self.n_brace:
            s.q = s.q + dx[:self.n_brace]
        b = np.flatnonzero(self.bone_free)
        if len(b):
            d = dx[self.bone_dof[b][:, None] + np.arange(6)]
            s.t[b] += d[:, :3]
            s.R[b] = exp_so3(d[:, 3:]) @ s.R[b]
        f = np.flatnonzero(self.node_free)
        if len(f):
            s.x[f] += dx[self.node_dof[f][:, None] + np.arange(3)]
        attached = node_bone >= 0
        if attached.any():
            nbone = node_bone[attached]
            s.x[attached] = s.t[nbone] + np.einsum("nij,nj->ni", s.R[nbone], node_local[attached])
        return s

    def clean(self, state):
        """Re-orthonormalise rotations (drift control between solves)."""
        state.R = orthonormalize(state.R)
        return state


class Quantities:
    """Registry of quantities; `update` evaluates values and Jacobians for a state."""

    def __init__(self, layout):
        self.layout = layout
        self._kind, self._bone, self._local, self._node, self._vec = [], [], [], [], []
        self.brace = None  # set by `add_brace`

    def _add(self, kind, bone, local, node, vector=False):
        start = sum(len(k) for k in self._kind)
        n = len(kind)
        self._vec.append(np.full(n, bool(vector)))
        self._kind.append(np.asarray(kind, int))
        self._bone.append(np.asarray(bone, int))
        self._local.append(np.asarray(local, float).reshape(n, 3))
        self._node.append(np.asarray(node, int))
        return np.arange(start, start + n)

    def add_nodes(self, node_bone, node_local):
        """All tissue nodes, in node order (so node i is quantity i if added first)."""
        nn = len(node_bone)
        kind = np.where(node_bone < 0, FREE, POINT)
        fixed = (node_bone >= 0) & ~self.layout.bone_free[np.maximum(node_bone, 0)]
        kind[fixed] = CONST
        return self._add(kind, node_bone, node_local, np.arange(nn))

    def add_bone(self, bone, local, vector=False):
        """Points (t + R r) or directions (R r) carried by bones; r in the bone frame."""
        bone = np.asarray(bone, int)
        kind = np.full(len(bone), VECTOR if vector else POINT)
        kind[~self.layout.bone_free[bone]] = CONST
        return self._add(kind, bone, local, np.full(len(bone), -1), vector)

    def add_brace(self, brace_map):
        """Brace points: `brace_map` evaluates X(q, p) and its derivatives (see model.BraceMap)."""
        n = brace_map.n_points
        self.brace = brace_map
        self.brace_index = self._add(np.full(n, BRACE), np.full(n, -1), np.zeros((n, 3)), np.full(n, -1))
        return self.brace_index

    def finalize(self):
        self.kind = np.concatenate(self._kind) if self._kind else np.zeros(0, int)
        self.bone = np.concatenate(self._bone) if self._bone else np.zeros(0, int)
        self.local = np.concatenate(self._local) if self._local else np.zeros((0, 3))
        self.node = np.concatenate(self._node) if self._node else np.zeros(0, int)
        self.vector = np.concatenate(self._vec) if self._vec else np.zeros(0, bool)
        self.n = len(self.kind)
        L = self.layout
        dofs = np.full((self.n, WIDTH), -1)
        k = self.kind
        free = k == FREE
        dofs[free, :3] = L.node_dof[self.node[free]][:, None] + np.arange(3)
        onbone = (k == POINT) | (k == VECTOR)
        dofs[onbone, :6] = L.bone_dof[self.bone[onbone]][:, None] + np.arange(6)
        dofs[k == BRACE, :] = np.arange(WIDTH)
        self.dofs = dofs
        self.idx_free = np.flatnonzero(free)
        self.idx_point = np.flatnonzero(k == POINT)
        self.idx_vector = np.flatnonzero(k == VECTOR)
        self.idx_bone = np.flatnonzero(onbone)
        self.idx_brace = np.flatnonzero(k == BRACE)
        self.idx_const_node = np.flatnonzero((k == CONST) & (self.node >= 0))
        self.idx_const_bone = np.flatnonzero((k == CONST) & (self.node < 0))

    def update(self, state, want_brace_second=False):
        """Values Y (n,3), padded Jacobians J (n,3,WIDTH), world offsets w of bone quantities."""
        Y = np.zeros((self.n, 3))
        J = np.zeros((self.n, 3, WIDTH))
        w = np.zeros((self.n, 3))
        nodes = self.node >= 0
        Y[nodes] = state.x[self.node[nodes]]
        i = self.idx_free
        J[i, :, :3] = np.eye(3)
        cb = self.idx_const_bone
        if len(cb):  # carried by fixed bones: no DoFs, evaluated at the bone pose
            Rl = np.einsum("nij,nj->ni", state.R[self.bone[cb]], self.local[cb])
            Y[cb] = np.where(self.vector[cb][:, None], Rl, state.t[self.bone[cb]] + Rl)
        i = self.idx_bone
        if len(i):
            wi = np.einsum("nij,nj->ni", state.R[self.bone[i]], self.local[i])
            w[i] = wi
            pts = self.kind[i] == POINT
            Y[i] = wi + np.where(pts[:, None], state.t[self.bone[i]], 0.0)
            J[i, :, :3] = np.where(pts[:, None, None], np.eye(3), 0.0)
            J[i, :, 3:6] = -skew(wi)
        brace = None
        i = self.idx_brace
        if len(i):
            brace = self.brace.evaluate(state.q, second=want_brace_second)
            Y[i] = brace["X"]
            J[i] = brace["dX_dq"]
        return Y, J, w, brace


class Pattern:
    """Fixed CSC sparsity pattern over the DoFs, with vectorised (row, col) -> data index."""

    def __init__(self, n, rows, cols):
        self.n = n
        keys = np.unique(np.asarray(cols, np.int64) * n + np.asarray(rows, np.int64))
        self.keys = keys
        self.nnz = len(keys)
        cols_s, rows_s = keys // n, keys % n
        indptr = np.zeros(n + 1, np.int64)
        np.add.at(indptr, cols_s + 1, 1)
        self.indptr = np.cumsum(indptr)
        self.indices = rows_s.astype(np.int32)
        self.trash = self.nnz  # scatter target for padded (-1) slots

    def locate(self, rows, cols):
        rows = np.asarray(rows, np.int64)
        cols = np.asarray(cols, np.int64)
        bad = (rows < 0) | (cols < 0)
        keys = np.where(bad, 0, cols * self.n + rows)
        pos = np.searchsorted(self.keys, keys)
        pos = np.minimum(pos, self.nnz - 1)
        ok = self.keys[pos] == keys
        if not np.all(ok | bad):
            raise RuntimeError("entry outside the fixed sparsity pattern (assembly bug)")
        return np.where(bad, self.trash, pos)

    def matrix(self, data):
        return sp.csc_matrix((data[:self.nnz], self.indices, self.indptr), shape=(self.n, self.n))


@dataclass
class TermEval:
    """What a term returns: energy, quantity-space gradient, element Hessians."""
    energy: float
    grad_index: np.ndarray = None          # (m,) quantity indices
    grad: np.ndarray = None                # (m,3)
    hess: list = field(default_factory=list)  # [(Q (ne,k), H (ne,3k,3k), cache_key or None)]
    info: dict = field(default_factory=dict)


def project_psd(H):
    """Batched projection of symmetric matrices onto the PSD cone (negative eigenvalues -> 0)."""
    w, V = np.linalg.eigh(0.5 * (H + np.swapaxes(H, -1, -2)))
    return np.einsum("...ij,...j,...kj->...ik", V, np.maximum(w, 0.0), V)


def element_to_dofs(Q, H, J):
    """J_eᵀ H_e J_e for elements with quantity indices Q (ne,k): returns (ne, k*W, k*W)."""
    ne, k = Q.shape
    W = J.shape[2]
    Je = J[Q]                                   # (ne,k,3,W)
    H5 = H.reshape(ne, k, 3, k, 3)
    T = np.einsum("eaibj,ebjn->eaibn", H5, Je, optimize=True)
    out = np.einsum("eaim,eaibn->eambn", Je, T, optimize=True)
    return out.reshape(ne, k * W, k * W)


class System:
    """Total energy W(x) = Σ terms, its gradient and Hessian in DoF space."""

    def __init__(self, layout, quantities, terms, node_bone, node_local):
        self.layout = layout
        self.Q = quantities
        self.terms = terms
        self.node_bone = node_bone
        self.node_local = node_local
        self._targets = {}
        self._build_pattern()

    # -- pattern ---------------------------------------------------------------------------
    def _element_dofs(self, Q):
        D = self.Q.dofs[Q]                              # (ne,k,W)
        return D.reshape(len(Q), -1)

    def _build_pattern(self):
        n = self.layout.n
        rows, cols = [np.arange(n)], [np.arange(n)]
        for term in self.terms:
            for Q in term.static_elements():
                D = self._element_dofs(Q)
                r = np.repeat(D, D.shape[1], axis=1).ravel()
                c = np.tile(D, (1, D.shape[1])).ravel()
                keep = (r >= 0) & (c >= 0)
                rows.append(r[keep])
                cols.append(c[keep])
        nb = self.layout.n_brace
        if nb:  # brace DoFs couple to everything they may touch: dense rows and columns
            allx = np.arange(n)
            for m in range(nb):
                rows += [np.full(n, m), allx]
                cols += [allx, np.full(n, m)]
        # geometric blocks of bones (θθ) are inside each bone's own 6x6 block:
        b = self.layout.bone_dof[self.layout.bone_free]
        blk = b[:, None] + np.arange(6)
        rows.append(np.repeat(blk, 6, axis=1).ravel())
        cols.append(np.tile(blk, (1, 6)).ravel())
        self.pattern = Pattern(n, np.concatenate(rows), np.concatenate(cols))
        P = self.pattern
        self._bone_geo_targets = P.locate((b[:, None, None] + 3 + np.arange(3)[None, :, None]).repeat(3, 2),
                                          (b[:, None, None] + 3 + np.arange(3)[None, None, :]).repeat(3, 1))
        bd = np.arange(nb)
        self._brace_targets = P.locate(np.repeat(bd, nb), np.tile(bd, nb)).reshape(nb, nb) if nb else None

    def plan(self, Q, key):
        """How elements Q are scattered (cached per static key).

        Elements whose quantities are all free tissue nodes need no Jacobian (J = I): their
        3k x 3k matrices go straight into the pattern. The others are mapped with J_e, padded
        to W = 6 DoFs per quantity (bones), or 7 if a brace point is involved.
        """
        if key is not None and key in self._targets:
            return self._targets[key]
        kinds = self.Q.kind[Q]
        free = np.all(kinds == FREE, axis=1)
        W = 7 if np.any(kinds == BRACE) else 6
        fi, mi = np.flatnonzero(free), np.flatnonzero(~free)
        plan = {"free": fi, "mixed": mi, "W": W}
        if len(fi):
            D = self.Q.dofs[Q[fi]][:, :, :3].reshape(len(fi), -1)
            k3 = D.shape[1]
            plan["free_targets"] = self.pattern.locate(np.repeat(D, k3, axis=1), np.tile(D, (1, k3)))
        if len(mi):
            D = self.Q.dofs[Q[mi]][:, :, :W].reshape(len(mi), -1)
            kW = D.shape[1]
            plan["mixed_targets"] = self.pattern.locate(np.repeat(D, kW, axis=1), np.tile(D, (1, kW)))
        if key is not None:
            self._targets[key] = plan
        return plan

    # -- evaluation ------------------------------------------------------------------------
    def evaluate(self, state, gradient=True, hessian=False, project=True, keep=False):
        """Energy (inf if a term is undefined), gradient g_x, Hessian (CSC) when asked.

        keep=True also returns the quantity-space pieces needed by the adjoint.
        """
        Y, J, w, brace = self.Q.update(state, want_brace_second=hessian)
        evals = {}
        total = 0.0
        for term in self.terms:
            ev = term.evaluate(Y, state, gradient=gradient or hessian, hessian=hessian, project=project)
            evals[term.name] = ev
            total += ev.energy
        out = {"energy": total, "terms": {k: v.energy for k, v in evals.items()}, "Y": Y, "J": J}
        if not np.isfinite(total) or not (gradient or hessian):
            return out
        gy = np.zeros((self.Q.n, 3))
        for ev in evals.values():
            if ev.grad_index is not None:
                np.add.at(gy, ev.grad_index, ev.grad)
        gx = self._to_dofs(gy, J)
        for ev in evals.values():  # terms written directly in DoF space (the brace's W_reg)
            if getattr(ev, "dof", None) is not None:
                gx[ev.dof[0]] += ev.dof[1]
        out["grad"] = gx
        out["gy"] = gy
        if keep:
            out["evals"], out["brace"], out["w"] = evals, brace, w
        if hessian:
            out["hessian"] = self._hessian(evals, J, w, gy, brace, project)
        return out

    def _to_dofs(self, gy, J):
        gx_q = np.einsum("qim,qi->qm", J, gy)
        D = self.Q.dofs
        keep = D >= 0
        return np.bincount(D[keep], weights=gx_q[keep], minlength=self.layout.n)

    def to_dofs(self, gy, J):
        return self._to_dofs(gy, J)

    def _hessian(self, evals, J, w, gy, brace, project):
        """Σ J_eᵀ H_e J_e + geometric terms. With `project`, every block (element Hessians not
        already projected by their term, and the geometric blocks) is made PSD, so the Newton
        matrix is positive definite and the step a descent direction."""
        P = self.pattern
        targets, values = [], []
        for ev in evals.values():
            for Q, H, key in ev.hess:
                if len(Q) == 0:
                    continue
                if project and not ev.info.get("projected"):
                    H = project_psd(H)
                plan = self.plan(Q, key)
                if len(plan["free"]):
                    targets.append(plan["free_targets"].ravel())
                    values.append(H[plan["free"]].ravel())
                if len(plan["mixed"]):
                    mi = plan["mixed"]
                    targets.append(plan["mixed_targets"].ravel())
                    values.append(element_to_dofs(Q[mi], H[mi], J[:, :, :plan["W"]]).ravel())
            if getattr(ev, "dof", None) is not None and ev.dof[2] is not None:
                idx = ev.dof[0]
                targets.append(self.pattern.locate(np.repeat(idx, len(idx)), np.tile(idx, len(idx))))
                values.append((project_psd(ev.dof[2]) if project else np.asarray(ev.dof[2])).ravel())
        # geometric terms: bones (θθ block) and the brace (7x7)
        i = self.Q.idx_bone
        if len(i):
            G = geometric_block(w[i], gy[i])
            bone_slot = np.searchsorted(np.flatnonzero(self.layout.bone_free), self.Q.bone[i])
            Gb = np.zeros((self.layout.bone_free.sum(), 3, 3))
            np.add.at(Gb, bone_slot, G)
            if project:
                Gb = project_psd(Gb)
            targets.append(self._bone_geo_targets.ravel())
            values.append(Gb.ravel())
        if brace is not None:
            Gq = np.einsum("ni,nimk->mk", gy[self.Q.idx_brace], brace["d2X_dq2"])
            if project:
                Gq = project_psd(Gq)
            targets.append(self._brace_targets.ravel())
            values.append(Gq.ravel())
        data = np.bincount(np.concatenate(targets), weights=np.concatenate(values), minlength=P.nnz + 1)
        return P.matrix(data)

    # -- helpers for states ----------------------------------------------------------------
    def apply(self, state, dx):
        return self.layout.apply(state, dx, self.node_bone, self.node_local)
