"""The /brace group of stage files (reference surface S̄, design space, straps and hinge) and the
design vector p = (s_1..s_K, e_1..e_K): its names and its checks.

In memory the brace is a dict with the keys `scene.Model` reads (`brace_record`): the dataset
names of /brace, with `heights`, `center_x`, `k_strap`, `y_bottom`, `y_top` for `heights_m`,
`center_x_m` and the attributes `k_strap_N_per_m`, `y_bottom_m`, `y_top_m`.
"""
import numpy as np

from brace_cli.errors import DesignError, StageFileError
from brace_cli.io.schema import read_group, write_group

FIELDS = ("vertices", "faces", "half", "face_half", "strap_left", "strap_right", "hinge_point",
          "design_initial", "design_bounds", "k_reg")


def brace_record(geo, k_strap, k_reg, y_range):
    """The brace dict of a `brace.geometry.BraceGeometry` and its stiffness data."""
    return {"vertices": geo.vertices, "faces": np.asarray(geo.faces, np.int64),
            "half": np.asarray(geo.vertex_half, np.int64), "face_half": np.asarray(geo.face_half, np.int64),
            "heights": np.asarray(geo.heights, float), "center_x": float(geo.center_x),
            "design_initial": np.asarray(geo.design_initial, float),
            "design_bounds": np.asarray(geo.design_bounds, float),
            "strap_left": geo.strap_left, "strap_right": geo.strap_right, "hinge_point": geo.hinge_point,
            "k_reg": np.asarray(k_reg, float), "k_strap": float(k_strap),
            "y_bottom": float(y_range[0]), "y_top": float(y_range[1])}


def write_brace(f, b, dims):
    data = {name: b[name] for name in FIELDS}
    data["heights_m"], data["center_x_m"] = b["heights"], b["center_x"]
    write_group(f, "brace", data, dims, attrs={"k_strap_N_per_m": b["k_strap"], "y_bottom_m": b["y_bottom"],
                                               "y_top_m": b["y_top"]})


def read_brace(f, dims):
    g = read_group(f, "brace", dims)
    b = {name: g[name] for name in FIELDS}
    b["heights"], b["center_x"] = g["heights_m"], float(g["center_x_m"])
    a = g["attrs"]
    b["k_strap"] = float(a["k_strap_N_per_m"])
    b["y_bottom"], b["y_top"] = float(a["y_bottom_m"]), float(a["y_top_m"])
    check_design_space(b, f.filename)
    return b


def check_design_space(b, path):
    """The stored design space must be usable: 2K (axes [x]) or 4K ([x, z]) finite bounds with
    lower <= upper, the initial design inside them, K increasing heights."""
    K = len(b["heights"])
    lo_hi, p0 = np.asarray(b["design_bounds"], float), np.asarray(b["design_initial"], float)
    n = 4 * K if len(lo_hi) == 4 * K else 2 * K
    if lo_hi.shape != (n, 2) or not np.all(np.isfinite(lo_hi)):
        raise StageFileError(path, "/brace/design_bounds", f"expected ({2 * K}, 2) or ({4 * K}, 2) finite "
                             f"[lower, upper] rows, got shape {lo_hi.shape}")
    bad = np.flatnonzero(lo_hi[:, 0] > lo_hi[:, 1])
    if len(bad):
        k = int(bad[0])
        raise StageFileError(path, f"/brace/design_bounds[{k}]",
                             f"expected lower <= upper, got lower {lo_hi[k, 0]:g} > upper {lo_hi[k, 1]:g}")
    if p0.shape != (n,) or not np.all(np.isfinite(p0)):
        raise StageFileError(path, "/brace/design_initial", f"expected {n} finite values, got shape {p0.shape}")
    out = np.flatnonzero((p0 < lo_hi[:, 0]) | (p0 > lo_hi[:, 1]))
    if len(out):
        k = int(out[0])
        raise StageFileError(path, f"/brace/design_initial[{k}]", f"expected a value within its bounds "
                             f"[{lo_hi[k, 0]:g}, {lo_hi[k, 1]:g}], got {p0[k]:g}")
    if K < 2 or not np.all(np.diff(b["heights"]) > 0):
        raise StageFileError(path, "/brace/heights_m", "expected at least 2 strictly increasing heights")


def design_names(n, K=None):
    """Names of the n = 2K design parameters: s1..sK, e1..eK; with n = 4K (axes [x, z], K given)
    also t1..tK, f1..fK (the anterior–posterior scale and eccentricity)."""
    if K is not None and n == 4 * K:
        return [f"{c}{i + 1}" for c in "setf" for i in range(K)]
    k = n // 2
    return [f"s{i + 1}" for i in range(k)] + [f"e{i + 1}" for i in range(n - k)]


def as_design(values, source="design"):
    """A design vector as a float array of finite numbers (e in metres), or DesignError."""
    values = list(values)
    names = design_names(len(values))
    out = []
    for k, v in enumerate(values):
        try:
            x = float(v.strip() if isinstance(v, str) else v)
        except (TypeError, ValueError):
            raise DesignError(source, f"p[{k}] ({names[k]})",
                              f"expected a number (s1,..,sK,e1,..,eK; e in metres), got {_text(v)!r}") from None
        if not np.isfinite(x):
            raise DesignError(source, f"p[{k}] ({names[k]})", f"expected a finite number, got {_text(v)!r}")
        out.append(x)
    return np.array(out)


def _text(v):
    return v.strip() if isinstance(v, str) else str(v)


def check_design(p, brace, source="design"):
    """p within the brace's design bounds (2K values), or DesignError naming the parameter."""
    b = brace["design_bounds"]
    if len(p) != len(b):
        raise DesignError(source, "", f"expected {len(b)} values (s1..sK, e1..eK[, t1..tK, f1..fK]), got {len(p)}")
    names = design_names(len(b), len(brace["heights"]))
    out = (p < b[:, 0] - 1e-12) | (p > b[:, 1] + 1e-12)
    if out.any():
        k = int(np.flatnonzero(out)[0])
        unit = " m" if names[k][0] in "ef" else ""
        raise DesignError(source, f"p[{k}] ({names[k]})",
                          f"expected a value within its bounds [{b[k, 0]:g}, {b[k, 1]:g}]{unit}, got {p[k]:g}")
