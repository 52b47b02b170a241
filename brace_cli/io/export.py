"""Export a stage file for ParaView (VTU) and for fabrication (STL solid brace shell).

* `trunk_mesh(f)` — the deformed trunk: tissue tetrahedra at `/state/tissue/nodes` (rest nodes
  when the file has no state), plus every bone sample point moved rigidly with its bone, as
  one meshio mesh (cell blocks `tetra` and `vertex`).
* `brace_shell(vertices, faces, half, thickness_m)` — a closed solid shell per brace half:
  inner surface = the designed brace surface, outer surface = inner + thickness × unit
  vertex normal (outward, away from the trunk), boundary loops stitched by a rim of quads.
* `brace_pressure_mesh(f)` — the designed brace surface with the contact pressure per vertex
  (`/state/brace/vertex_pressure_Pa`: the skin points' pressure mapped onto the brace) for
  ParaView.
* `export(path, vtu=..., stl=..., brace_vtu=..., thickness_mm=...)` — any of them, written
  atomically (`export_file` on an open stage file).

All lengths are metres inside; the STL is written in metres too (documented in
docs/outputs.md; most slicers ask for the unit on import).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import meshio
import numpy as np

from brace_cli.errors import InputError
from brace_cli.geometry.triangles import enclosed_volume, vertex_normals
from brace_cli.io.atomic import atomic_path
from brace_cli.io.stagefile import STAGES, open_stage, read

__all__ = ["trunk_mesh", "brace_shell", "brace_surface", "brace_pressure_mesh", "write_vtu", "write_stl", "export",
           "export_file", "edge_check", "Shell"]


# ---------------------------------------------------------------------------------------------
# Trunk (VTU)
# ---------------------------------------------------------------------------------------------

def _array(f, name, shape_tail=None, dtype=None):
    a = np.asarray(read(f, name))
    if dtype is not None:
        a = a.astype(dtype)
    if shape_tail is not None and (a.ndim != 1 + len(shape_tail) or tuple(a.shape[1:]) != tuple(shape_tail)):
        raise InputError(f.filename, name, f"expected shape (n, {', '.join(map(str, shape_tail))}), got {a.shape}")
    return a


def bone_sample_points(f):
    """(points (ns,3) deformed, bone (ns,) int): x = t_b + R_b R̄_bᵀ (x̄ − t̄_b)."""
    P = _array(f, "bones/sample_points", (3,), float)
    b = np.asarray(_array(f, "bones/sample_bone"), np.int64).ravel()
    if len(b) != len(P):
        raise InputError(f.filename, "bones/sample_bone",
                         f"expected {len(P)} entries (one per sample point), got {len(b)}")
    t0 = _array(f, "bones/rest_translation", (3,), float)
    R0 = _array(f, "bones/rest_rotation", (3, 3), float)
    if len(b) and (b.min() < 0 or b.max() >= len(t0)):
        raise InputError(f.filename, "bones/sample_bone", f"expected bone indices in [0, {len(t0)})")
    if "state/bones/translation" in f:
        t = _array(f, "state/bones/translation", (3,), float)
        R = _array(f, "state/bones/rotation", (3, 3), float)
        if t.shape != t0.shape or R.shape != R0.shape:
            raise InputError(f.filename, "state/bones", f"expected {len(t0)} bones like /bones/rest_translation")
    else:
        return P, b  # rest: exactly the stored points
    local = np.einsum("nji,nj->ni", R0[b], P - t0[b])  # R̄ᵀ (x̄ − t̄)
    return t[b] + np.einsum("nij,nj->ni", R[b], local), b


def trunk_mesh(f):
    """meshio.Mesh of the deformed trunk and the bones' sample points.

    Points: the nn tissue nodes (deformed), then the ns bone sample points (deformed).
    Cells: `tetra` (the tissue) and `vertex` (one per sample point).
    Point data: `displacement` (m, deformed − rest), `attached_bone` (tissue: /tissue/attached_bone,
    −1 free; samples: their bone), `part` (0 tissue node, 1 bone sample point).
    Cell data: `part` (0 tetra, 1 bone sample vertex).
    """
    X0 = _array(f, "tissue/nodes", (3,), float) if len(f["tissue/nodes"]) else np.zeros((0, 3))
    tets = np.asarray(_array(f, "tissue/tets"), np.int64).reshape(-1, 4)
    att = np.asarray(_array(f, "tissue/attached_bone"), np.int64).ravel()
    if len(att) != len(X0):
        raise InputError(f.filename, "tissue/attached_bone",
                         f"expected {len(X0)} entries (one per node), got {len(att)}")
    if len(tets) and (tets.min() < 0 or tets.max() >= len(X0)):
        raise InputError(f.filename, "tissue/tets", f"expected node indices in [0, {len(X0)})")
    if "state/tissue/nodes" in f:
        X = _array(f, "state/tissue/nodes", (3,), float) if len(f["state/tissue/nodes"]) else np.zeros((0, 3))
        if X.shape != X0.shape:
            raise InputError(f.filename, "state/tissue/nodes",
                             f"expected shape {X0.shape} like /tissue/nodes, got {X.shape}")
    else:
        X = X0
    S, sb = bone_sample_points(f) if "bones/sample_points" in f else (np.zeros((0, 3)), np.zeros(0, np.int64))
    S0 = np.asarray(f["bones/sample_points"][()], float).reshape(-1, 3) if len(S) else np.zeros((0, 3))
    nn, ns = len(X), len(S)
    points = np.concatenate([X, S])
    cells = []
    part_cells = []
    if len(tets):
        cells.append(("tetra", tets))
        part_cells.append(np.zeros(len(tets), np.int32))
    if ns:
        cells.append(("vertex", (nn + np.arange(ns)).reshape(-1, 1)))
        part_cells.append(np.ones(ns, np.int32))
    point_data = {
        "displacement": np.concatenate([X - X0, S - S0]),
        "attached_bone": np.concatenate([att, sb]).astype(np.int32),
        "part": np.concatenate([np.zeros(nn, np.int32), np.ones(ns, np.int32)]),
    }
    cell_data = {"part": part_cells} if cells else {}
    return meshio.Mesh(points, cells, point_data=point_data, cell_data=cell_data)


def write_vtu(mesh, path):
    """A meshio mesh as VTU, written atomically."""
    with atomic_path(path) as tmp:
        meshio.write(tmp, mesh, file_format="vtu")


# ---------------------------------------------------------------------------------------------
# Brace (STL)
# ---------------------------------------------------------------------------------------------

@dataclass
class Shell:
    """A closed triangle shell: `vertices` (n,3), `faces` (m,3), `component` (m,) half index,
    and for checking: `inner` / `outer` vertex indices (corresponding pairs)."""
    vertices: np.ndarray
    faces: np.ndarray
    component: np.ndarray
    inner: np.ndarray
    outer: np.ndarray


def brace_surface(f):
    """(vertices, faces, half, source): the designed brace if the file has a state, else the reference."""
    if "brace" not in f:
        raise InputError(f.filename, "/brace", "a brace (stage brace, sim or opt) to export an STL")
    V = _array(f, "brace/vertices", (3,), float)
    src = "/brace/vertices"
    if "state/brace/vertices" in f:
        V = _array(f, "state/brace/vertices", (3,), float)
        src = "/state/brace/vertices"
        if len(V) != len(f["brace/vertices"]):
            raise InputError(f.filename, src, f"expected {len(f['brace/vertices'])} vertices like /brace/vertices")
    F = np.asarray(_array(f, "brace/faces", (3,)), np.int64)
    half = np.asarray(_array(f, "brace/half"), np.int64).ravel()
    if len(half) != len(V):
        raise InputError(f.filename, "brace/half", f"expected {len(V)} entries (one per vertex), got {len(half)}")
    if len(F) == 0 or F.min() < 0 or F.max() >= len(V):
        raise InputError(f.filename, "brace/faces", f"expected triangles with vertex indices in [0, {len(V)})")
    return V, F, half, src


def brace_pressure_mesh(f):
    """meshio.Mesh of the designed brace surface (triangles) with point data `pressure_Pa` (the
    contact pressure mapped onto its vertices; 0 without an equilibrium) and `half` (0 left,
    1 right)."""
    V, F, half, _ = brace_surface(f)
    P = np.zeros(len(V))
    if "state/brace/vertex_pressure_Pa" in f:
        P = np.asarray(_array(f, "state/brace/vertex_pressure_Pa"), float).ravel()
        if len(P) != len(V):
            raise InputError(f.filename, "state/brace/vertex_pressure_Pa", f"expected {len(V)} values (one per vertex)")
    return meshio.Mesh(V, [("triangle", F)], point_data={"pressure_Pa": P, "half": half.astype(np.int32)})


def _boundary_edges(F):
    """Directed edges (a→b as in the faces) used by exactly one face, and the edge-use check."""
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    key = np.sort(e, axis=1)
    uniq, inv, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    if counts.max(initial=0) > 2:
        raise ValueError("the brace surface is not edge-manifold (an edge has more than two faces)")
    return e[counts[inv.ravel()] == 1]


def brace_shell(vertices, faces, half, thickness_m, centre=None, source="brace"):
    """Closed solid shell of each half (see module docstring). Returns a `Shell`.

    Orientation: each half's surface is first oriented so its area-weighted normal points
    away from the trunk axis (vertical line through `centre`, default the brace's mean x, z);
    the outer surface keeps that orientation, the inner surface is reversed (its outward
    normal faces the trunk), and the rim quads (a, b, b', a') close every boundary loop, so
    every edge is used exactly twice, once in each direction.
    """
    V = np.asarray(vertices, float)
    F = np.asarray(faces, np.int64)
    half = np.asarray(half, np.int64)
    t = float(thickness_m)
    if not np.isfinite(t) or t <= 0:
        raise InputError(source, "thickness", f"expected a positive thickness, got {thickness_m!r}")
    c = np.asarray(centre if centre is not None else V.mean(0), float)
    out_v, out_f, comp, inner_idx, outer_idx = [], [], [], [], []
    base = 0
    for h in np.unique(half):
        vid = np.nonzero(half == h)[0]
        fmask = np.isin(F, vid)
        if np.any(fmask.any(1) & ~fmask.all(1)):
            raise InputError(source, "brace/faces",
                             f"expected every triangle inside one half (half {h} shares a triangle)")
        Fh = F[fmask.all(1)]
        if len(Fh) == 0:
            continue
        used = np.unique(Fh)
        remap = -np.ones(len(V), np.int64)
        remap[used] = np.arange(len(used))
        Vh, Fh = V[used], remap[Fh]
        fn = np.cross(Vh[Fh[:, 1]] - Vh[Fh[:, 0]], Vh[Fh[:, 2]] - Vh[Fh[:, 0]])
        radial = Vh[Fh].mean(1) - c
        radial[:, 1] = 0.0
        if np.sum(fn * radial) < 0:
            Fh = Fh[:, ::-1]
        vn = vertex_normals(Vh, Fh)  # unit, (0, 0, 0) where the faces' normals cancel
        if np.any(np.linalg.norm(vn, axis=1) < 0.5):
            raise InputError(source, "brace/faces", "expected no degenerate vertex (zero normal) in the brace surface")
        Vo = Vh + t * vn
        try:
            bnd = _boundary_edges(Fh)
        except ValueError as exc:
            raise InputError(source, "brace/faces", str(exc)) from None
        n = len(Vh)
        a, b = bnd[:, 0], bnd[:, 1]
        rim = np.concatenate([np.stack([a, b, b + n], 1), np.stack([a, b + n, a + n], 1)])
        Fs = np.concatenate([Fh[:, ::-1], Fh + n, rim]) + base
        out_v.append(np.concatenate([Vh, Vo]))
        out_f.append(Fs)
        comp.append(np.full(len(Fs), h))
        inner_idx.append(base + np.arange(n))
        outer_idx.append(base + n + np.arange(n))
        base += 2 * n
    if not out_f:
        raise InputError(source, "brace/faces", "expected at least one brace triangle")
    return Shell(np.concatenate(out_v), np.concatenate(out_f), np.concatenate(comp),
                 np.concatenate(inner_idx), np.concatenate(outer_idx))


def edge_check(faces):
    """(manifold, consistent): every undirected edge used exactly twice, and each directed edge once."""
    F = np.asarray(faces, np.int64)
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    _, cu = np.unique(np.sort(e, axis=1), axis=0, return_counts=True)
    _, cd = np.unique(e, axis=0, return_counts=True)
    return bool(np.all(cu == 2)), bool(np.all(cd == 1))


def write_stl(vertices, faces, path, name="brace"):
    """Binary STL (float32), facet normals from the winding; written atomically."""
    V = np.asarray(vertices, float)
    F = np.asarray(faces, np.int64)
    tri = V[F]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    rec = np.zeros(len(F), dtype=[("n", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
    rec["n"], rec["v"] = n, tri
    header = f"brace-design {name} (metres)".encode()[:80].ljust(80, b" ")
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(header)
            fh.write(np.uint32(len(F)).tobytes())
            fh.write(rec.tobytes())


# ---------------------------------------------------------------------------------------------
# Driver
# ---------------------------------------------------------------------------------------------

HALF_NAMES = {0: "left", 1: "right"}


def split_paths(stl):
    """`brace.stl` -> {0: `brace_left.stl`, 1: `brace_right.stl`}."""
    p = Path(stl)
    return {h: p.with_name(f"{p.stem}_{n}{p.suffix or '.stl'}") for h, n in HALF_NAMES.items()}


def export(path, vtu=None, stl=None, thickness_mm=4.0, split=False, brace_vtu=None):
    """Write the requested outputs of stage file `path`; returns a dict of summaries."""
    with open_stage(path, STAGES) as f:
        return export_file(f, vtu, stl, thickness_mm, split, brace_vtu)


def export_file(f, vtu=None, stl=None, thickness_mm=4.0, split=False, brace_vtu=None):
    """Write the requested outputs of the open stage file `f`; returns a dict of summaries.

    With `split`, each half is also written to its own STL (`NAME_left.stl`, `NAME_right.stl`):
    the two halves of an undeformed brace touch along the back seam (coincident vertices), and
    a loader that welds vertices by position would join them there.
    """
    out = {}
    if vtu is not None:
        mesh = trunk_mesh(f)
        write_vtu(mesh, vtu)
        out["vtu"] = {"path": str(vtu), "points": len(mesh.points),
                      "tetra": sum(len(c.data) for c in mesh.cells if c.type == "tetra"),
                      "deformed": "state/tissue/nodes" in f}
    if stl is not None:
        out["stl"] = _export_stl(f, stl, thickness_mm, split)
    if brace_vtu is not None:
        mesh = brace_pressure_mesh(f)
        write_vtu(mesh, brace_vtu)
        out["brace_vtu"] = {"path": str(brace_vtu), "points": len(mesh.points),
                            "peak_pressure_Pa": float(mesh.point_data["pressure_Pa"].max(initial=0.0))}
    return out


def _export_stl(f, stl, thickness_mm, split):
    V, F, half, src = brace_surface(f)
    c = V.mean(0)
    if "brace/center_x_m" in f:
        c[0] = float(f["brace/center_x_m"][()])
    shell = brace_shell(V, F, half, float(thickness_mm) * 1e-3, centre=c, source=f.filename)
    manifold, consistent = edge_check(shell.faces)
    vols = [enclosed_volume(shell.vertices, shell.faces[shell.component == h]) for h in np.unique(shell.component)]
    if not (manifold and consistent and min(vols) > 0):
        raise InputError(f.filename, src, "expected a brace surface that gives a closed, outward shell "
                         f"(manifold={manifold}, consistent={consistent}, volumes={vols})")
    write_stl(shell.vertices, shell.faces, stl)
    if split:
        for h, p in split_paths(stl).items():
            sel = shell.faces[shell.component == h]
            if len(sel):
                used, inv = np.unique(sel, return_inverse=True)
                write_stl(shell.vertices[used], inv.reshape(-1, 3), p, name=f"brace {HALF_NAMES[h]} half")
    return {"path": str(stl), "triangles": len(shell.faces), "components": len(vols),
            "volume_m3": float(sum(vols)), "source": src, "thickness_mm": float(thickness_mm)}
