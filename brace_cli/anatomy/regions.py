"""Soft-tissue regions: one label per tetrahedron, each region with its own material.

A tetrahedron is labelled by its centroid c, in this order (the first rule that holds wins),
for the regions the `tissue:` section lists (``tissue.regions``; the others are skipped):

* ``outer_layer``: depth < ``outer_layer.thickness_m``: skin, subcutaneous fat and the
  muscles of the trunk wall, depth the mean over the tet's four nodes of their distance to
  the skin surface (the linear interpolant of the distance at c);
* ``thoracic_cavity``: between the heights of the ``top_level`` and ``bottom_level`` vertebra
  centres (the diaphragm), deeper than the chest wall (depth >= ``ribs.skin_margin_over_height``
  H + ``inside_ribs_m``, the ribs and the intercostal muscles, and than the outer layer) and
  outside the spinal column: the lungs and the mediastinum;
* ``abdominal_cavity``: below the diaphragm, deeper than the outer layer, in front of the
  frontal plane of the vertebral-body centres and outside the spinal column: the viscera;
* ``trunk``: everything else (with no region listed: the whole mesh; with regions: the spinal
  column, the back muscles behind it and the psoas beside it).

The spinal column at height y is |x - x_s(y)| < w(y) and z < z_s(y) + d(y): (x_s, z_s) the
vertebral-body centre line, w the body half-width plus the rib tubercle offset (where the ribs
turn around the lungs), d the body half-depth, all interpolated between vertebrae.
Sources and the materials: docs/calibration.md.
"""
from __future__ import annotations

import numpy as np

from brace_cli.geometry.triangles import closest_points
from brace_cli.io.config import TISSUE_REGIONS, VERTEBRAE

#: Every region a pipeline may list, in labelling order; `trunk` (the rest) is always index 0.
REGIONS = TISSUE_REGIONS
REMAINDER = "trunk"


def region_names(tissue):
    """The region names of a configuration's `tissue` section: `trunk` first, then the listed
    regions in the order of REGIONS (the labels are indices into this list)."""
    listed = set(tissue["regions"] or [])
    return [REMAINDER] + [r for r in REGIONS if r in listed]


def _column(y, centres, H, acfg):
    """(x_s, z_s, w, d) of the spinal column at heights y (interpolated over the vertebrae)."""
    sp, rb = acfg["spine"], acfg["ribs"]
    hw = np.linspace(sp["body_half_width_T1_over_height"], sp["body_half_width_L5_over_height"], len(centres)) * H
    hd = hw * sp["body_depth_over_width"]
    order = np.argsort(centres[:, 1])  # np.interp needs ascending heights (T1 is the top)
    cy = centres[order, 1]
    f = lambda v: np.interp(y, cy, v[order])  # noqa: E731
    return f(centres[:, 0]), f(centres[:, 2]), f(hw) + rb["tubercle_offset_over_height"] * H, f(hd)


def label_tets(nodes, tets, skin_vertices, skin_faces, vertebra_centres, height_m, acfg, tissue):
    """Region label (nt,) int64 of every tetrahedron and the region names (see module).

    ``vertebra_centres`` (17,3) T1..L5; ``acfg`` the resolved `anatomy:` section; ``tissue`` the
    `tissue:` section. With no region listed every label is 0 (`trunk`) and nothing is computed.
    """
    names = region_names(tissue)
    tets = np.asarray(tets, np.int64)
    label = np.zeros(len(tets), np.int64)
    if len(names) == 1 or len(tets) == 0:
        return label, names
    nodes = np.asarray(nodes, float)
    c = nodes[tets].mean(axis=1)
    # depth at the nodes, averaged over each tet (a fifth of the points of the centroids)
    depth = closest_points(nodes, skin_vertices, skin_faces)[1][tets].mean(axis=1)
    xs, zs, w, d = _column(c[:, 1], np.asarray(vertebra_centres, float), height_m, acfg)
    in_column = (np.abs(c[:, 0] - xs) < w) & (c[:, 2] < zs + d)
    level_y = lambda name: float(vertebra_centres[VERTEBRAE.index(name), 1])  # noqa: E731
    th = tissue["thoracic_cavity"]
    y_top, y_dia = level_y(th["top_level"]), level_y(th["bottom_level"])
    t_out = tissue["outer_layer"]["thickness_m"] if "outer_layer" in names else 0.0
    d_rib = acfg["ribs"]["skin_margin_over_height"] * height_m + th["inside_ribs_m"]
    rules = {
        "outer_layer": depth < t_out,
        "thoracic_cavity": (c[:, 1] >= y_dia) & (c[:, 1] <= y_top) & (depth >= max(d_rib, t_out)) & ~in_column,
        "abdominal_cavity": (c[:, 1] < y_dia) & (depth >= t_out) & (c[:, 2] > zs) & ~in_column,
    }
    free = np.ones(len(tets), bool)
    for i, name in enumerate(names[1:], start=1):
        hit = free & rules[name]
        label[hit] = i
        free &= ~hit
    return label, names
