"""One coarse S1 run through every stage and command, checked against the files it wrote.

mesh -> init-brace -> simulate -> optimize (adjoint) are conftest's CLI chain on the coarse
pipeline; here `optimize --gradient fd` (conftest, in-process CLI), `report`, `export --split`, `inspect` and
`export-subject` run through the real CLI (a subprocess: exit codes as a user sees them). Then:
the report's tables equal the stage files' attributes (and read `/optimization@wall_s`, not the
root `wall_s`: the run's copies have the two made different); each optimisation's final
metrics are its history's last row, its first row the initial design's equilibrium, its design
inside the bounds; the figures draw the numbers they print (their matplotlib artists, through
`path=None`, not the pixels); the exports and the summary are the files' data.
"""
import csv
import math
import re
import shutil

import h5py
import meshio
import numpy as np
import pytest
import yaml
from conftest import brace
from matplotlib.collections import LineCollection
from test_export import assert_closed_outward, read_stl, weld
from test_objective_check import cobb_from_bones, contact_from_stage

import brace_cli as bc
from brace_cli.cli.testing import run_cli
from brace_cli.io.stagefile import reseal
from brace_cli.report import figures as fg
from brace_cli.report import tables as rp

ROOT_WALL_FACTOR = 7.0  # the run's opt files get a root wall_s this many times /optimization@wall_s
CSV_RTOL = 1e-9         # the CSV writes 10 significant digits


def cli(*args):
    r = run_cli(*args)
    assert r.returncode == 0, r.stderr
    return r


@pytest.fixture(scope="module")
def run(coarse_pipeline_cli, coarse_pipeline_fd, tmp_path_factory):
    """The rest of the chain on conftest's coarse CLI chain and its fd optimisation (read-only),
    in a directory of its own: S1/opt.h5 and S1/opt_fd.h5 (copies), results/, export files, the
    inspect text, the exported subject."""
    src, d = coarse_pipeline_cli, tmp_path_factory.mktemp("end_to_end")
    (d / "S1").mkdir()
    shutil.copy(src / "opt.h5", d / "S1" / "opt.h5")
    shutil.copy(coarse_pipeline_fd, d / "S1" / "opt_fd.h5")
    for name in ("opt.h5", "opt_fd.h5"):  # the root wall time made unlike the optimisation's
        with h5py.File(d / "S1" / name, "r+") as f:
            f.attrs["wall_s"] = ROOT_WALL_FACTOR * f["optimization"].attrs["wall_s"]
        reseal(d / "S1" / name)
    cli("-q", "report", d / "S1" / "opt.h5", "-o", d / "results")
    cli("-q", "export", d / "S1" / "opt.h5", "--vtu", d / "trunk.vtu", "--stl", d / "brace.stl", "--split")
    inspect_text = cli("inspect", d / "S1" / "opt.h5").stdout
    cli("-q", "export-subject", src / "mesh.h5", "-o", d / "subject")
    return {"dir": d, "src": src, "opt": d / "S1" / "opt.h5", "fd": d / "S1" / "opt_fd.h5",
            "results": d / "results", "inspect": inspect_text}


def attrs(path, group="metrics"):
    with h5py.File(path) as f:
        return dict((f[group] if group != "/" else f).attrs)


def csv_row(path, subject="S1"):
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["subject"] for r in rows] == [subject, "avg"]
    return rows[0], rows[1]


# ------------------------------------------------------------------------------------ tables

def test_subjects_table_is_the_files(run):
    row, avg = csv_row(run["results"] / "subjects.csv")
    s, m = attrs(run["opt"], "subject"), attrs(run["opt"])
    with h5py.File(run["opt"]) as f:
        tets, tris = len(f["tissue/tets"]), len(f["skin/faces"])
    assert row["sex"] == s["sex"] and float(row["age_years"]) == s["age_years"]
    assert float(row["height_cm"]) == s["height_cm"]
    assert float(row["cobb_deg"]) == pytest.approx(m["cobb_rest_deg"], rel=CSV_RTOL)
    assert int(row["tets"]) == tets and int(row["skin_triangles"]) == tris
    assert {k: v for k, v in avg.items() if k not in ("subject", "sex")} == \
        {k: v for k, v in row.items() if k not in ("subject", "sex")}  # one subject: the mean is its row


def test_cobb_table_is_the_files(run):
    """Table 2 from the adjoint file's /metrics, the force also equal to Σ w p of its pressures."""
    row, _ = csv_row(run["results"] / "cobb.csv")
    m = attrs(run["opt"])
    with h5py.File(run["opt"]) as f:
        force, _ = contact_from_stage(f, yaml.safe_load(f.attrs["config_yaml"]))
    before, after = m["cobb_rest_deg"], m["cobb_deg"]
    expect = {"cobb_before_deg": before, "cobb_after_deg": after, "reduction_deg": before - after,
              "reduction_pct": 100 * (before - after) / before, "force_N": m["total_force_N"]}
    for k, v in expect.items():
        assert float(row[k]) == pytest.approx(v, rel=CSV_RTOL), k
    assert float(row["force_N"]) == pytest.approx(force, rel=CSV_RTOL)
    md = (run["results"] / "cobb.md").read_text()
    assert f"| S1 | {before:.1f} | {after:.1f} | {before - after:.1f} |" in md


def test_timing_table_reads_the_optimisation_wall_time(run):
    """Table 3 from /optimization@{steps,wall_s} of both files; the root wall_s (7x larger in these
    copies) is not what it reads."""
    row, _ = csv_row(run["results"] / "timing.csv")
    a, f = attrs(run["opt"], "optimization"), attrs(run["fd"], "optimization")
    assert attrs(run["opt"], "/")["wall_s"] == pytest.approx(ROOT_WALL_FACTOR * a["wall_s"])
    assert a["gradient"] == "adjoint" and f["gradient"] == "fd" and f["fd_solve"] == "fresh"
    assert a["cobb"] == "epigraph" and f["cobb"] == "fixed_ends"  # optimizer.cobb: auto
    expect = {"steps": a["steps"], "time_min": a["wall_s"] / 60, "time_per_step_min": a["wall_s"] / 60 / a["steps"],
              "fd_steps": f["steps"], "fd_time_min": f["wall_s"] / 60,
              "fd_time_per_step_min": f["wall_s"] / 60 / f["steps"], "speedup_total": f["wall_s"] / a["wall_s"],
              "speedup_per_step": (f["wall_s"] / f["steps"]) / (a["wall_s"] / a["steps"])}
    for k, v in expect.items():
        assert float(row[k]) == pytest.approx(v, rel=CSV_RTOL), k


# ------------------------------------------------------------------------------ optimisation

@pytest.mark.parametrize("which", ["opt", "fd"])
def test_final_metrics_are_the_history_last_row(run, which):
    path = run[which]
    m, o = attrs(path), attrs(path, "optimization")
    with h5py.File(path) as f:
        h, cols = f["optimization/history"][()], [str(c.decode() if isinstance(c, bytes) else c)
                                                   for c in f["optimization/columns"][()]]
        design, state_design = f["optimization/design"][()], f["state/design"][()]
        bounds, gradient = f["brace/design_bounds"][()], f["state/gradient"][()]
    last = dict(zip(cols, h[-1]))
    assert cols == ["objective", "cobb_deg", "force_N", "gradient_norm", "seconds", "evaluations",
                    "projected_gradient"]
    assert len(h) == o["steps"] + 1 and o["steps"] >= 1
    assert last["objective"] == m["objective"] and last["cobb_deg"] == m["cobb_deg"]
    assert last["force_N"] == m["total_force_N"]
    assert last["gradient_norm"] == pytest.approx(np.linalg.norm(gradient), rel=1e-14)
    assert last["evaluations"] == o["evaluations"] and 0 < last["seconds"] <= o["wall_s"]
    assert np.all(np.diff(h[:, 4]) > 0) and np.all(np.diff(h[:, 5]) >= 1)  # seconds, evaluations grow
    if o["cobb"] == "fixed_ends":  # L-BFGS-B accepts a step only if it lowers L (sufficient decrease)
        assert np.all(np.diff(h[:, 0]) < 0), h[:, 0]
    else:  # SLSQP's iterates need not lower L (a merit function); the result is the least L
        assert o["cobb"] == "epigraph" and which == "opt" and h[-1, 0] == h[:, 0].min()
    assert np.array_equal(design, state_design)
    assert np.all(bounds[:, 0] <= design) and np.all(design <= bounds[:, 1]), (design, bounds)


def test_history_starts_at_the_initial_design(run):
    """Row 0 is the equilibrium at /brace/design_initial solved from rest to the optimiser's
    tolerance (`adjoint_tolerance_N` with the adjoint, `tolerance_N` with FD): what `simulate` of
    brace.h5 at that tolerance gives, exactly (the same solve); both runs start there. The
    adjoint's L is corrected for the residual (docs/objective.md): `simulate`'s to 1e-6."""
    with h5py.File(run["opt"]) as f:
        opt = yaml.safe_load(f.attrs["config_yaml"])["optimizer"]
    for which, key in (("opt", "adjoint_tolerance_N"), ("fd", "tolerance_N")):
        sim = bc.simulate(run["src"] / "brace.h5", overrides={"solver.tolerance_N": opt[key]})
        with h5py.File(run[which]) as f:
            h0 = f["optimization/history"][0]
            assert np.array_equal(f["brace/design_initial"][()], sim.design)
        assert (h0[1], h0[2]) == (sim.metrics["cobb_deg"], sim.metrics["total_force_N"]), which
        L = sim.metrics["objective"]
        assert h0[0] == (L if which == "fd" else pytest.approx(L, rel=1e-6)), which


def test_simulate_at_the_optimum_reproduces_its_metrics(run):
    """The optimum's metrics are those of its design: simulate at /optimization/design gives them
    (to the solver's tolerance: 1e-3 N on forces of ~100 N, 1e-4 relative at most)."""
    m = attrs(run["opt"])
    with h5py.File(run["opt"]) as f:
        design = f["optimization/design"][()]
    again = bc.simulate(run["src"] / "brace.h5", design=design).metrics
    assert again["objective"] == pytest.approx(m["objective"], rel=1e-4)
    assert again["total_force_N"] == pytest.approx(m["total_force_N"], rel=1e-4)


def test_adjoint_optimum_objective_is_corrected_for_the_residual(run):
    """The adjoint optimiser's solves stop at `optimizer.adjoint_tolerance_N` and its L is
    corrected for the residual (docs/objective.md): /metrics@objective equals L at the tight
    equilibrium of the same design (1e-10 N) to 1e-10, where the stored state, its residual
    above 1e-7 N, is off to first order."""
    m = attrs(run["opt"])
    with h5py.File(run["opt"]) as f:
        design = f["optimization/design"][()]
        tol = yaml.safe_load(f.attrs["config_yaml"])["optimizer"]["adjoint_tolerance_N"]
    assert 1e-7 < m["residual_N"] <= tol
    tight = bc.simulate(run["src"] / "brace.h5", design=design, overrides={"solver.tolerance_N": 1e-10}).metrics
    assert m["objective"] == pytest.approx(tight["objective"], rel=1e-10)


# ----------------------------------------------------------------------------------- figures

@pytest.fixture(scope="module")
def result(run):
    return rp.load_result(run["opt"]), rp.load_result(run["fd"], with_arrays=False)


def test_figure_files_written(run):
    for name in ("S1_trunk.png", "S1_spine.png", "S1_pressure.png", "S1_convergence.png", "cohort.png"):
        assert (run["results"] / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name


def _segment_angle_deg(seg):
    d = seg[1] - seg[0]
    return math.degrees(math.atan(d[1] / d[0]))


def test_spine_figure_draws_the_cobb_angle_it_prints(run, result):
    """Each panel prints `Cobb X° (upper–lower)`: X is the file's angle, the ends those of the
    bones (recomputed), and the two yellow endplate lines drawn meet at that angle; the centre
    line is the vertebrae's positions."""
    r, _ = result
    fig = fg.spine_figure(r)
    a = r.arrays
    idx = a["spine/bone_index"]
    names = list(a["spine/names"])
    m = r.metrics
    panels = [(fig.axes[0], "bones/rest_rotation", "bones/rest_translation", m["cobb_rest_deg"]),
              (fig.axes[1], "state/bones/rotation", "state/bones/translation", m["cobb_deg"])]
    for ax, rot, trans, cobb in panels:
        psi, i, j = cobb_from_bones(a[rot][idx], a["spine/endplate_sup"], a["spine/endplate_inf"])
        assert psi == pytest.approx(cobb, abs=1e-12)
        label = [t.get_text() for t in ax.texts if t.get_text().startswith("Cobb")]
        assert label == [f"Cobb {cobb:.1f}°  ({names[i]}–{names[j]})"]
        lines = [c for c in ax.collections if isinstance(c, LineCollection)]
        assert len(lines) == 1
        s_up, s_low = lines[0].get_segments()
        assert abs(_segment_angle_deg(s_up) - _segment_angle_deg(s_low)) == pytest.approx(cobb, abs=1e-9)
        centre = [ln for ln in ax.lines if ln.get_marker() == "o"]
        assert len(centre) == 1 and np.allclose(centre[0].get_xydata(), a[trans][idx][:, :2], rtol=0, atol=1e-15)


def test_pressure_figure_plots_the_stored_pressures(run, result):
    """The unrolled panel colours the brace vertices by their stored pressure; the title gives
    the force and the peak recomputed from the skin points (where the contact is integrated) and
    their contact area."""
    r, _ = result
    fig = fg.pressure_figure(r)
    with h5py.File(run["opt"]) as f:
        force, _ = contact_from_stage(f, yaml.safe_load(f.attrs["config_yaml"]))
        pv, v = f["state/brace/vertex_pressure_Pa"][()], f["brace/vertices"][()]
        ps, area = f["state/contact/pressure_Pa"][()], f["state/contact/area_m2"][()]
    on = pv > 0
    assert on.any() and (~on).any()
    scatter = fig.axes[0].collections[1]  # the vertices under pressure, coloured by it (kPa)
    assert np.array_equal(np.sort(scatter.get_array()), np.sort(pv[on] / 1e3))
    assert np.allclose(np.sort(scatter.get_offsets()[:, 1]), np.sort(v[on, 1] * 100), rtol=0, atol=1e-12)
    assert len(fig.axes[0].collections[0].get_offsets()) == np.count_nonzero(~on)
    title = fig._suptitle.get_text()
    numbers = re.search(r"total force (\d+) N, peak ([\d.]+) kPa, contact area (\d+) cm²", title)
    assert numbers, title
    assert int(numbers[1]) == round(force) and float(numbers[2]) == round(ps.max() / 1e3, 1)
    assert int(numbers[3]) == round(area[ps > 0].sum() * 1e4)
    assert pv.max() <= ps.max()  # the vertex map is a local mean of the skin points' pressures
    cbar = fig.axes[-1]
    assert cbar.get_ylim() == pytest.approx((0.0, pv.max() / 1e3))


def test_convergence_figure_draws_the_history(run, result):
    r, rf = result
    fig = fg.convergence_figure(r, rf)
    runs = {"adjoint": (r, run["opt"]), "finite differences": (rf, run["fd"])}
    for k, col in enumerate(["objective", "cobb_deg", "force_N", "objective"]):
        lines = fig.axes[k].lines
        drawn = {ln.get_label().split(" (")[0].split(":")[0]: ln for ln in lines if not ln.get_label().startswith("_")}
        assert set(drawn) == set(runs), k
        for name, (res, path) in runs.items():
            with h5py.File(path) as f:
                h = f["optimization/history"][()]
                o = dict(f["optimization"].attrs)
            cols = res.columns
            assert np.array_equal(drawn[name].get_ydata(), h[:, cols.index(col)])
            if k < 3:
                assert np.array_equal(drawn[name].get_xdata(), np.arange(len(h)))
                assert drawn[name].get_label() == f"{name} ({o['steps']} steps)"
            else:  # against wall time: the history's seconds, labelled with /optimization@wall_s
                x = drawn[name].get_xdata()
                assert np.allclose(x, h[:, cols.index("seconds")], rtol=1e-15) or \
                    np.allclose(x, h[:, cols.index("seconds")] / 60, rtol=1e-15)
                assert drawn[name].get_label() == f"{name}: {o['wall_s'] / 60:.2f} min"


def test_cohort_figure_draws_the_tables(run, result):
    r, rf = result
    fig = fg.cohort_figure([(r, rf)])
    m, a, f = attrs(run["opt"]), attrs(run["opt"], "optimization"), attrs(run["fd"], "optimization")
    heights = [[p.get_height() for p in ax.patches] for ax in fig.axes[:3]]
    assert heights[0] == [m["cobb_rest_deg"], m["cobb_deg"]]
    assert heights[1] == [m["total_force_N"]]
    assert heights[2] == pytest.approx([a["wall_s"] / 60, f["wall_s"] / 60], rel=1e-15)
    speedup = [t.get_text() for t in fig.axes[2].texts if t.get_text().endswith("×")]
    assert speedup == [f"{f['wall_s'] / a['wall_s']:.1f}×"]


def test_trunk_figure_title_and_displacement_scale(run, result):
    r, _ = result
    fig = fg.trunk_figure(r)
    m = r.metrics
    assert fig._suptitle.get_text().endswith(f"Cobb {m['cobb_rest_deg']:.1f}° → {m['cobb_deg']:.1f}°, "
                                             f"total contact force {m['total_force_N']:.0f} N")
    with h5py.File(run["opt"]) as f:
        n = len(f["skin/vertices"])
        u = np.linalg.norm(f["state/tissue/nodes"][()][:n] - f["skin/vertices"][()], axis=1) * 1e3
    assert fig.axes[-1].get_ylim() == pytest.approx((0.0, u.max()), rel=1e-12)  # the colour bar, mm


# ----------------------------------------------------------------------------- export, inspect

def test_export_split_from_the_cli(run):
    """`export --vtu --stl --split`: the VTU is the deformed trunk; the two halves' STLs are closed
    shells that together are the brace STL."""
    d = run["dir"]
    with h5py.File(run["opt"]) as f:
        nodes, tets = f["state/tissue/nodes"][()], f["tissue/tets"][()]
        V, half = f["state/brace/vertices"][()], f["brace/half"][()]
    m = meshio.read(d / "trunk.vtu")
    assert np.array_equal(m.points[:len(nodes)], nodes)
    assert np.array_equal([c.data for c in m.cells if c.type == "tetra"][0], tets)
    whole, _ = read_stl(d / "brace.stl")
    parts = []
    for h, name in ((0, "left"), (1, "right")):
        tri, _ = read_stl(d / f"brace_{name}.stl")
        Vw, Fw = weld(tri)
        assert_closed_outward(Vw, Fw)
        inner = V[half == h]  # every designed vertex of the half is a vertex of its STL (float32)
        assert np.min(np.linalg.norm(inner[:, None] - Vw[None], axis=2), axis=1).max() < 1e-6
        parts.append(tri)
    assert len(whole) == sum(len(t) for t in parts)
    key = lambda t: np.sort(t.reshape(len(t), -1), axis=0)  # noqa: E731 (the same triangles, as sets of rows)
    assert np.array_equal(key(np.concatenate(parts)), key(whole))


def _min_dihedral_deg(nodes, tets):
    """Smallest dihedral angle of the tetrahedra: at each edge, π − the angle between the outward
    normals of its two faces."""
    x = nodes[tets]
    faces = [(1, 2, 3), (0, 3, 2), (0, 1, 3), (0, 2, 1)]  # face opposite vertex k, outward for a positive tet
    n = np.stack([np.cross(x[:, b] - x[:, a], x[:, c] - x[:, a]) for a, b, c in faces], 1)
    n /= np.linalg.norm(n, axis=2, keepdims=True)
    angles = [np.pi - np.arccos(np.clip(np.einsum("ij,ij->i", n[:, i], n[:, j]), -1, 1))
              for i in range(4) for j in range(i + 1, 4)]
    return np.degrees(np.min(angles))


def test_inspect_prints_the_file(run):
    """`inspect`: the counts, the mesh's smallest dihedral angle (recomputed) and every metric and
    optimisation attribute as the file has them (6 significant digits)."""
    text = run["inspect"]
    with h5py.File(run["opt"]) as f:
        nodes, tets = f["tissue/nodes"][()], f["tissue/tets"][()]
        n_skin = len(f["skin/faces"])
        m, o = dict(f["metrics"].attrs), dict(f["optimization"].attrs)
    assert text.splitlines()[0].startswith(f"{run['opt']}: stage opt")
    assert f"skin {n_skin} triangles" in text and f"tissue {len(nodes)} nodes" in text
    assert f"{len(tets)} tetrahedra" in text
    dihedral = float(re.search(r"min dihedral ([\d.]+) deg", text)[1])
    assert dihedral == pytest.approx(_min_dihedral_deg(nodes, tets), abs=0.005)
    for prefix, group in (("metrics: ", m), ("optimization: ", o)):
        line = next(s for s in text.splitlines() if s.startswith(prefix))[len(prefix):]
        printed = dict(kv.split("=", 1) for kv in re.split(r", (?=\w+=)", line))
        assert set(printed) == set(group), prefix
        for k, v in group.items():
            if isinstance(v, (float, np.floating)):
                assert float(printed[k]) == pytest.approx(float(v), rel=5e-6), k
            else:
                assert printed[k] == str(v), k


def test_export_subject_from_the_cli(run):
    """`export-subject`: landmarks are the rest vertebrae (centres and endplate directions in the
    world), the skin STL is the rest skin, and the YAML points at both."""
    d = run["dir"] / "subject"
    assert sorted(p.name for p in d.iterdir()) == ["S1.yaml", "S1_landmarks.csv", "S1_skin.stl"]
    with open(d / "S1_landmarks.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    data = np.array([[float(x) for x in r[1:]] for r in rows[1:]])
    with h5py.File(run["src"] / "mesh.h5") as f:
        idx = f["spine/bone_index"][()]
        c, R = f["bones/rest_translation"][()][idx], f["bones/rest_rotation"][()][idx]
        sup = np.einsum("nij,nj->ni", R, f["spine/endplate_sup"][()])
        skin = f["skin/vertices"][()]
    assert [r[0] for r in rows[1:]] == [f"T{i}" for i in range(1, 13)] + [f"L{i}" for i in range(1, 6)]
    assert np.array_equal(data[:, :3], c) and np.allclose(data[:, 3:6], sup, rtol=0, atol=1e-15)
    tri, _ = read_stl(d / "S1_skin.stl") if (d / "S1_skin.stl").read_bytes()[:5] != b"solid" else (None, None)
    subject = yaml.safe_load((d / "S1.yaml").read_text())
    assert subject["geometry"] == {"skin": "S1_skin.stl", "landmarks": "S1_landmarks.csv", "units": "m"}
    if tri is None:  # ASCII STL
        verts = np.array([[float(v) for v in ln.split()[1:]] for ln in (d / "S1_skin.stl").read_text().splitlines()
                          if ln.strip().startswith("vertex")])
    else:
        verts = tri.reshape(-1, 3)
    assert np.array_equal(np.unique(verts, axis=0), np.unique(skin, axis=0))


# ------------------------------------------------------------------------ six design heights

def test_six_heights_through_optimize(coarse_pipeline_cli, tmp_path):
    """`init-brace --set design.n_heights=6` through simulate and optimize (12 parameters), with
    the eccentricity's lower bound 0.5 mm below the start: the gradient pushes e6 down (dL/de6 > 0),
    the first steps (a tenth of each bound's width in the scaled variables, 3 mm here) would
    pass the bound, so the optimum sits on it, with dL/de6 still > 0 there (the bound, not a
    minimum, stops it: the KKT sign)."""
    src = coarse_pipeline_cli
    brace("-q", "init-brace", src / "mesh.h5", "-o", tmp_path / "brace.h5", "--set", "design.n_heights=6",
          "--set", "brace.eccentricity_bounds_m=[-0.0005,0.03]")
    brace("-q", "simulate", tmp_path / "brace.h5", "-o", tmp_path / "sim.h5", "--gradient")
    brace("-q", "optimize", tmp_path / "sim.h5", "-o", tmp_path / "opt.h5", "--set", "optimizer.max_iterations=3",
          "--set", "optimizer.cobb=fixed_ends")
    with h5py.File(tmp_path / "sim.h5") as f:
        g0 = f["state/gradient"][()]
    with h5py.File(tmp_path / "opt.h5") as f:
        heights, bounds = f["brace/heights_m"][()], f["brace/design_bounds"][()]
        design, g = f["optimization/design"][()], f["state/gradient"][()]
        h, steps = f["optimization/history"][()], int(f["optimization"].attrs["steps"])
    assert len(heights) == 6 and np.all(np.diff(heights) > 0)
    assert design.shape == g.shape == g0.shape == (12,)
    assert np.array_equal(bounds[6:], [[-0.0005, 0.03]] * 6) and np.array_equal(bounds[:6], [[0.85, 1.1]] * 6)
    assert g0[11] > 0
    assert np.all((bounds[:, 0] <= design) & (design <= bounds[:, 1])), design
    assert design[11] == bounds[11, 0] and g[11] > 0, (design, g)
    assert steps == 3 and np.all(np.diff(h[:, 0]) < 0)
