"""The kinds of element Hessians a term hands to the assembly; each accumulates itself.

Every kind holds its elements Q (ne,k) (quantity indices, distinct within an element) and a
plan key saying how the assembler finds the elements' scatter plan (`assembly.Assembler.plan`):

* a name (str): the elements never change; the plan is built once and published under it;
* `PlanRows(name, rows)`: the non-mapped slots are, in order, the quantities of elements `rows`
  of the plan published under `name` (e.g. a contact between a mapped point and tissue tets
  reuses the tissue's plan of those tets);
* None: the plan is built for these elements (pairs looked up).

Kinds: `Dense` full symmetric matrices (ne,3k,3k); `Blocks` their 3×3 blocks for slot pairs
a ≤ b; `Scatter` a compiled loop that sums its blocks itself; `MappedRows` the blocks of elements
whose slot 0 is a mapped point (its own block and its blocks with the other slots);
`MappedCoupling` the blocks of many elements that share the same few mapped quantities (a rigid
body's frame: their summed block, and each element's block between one other quantity and
them). Only `Dense` can be projected to PSD by the assembly; terms project the other kinds
themselves.
"""
from dataclasses import dataclass

import numpy as np

from brace_cli.mechanics.quantities import MAPPED
from brace_cli.mechanics.sparse import project_psd


@dataclass
class PlanRows:
    """Plan key: rows `rows` of the plan published under `plan` (None: no such plan; the
    assembler then builds one for the elements)."""
    plan: object
    rows: np.ndarray


class _BlockKind:
    """Kinds given by blocks for slot pairs (a, b), not projected by the assembly."""

    def projected(self):
        raise TypeError(f"{type(self).__name__} element Hessians are not projected by the assembly: "
                        "the term projects them itself")

    def _plan(self, A):
        """The plan of elements without mapped points, for the slot pairs (a, b)."""
        plan = A.plan(self.Q, self.key, (self.a, self.b))
        if len(plan.mslots):
            raise RuntimeError(f"{type(self).__name__} input is for elements without mapped points")
        return plan


@dataclass
class Dense:
    """Symmetric element Hessians `values` (ne,3k,3k) of elements Q (ne,k), slot-major (3 slot + i)."""
    Q: np.ndarray
    values: np.ndarray
    key: object = None

    def projected(self):
        return Dense(self.Q, project_psd(self.values), self.key)

    def accumulate(self, A, acc, frame):
        Q, H = self.Q, self.values
        ne, k = Q.shape
        plan = A.plan(Q, self.key)
        H5 = H.reshape(ne, k, 3, k, 3)
        s = plan.slots
        upper, cols, offsets = A.slot_layout(k, s, plan.pa, plan.pb)
        if len(s):  # upper blocks between the non-mapped slots, (ne,P,3,3) in one gather
            Hs = np.take(H.reshape(ne, -1), upper, axis=1)
            acc.pairs.append((plan.flat.ravel(), Hs.ravel()))
        if len(plan.mslots) == 0:
            return
        Qm = A.quantities.slot[Q[:, plan.mslots]]                     # mapped point indices
        Jm = frame.mapped.jacobian(Qm.ravel()).reshape(ne, len(plan.mslots), 3, -1)   # (ne,nms,3,n)
        H3 = H.reshape(ne, 3 * k, 3 * k)
        if len(s):  # where J_aᵀ H_an (ne,n,3 ns) is summed in the mapped rows of the quantities n
            rows = A.mapped_rows(Q[:, s], offsets)
        for ia, a in enumerate(plan.mslots):
            JaT = np.swapaxes(Jm[:, ia], 1, 2)                      # (ne,n,3)
            for ib, b in enumerate(plan.mslots):   # mapped-mapped: Σ J_aᵀ H_ab J_b
                acc.block += np.tensordot(JaT @ H5[:, a, :, b, :], Jm[:, ib], axes=([0, 2], [0, 1]))
            if len(s):                             # mapped-other: J_aᵀ H_an per quantity n (n x 3)
                np.add.at(acc.rows, rows, (JaT @ H3[:, 3 * a:3 * a + 3, cols]).ravel())


@dataclass
class Blocks(_BlockKind):
    """Symmetric element Hessians of elements Q (ne,k) without mapped points, by their 3×3
    blocks H_ab for slot pairs a ≤ b (H_ba = H_abᵀ): values (ne,P,3,3) for the pairs (a[p], b[p]),
    or component-major (3,3,ne,P) if `component_major`. Half the work of full matrices."""
    Q: np.ndarray
    values: np.ndarray
    a: np.ndarray
    b: np.ndarray
    key: object = None
    component_major: bool = False

    def accumulate(self, A, acc, frame):
        plan = self._plan(A)
        if self.component_major:  # the same indices, in the values' memory order
            acc.pairs.append(plan.flat_like(self.values))
        else:
            acc.pairs.append((plan.flat.ravel(), self.values.ravel()))


@dataclass
class Scatter(_BlockKind):
    """Element Hessians of elements Q (ne,k) without mapped points that their term sums into the
    assembly itself (a compiled loop, no values array): ``add(acc, flat, skip)`` adds entry (i, k)
    of the block of slot pair (a[p], b[p]) of element e to acc[flat[e, p, i, k]] (the plan's
    `flat`) wherever flat is not ``skip`` (the trash)."""
    Q: np.ndarray
    add: object
    a: np.ndarray
    b: np.ndarray
    key: object = None

    def accumulate(self, A, acc, frame):
        acc.scatter.append((self.add, self._plan(A).flat))


@dataclass
class MappedRows(_BlockKind):
    """Hessian blocks of elements Q (ne,k) whose slot 0 is a mapped point, with the other k − 1
    slots: qq (ne,3,3) = H_00 and qn (ne,3,3(k−1)) = [H_01 … H_0,k−1]. The blocks among the
    other slots are given separately (e.g. as Blocks or Scatter of Q[:, 1:])."""
    Q: np.ndarray
    qq: np.ndarray
    qn: np.ndarray
    key: object = None

    def accumulate(self, A, acc, frame):
        Q, kind = self.Q, A.quantities.kind
        if np.any(kind[Q[:, 0]] != MAPPED) or np.any(kind[Q[:, 1:]] == MAPPED):
            raise RuntimeError("MappedRows input is for elements with one mapped point, in slot 0")
        Jm = frame.mapped.jacobian(A.quantities.slot[Q[:, 0]])                   # (ne,3,n)
        JT = np.swapaxes(Jm, 1, 2)
        acc.block += np.tensordot(JT @ self.qq, Jm, axes=([0, 2], [0, 1]))
        np.add.at(acc.rows, A.mapped_rows(Q[:, 1:]), (JT @ self.qn).ravel())


@dataclass
class MappedCoupling(_BlockKind):
    """Hessian blocks of elements that all share the mapped quantities F (f,) (e.g. the origin
    and axes of a rigid frame): ff (3f,3f) their block, summed over the elements, and per
    element e the block qn (ne,3,3f) between the quantity Q[e] (not mapped; repeats are summed)
    and F. The blocks among the quantities Q are given separately (e.g. as Blocks).

    Assembled as J_Fᵀ ff J_F into the mapped body's own block and (qn_e J_F)ᵀ into the mapped
    rows of Q[e], J_F (3f,n) = ∂F/∂q stacked (the Jacobian once, not per element)."""
    F: np.ndarray
    Q: np.ndarray
    qn: np.ndarray
    ff: np.ndarray

    def accumulate(self, A, acc, frame):
        kind = A.quantities.kind
        if np.any(kind[self.F] != MAPPED) or np.any(kind[self.Q] == MAPPED):
            raise RuntimeError("MappedCoupling input: F mapped quantities, Q other quantities")
        J = frame.mapped.jacobian(A.quantities.slot[self.F]).reshape(3 * len(self.F), -1)   # (3f,n)
        acc.block += J.T @ self.ff @ J
        if len(self.Q):
            R = np.swapaxes(self.qn @ J, 1, 2)                                          # (ne,n,3)
            acc.rows += np.bincount(A.mapped_rows(self.Q[:, None]), R.ravel(), minlength=len(acc.rows))
