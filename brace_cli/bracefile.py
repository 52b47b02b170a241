"""The /brace group of stage files (reference surface S̄, design space, contact data)."""
import numpy as np

from .stagefile import read

FIELDS = ("vertices", "faces", "half", "face_half", "quad_points", "quad_weights", "quad_half",
          "strap_left", "strap_right", "hinge_point", "node_phi")


def write_brace(f, geo, node_phi, k_strap, k_reg, bounds, initial, y_range):
    g = f.create_group("brace")
    g["vertices"], g["faces"] = geo.vertices, np.asarray(geo.faces, np.int64)
    g["half"], g["face_half"] = np.asarray(geo.vertex_half, np.int64), np.asarray(geo.face_half, np.int64)
    g["heights_m"], g["center_x_m"] = geo.heights, float(geo.center_x)
    g["design_initial"], g["design_bounds"] = np.asarray(initial, float), np.asarray(bounds, float)
    g["quad_points"], g["quad_weights"] = geo.quad_points, geo.quad_weights
    g["quad_half"] = np.asarray(geo.quad_half, np.int64)
    g["strap_left"], g["strap_right"] = geo.strap_left, geo.strap_right
    g["hinge_point"] = geo.hinge_point
    g["node_phi"] = node_phi
    g["k_reg"] = np.asarray(k_reg, float)
    g.attrs["k_strap_N_per_m"] = float(k_strap)
    g.attrs["y_bottom_m"], g.attrs["y_top_m"] = y_range


def read_brace(f):
    p = f.filename
    b = {name: read(f, f"brace/{name}", p) for name in FIELDS}
    b["heights"] = read(f, "brace/heights_m", p)
    b["center_x"] = float(read(f, "brace/center_x_m", p))
    b["design_initial"] = read(f, "brace/design_initial", p)
    b["design_bounds"] = read(f, "brace/design_bounds", p)
    b["k_reg"] = read(f, "brace/k_reg", p)
    b["k_strap"] = float(f["brace"].attrs["k_strap_N_per_m"])
    return b
