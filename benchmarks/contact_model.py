"""Measurements of the contact model's units (docs/contact.md), no equilibrium solves.

    python benchmarks/contact_model.py fit BRACE.h5 [BRACE.h5 ...]   R̄ against S̄'s vertices
    python benchmarks/contact_model.py scan BRACE.h5                 force and W over design/hinge scans
    python benchmarks/contact_model.py quadrature BRACE.h5           total force vs points per skin triangle
    python benchmarks/contact_model.py cost BRACE.h5                 energy+gradient+Hessian vs the tissue term

The trunk is the rest state of the brace file (skin = the first len(/skin/vertices) tissue nodes);
the brace is at its initial design with the hinge closed by α (both halves press on the skin).
"""
from __future__ import annotations

import argparse
import time

import h5py
import numpy as np

from brace_cli.brace.design_map import DesignInterpolation
from brace_cli.brace.geometry import brace_point_derivatives
from brace_cli.brace.surface import brace_contact, fit_reference_shell
from brace_cli.design.scene import TissueTerm
from brace_cli.mechanics.energies.gap_contact import surface_quadrature

K_C, DELTA, ALPHA0, D_ALPHA = 1e7, 5e-4, 0.09, 0.0015


class Case:
    """A brace stage file's rest trunk and brace, the contact on it."""

    def __init__(self, path, n_points=12, surface_cfg=None):
        with h5py.File(path) as f:
            g = lambda k: f[k][()]  # noqa: E731
            self.V, self.half, self.faces_b = g("brace/vertices"), g("brace/half"), g("brace/faces")
            self.c, self.heights = float(g("brace/center_x_m")), g("brace/heights_m")
            self.hinge = g("brace/hinge_point")
            self.p0 = g("brace/design_initial")
            self.skin_v, self.skin_f = g("skin/vertices"), g("skin/faces")
            self.nodes, self.tets = g("tissue/nodes"), g("tissue/tets")
            self.mat = dict(f["tissue/material"].attrs)
        self.surface = fit_reference_shell(self.V, self.half, self.c, self.faces_b, surface_cfg)
        self.interp = DesignInterpolation(self.heights)
        self.set_quadrature(n_points)

    def set_quadrature(self, n_points):
        self.tri, self.bary, self.wq = surface_quadrature(self.skin_v, self.skin_f, n_points)
        self.x = np.einsum("nk,nkd->nd", self.bary, self.skin_v[self.skin_f[self.tri]])

    def smooth(self, alpha, p=None, order=0, design=False):
        q = np.zeros(7)
        q[6] = alpha
        res = brace_contact(self.x, K_C * self.wq, q, self.p0 if p is None else p, self.surface, self.interp,
                            self.hinge, K_C, DELTA, order, design)
        return sum(r["total_force"] for r in res), sum(r["energy"] for r in res), res

    def smooth_derivatives(self, alpha, p=None):
        """(F, W, ∂W/∂α, ∂W/∂p) at a fixed trunk; ∂W/∂α through the frames, u_i = G e_i."""
        F, W, res = self.smooth(alpha, p, order=1, design=True)
        q = np.zeros(7)
        q[6] = alpha
        h = self.hinge
        dWda = 0.0
        for r, hf in zip(res, (0, 1)):
            D = brace_point_derivatives(q, h + np.eye(3), np.zeros((3, 3, 1)), np.full(3, hf), h)
            dWda += np.sum(r["grad_f"].sum(0)[1:] * D["dX_dq"][:, :, 6])  # o does not move with α
        return F, W, dWda, sum(r["dE_dp"] for r in res)


def cmd_fit(paths):
    for path in paths:
        case = Case(path, n_points=1)
        e = case.surface.fit_error(case.V)
        print(f"{path}: |R̄ − ρ| at S̄'s {len(e)} vertices: max {1e3 * np.abs(e).max():.2f} mm, "
              f"RMS {1e3 * np.sqrt(np.mean(e ** 2)):.2f} mm")


def _flips(v):
    """Sign changes of the first differences of v (0 on a monotone stretch)."""
    d1 = np.diff(v)
    nz = d1[np.abs(d1) > 1e-12 * max(np.abs(v).max(), 1e-300)]
    return int(np.sum(np.sign(nz[1:]) != np.sign(nz[:-1])))


def _roughness(v):
    """max|Δ²v| / mean|Δv|: → 0 with the step for a C¹ v with a Lipschitz derivative, O(1) if v kinks."""
    return np.abs(np.diff(v, 2)).max() / np.abs(np.diff(v)).mean()


def cmd_scan(path):
    """F, W and ∂W/∂t along each scan variable t on the fixed rest trunk, at the requested steps
    (0.2 mm in e, 0.002 in s, 1.5 mrad in α) and 100 times finer."""
    case = Case(path)
    K = len(case.heights)
    steps = np.arange(-10, 11)
    scans = [("alpha", D_ALPHA, None, lambda t: (ALPHA0 + t, case.p0))]
    for k in range(K):
        scans.append((f"e{k + 1}", 2e-4, K + k, lambda t, k=k: (ALPHA0, case.p0 + t * np.eye(2 * K)[K + k])))
        scans.append((f"s{k + 1}", 2e-3, k, lambda t, k=k: (ALPHA0, case.p0 + t * np.eye(2 * K)[k])))
    print(f"{path}: fixed rest trunk, hinge α0 = {ALPHA0} rad, 21 values per scan. F: range, max|Δ²F|, sign "
          "changes of ΔF; W: max|Δ²W|, sign changes; g = ∂W/∂t: sign changes of Δg, roughness max|Δ²g|/mean|Δg|")
    for name, h0, j, at in scans:
        for h in (h0, h0 / 100):
            for label, fn in (("smooth", case.smooth_derivatives),):
                vals = [fn(*at(h * t)) for t in steps]
                F, W = np.array([v[0] for v in vals]), np.array([v[1] for v in vals])
                G = np.array([v[2] if j is None else v[3][j] for v in vals])
                print(f"{name:5} step {h:8.3g} {label:6} F {F[0]:6.1f}…{F[10]:6.1f}…{F[-1]:6.1f} N "
                      f"Δ² {np.abs(np.diff(F, 2)).max():8.3g} flips {_flips(F)} "
                      f"| W Δ² {np.abs(np.diff(W, 2)).max():8.3g} "
                      f"flips {_flips(W)} | g flips {_flips(G)} roughness {_roughness(G):8.3g}")


def cmd_quadrature(path):
    case = Case(path)
    rules = [1, 3, 6, 12, 16, 25, 36, 64, 100, 144, 256]
    res = {}
    for n in rules:
        case.set_quadrature(n)
        t = time.perf_counter()
        F, W, r = case.smooth(ALPHA0, order=2, design=True)
        res[n] = (F, W, len(case.x), time.perf_counter() - t)
    Fr, Wr = res[rules[-1]][:2]
    print(f"{path}: α = {ALPHA0}; reference = {rules[-1]} points per triangle (F = {Fr:.4f} N)")
    for n in rules:
        F, W, npts, dt = res[n]
        print(f"  {n:4d} pts/tri  {npts:7d} points  F = {F:9.4f} N  ({100 * (F / Fr - 1):+7.3f} %)  "
              f"W = {W:.5f} J ({100 * (W / Wr - 1):+7.3f} %)   E+∇+∇²+∂p: {1e3 * dt:6.1f} ms")


def _best(f, repeat=15):
    """Least CPU time of this process over ``repeat`` calls (robust on a shared machine)."""
    ts = []
    for _ in range(repeat):
        t = time.process_time()
        f()
        ts.append(time.process_time() - t)
    return min(ts)


def cmd_cost(path, n_points=12):
    case = Case(path, n_points)
    F, _, res = case.smooth(ALPHA0)
    act = sum(len(r["active"]) for r in res)
    t_0 = _best(lambda: case.smooth(ALPHA0))
    t_e = _best(lambda: case.smooth(ALPHA0, order=1))
    t_h = _best(lambda: case.smooth(ALPHA0, order=2))
    t_hp = _best(lambda: case.smooth(ALPHA0, order=2, design=True))
    mu, lam = float(case.mat["mu_Pa"]), float(case.mat["lambda_Pa"])
    tissue = TissueTerm(np.arange(len(case.nodes)), case.nodes, case.tets, mu, lam)
    Y = case.nodes + 1e-3 * np.sin(20 * case.nodes)
    t_t = _best(lambda: tissue.hessian(tissue.evaluate(Y, None, True), Y, None, True))
    t_te = _best(lambda: tissue.evaluate(Y, None, True))
    print(f"{path}: {len(case.x)} skin quadrature points ({n_points}/triangle), {act} active (both halves), "
          f"F = {F:.1f} N; {len(case.tets)} tets")
    print(f"  contact: energy {1e3 * t_0:.1f} ms, +gradient {1e3 * t_e:.1f} ms, +Hessian {1e3 * t_h:.1f} ms, "
          f"+design parts {1e3 * t_hp:.1f} ms")
    print(f"  tissue energy+gradient {1e3 * t_te:.1f} ms, +element Hessians (projected) {1e3 * t_t:.1f} ms "
          "(least CPU time of 15)")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("what", choices=["fit", "scan", "quadrature", "cost"])
    ap.add_argument("paths", nargs="+")
    a = ap.parse_args()
    if a.what == "fit":
        cmd_fit(a.paths)
    else:
        {"scan": cmd_scan, "quadrature": cmd_quadrature, "cost": cmd_cost}[a.what](a.paths[0])


if __name__ == "__main__":
    main()
