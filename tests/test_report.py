"""`brace report`: tables (exact columns, avg row = mean, values copied), figures, errors.

The stage files are synthetic and tiny (written with h5py directly): an elliptic-cylinder skin,
a fan of tetrahedra, a 17-vertebra spine with a lateral curve, and a two-half brace band.
`write_synthetic` is also used by test_export.py.
"""
import csv
import logging

import h5py
import numpy as np
import pytest
from click.testing import CliRunner

from brace_cli.cli import main
from brace_cli.errors import InputError, StageFileError
from brace_cli.report import tables as rp

NAMES = [f"T{i}" for i in range(1, 13)] + [f"L{i}" for i in range(1, 6)]


def _rot_z(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _trunk(n_around=16, n_rows=9, height=0.5, a=0.13, b=0.09):
    """Closed elliptic-cylinder skin (rows + two cap centres) and a fan of tets to axis points."""
    ys = np.linspace(0.0, height, n_rows)
    th = np.linspace(0, 2 * np.pi, n_around, endpoint=False)
    V = [np.array([a * np.sin(t), y, b * np.cos(t)]) for y in ys for t in th]
    V += [np.array([0.0, 0.0, 0.0]), np.array([0.0, height, 0.0])]
    V = np.array(V)
    bot, top = len(V) - 2, len(V) - 1
    F = []
    for i in range(n_rows - 1):
        for j in range(n_around):
            v00, v01 = i * n_around + j, i * n_around + (j + 1) % n_around
            v10, v11 = v00 + n_around, v01 + n_around
            F += [[v00, v01, v11], [v00, v11, v10]]
    for j in range(n_around):
        F.append([bot, (j + 1) % n_around, j])
        k = (n_rows - 1) * n_around
        F.append([top, k + j, k + (j + 1) % n_around])
    F = np.array(F)
    # orient outward
    c = V[F].mean(1)
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    r = c - np.array([0.0, height / 2, 0.0])
    F[np.sum(n * r, 1) < 0] = F[np.sum(n * r, 1) < 0][:, ::-1]
    # tissue: skin vertices first, then axis points per row; 3 tets per prism (axis, j, j+1)
    axis0 = len(V)
    nodes = np.concatenate([V, np.stack([np.zeros(n_rows), ys, np.zeros(n_rows)], 1)])
    T = []
    for i in range(n_rows - 1):
        for j in range(n_around):
            a0, a1 = axis0 + i, axis0 + i + 1
            p, q = i * n_around + j, i * n_around + (j + 1) % n_around
            T += [[a0, p, q, a1], [p, q, a1, q + n_around], [p, a1, p + n_around, q + n_around]]
    return V, F, nodes, np.array(T)


def _brace(rows=6, cols=7, y0=0.12, y1=0.38, a=0.14, b=0.10, gap_angle=0.5):
    """Two-half band: half 0 (left, x > 0) and half 1 (right), back seam to front edge."""
    V, F, half = [], [], []
    for h, mirror in ((0, 1.0), (1, -1.0)):
        base = len(V)
        ph = np.linspace(0.0, np.pi - gap_angle, cols)
        for y in np.linspace(y0, y1, rows):
            for p in ph:
                V.append([mirror * a * np.sin(p), y, -b * np.cos(p)])
                half.append(h)
        f = []
        for i in range(rows - 1):
            for j in range(cols - 1):
                v00 = base + i * cols + j
                f += [[v00, v00 + cols, v00 + 1], [v00 + 1, v00 + cols, v00 + cols + 1]]
        f = np.array(f)
        Vn = np.array(V)
        n = np.cross(Vn[f[:, 1]] - Vn[f[:, 0]], Vn[f[:, 2]] - Vn[f[:, 0]])
        radial = Vn[f].mean(1)
        radial[:, 1] = 0
        if np.sum(n * radial) < 0:
            f = f[:, ::-1]
        F.append(f)
    return np.array(V), np.concatenate(F), np.array(half)


def write_synthetic(path, sid="S1", gradient="adjoint", stage="opt", cobb_rest=20.0, cobb_after=12.0,
                    force=150.0, steps=8, wall_s=600.0, age=11.0, height_cm=160.0, sex="female",
                    with_state=True):
    """A tiny, self-consistent stage file. Returns a dict of the arrays written."""
    V, F, nodes, T = _trunk()
    nb = 18  # 17 vertebrae + pelvis
    ys = np.linspace(0.45, 0.05, 17)
    curve = 0.012 * np.sin(np.pi * np.clip((0.40 - ys) / 0.25, 0, 1))
    tilt = np.gradient(curve, ys) * 0.8
    t0 = np.zeros((nb, 3))
    t0[:17, 0], t0[:17, 1] = curve, ys
    R0 = np.stack([_rot_z(-a) for a in tilt] + [np.eye(3)])
    rng = np.random.default_rng(sum(map(ord, sid)))
    sample_bone = np.repeat(np.arange(nb), 4)
    sample_points = t0[sample_bone] + rng.normal(scale=0.01, size=(len(sample_bone), 3))
    BV, BF, bhalf = _brace()
    heights = np.array([0.18, 0.27, 0.34])
    att = -np.ones(len(nodes), np.int64)
    att[len(V):] = np.clip(np.searchsorted(-ys, -nodes[len(V):, 1]), 0, 16)
    out = dict(skin_vertices=V, skin_faces=F, nodes=nodes, tets=T, brace_vertices=BV, brace_faces=BF,
               brace_half=bhalf, attached=att)
    with h5py.File(path, "w") as f:
        # the stage's root wall time (reading, model building, optimising) is not the optimisation's
        # /optimization@wall_s that Table 3 reports: the two differ, so the tests can tell them apart
        f.attrs.update(dict(schema_version=1, brace_version="0.1.0", stage=stage, config_yaml="{}\n",
                            input_sha256="0" * 64, wall_s=1.7 * wall_s + 11.0))
        s = f.create_group("subject")
        s.attrs.update(dict(id=sid, sex=sex, age_years=age, height_cm=height_cm))
        f["skin/vertices"], f["skin/faces"] = V, F
        f["tissue/nodes"], f["tissue/tets"], f["tissue/attached_bone"] = nodes, T, att
        sd = h5py.string_dtype()
        f.create_dataset("bones/names", data=np.array(NAMES + ["pelvis"], dtype=sd))
        f.create_dataset("bones/kind", data=np.array(["vertebra"] * 17 + ["pelvis"], dtype=sd))
        f["bones/rest_translation"], f["bones/rest_rotation"] = t0, R0
        f["bones/sample_points"], f["bones/sample_bone"] = sample_points, sample_bone
        f.create_dataset("spine/names", data=np.array(NAMES, dtype=sd))
        f["spine/bone_index"] = np.arange(17)
        f["spine/endplate_sup"] = np.tile([1.0, 0.0, 0.0], (17, 1))
        f["spine/endplate_inf"] = np.tile([1.0, 0.0, 0.0], (17, 1))
        if stage != "mesh":
            f["brace/vertices"], f["brace/faces"], f["brace/half"] = BV, BF, bhalf
            f["brace/heights_m"] = heights
            f["brace/center_x_m"] = 0.0
            f["brace/design_initial"] = np.array([1, 1, 1, 0, 0, 0.0])
            f["brace/design_bounds"] = np.array([[0.85, 1.1]] * 3 + [[-0.03, 0.03]] * 3)
        if with_state and stage in ("sim", "opt"):
            p = np.array([1.0, 0.97, 1.0, 0.004, -0.008, 0.004])
            R = np.stack([_rot_z(0.5 * a) @ R0[k] for k, a in enumerate(tilt)] + [np.eye(3)])
            t = t0.copy()
            t[:17, 0] *= 0.5
            X = nodes.copy()
            X[:, 0] += 0.004 * np.sin(np.pi * np.clip(nodes[:, 1] / 0.5, 0, 1))
            SBV = BV.copy()
            SBV[:, 0] *= 0.98
            SBV[:, 2] += 0.001
            pressure = 3000.0 * np.exp(-((BV[:, 1] - 0.27) / 0.05) ** 2) * (BV[:, 0] < 0)
            pressure[pressure < 100] = 0.0
            f["state/design"] = p
            f["state/bones/translation"], f["state/bones/rotation"] = t, R
            f["state/tissue/nodes"] = X
            f["state/brace/vertices"], f["state/brace/vertex_pressure_Pa"] = SBV, pressure
            m = f.create_group("metrics")
            m.attrs.update(dict(cobb_rest_deg=cobb_rest, cobb_deg=cobb_after, cobb_upper_end="T5",
                                cobb_lower_end="T11", total_force_N=force, objective=0.4, W_tissue_J=0.1,
                                residual_N=1e-4, newton_iterations=7))
            out.update(state_brace=SBV, state_nodes=X, state_t=t, state_R=R, t0=t0, R0=R0,
                       sample_points=sample_points, sample_bone=sample_bone)
        if stage == "opt":
            k = np.arange(steps + 1, dtype=float)
            cobb_k = cobb_rest * 0.8 - (cobb_rest * 0.8 - cobb_after) * (1 - np.exp(-k / 3))
            hist = np.stack([1.0 - 0.5 * (1 - np.exp(-k / 3)), cobb_k,
                             force * (1 - 0.4 * np.exp(-k / 2)), np.exp(-k), wall_s * (k + 0.5) / (steps + 0.5),
                             2 * k + 1], 1)
            o = f.create_group("optimization")
            o["history"] = hist
            o.create_dataset("columns", data=np.array(["objective", "cobb_deg", "force_N", "gradient_norm",
                                                       "seconds", "evaluations"], dtype=sd))
            o.attrs.update(dict(gradient=gradient, steps=steps, evaluations=2 * steps + 1, wall_s=wall_s,
                                converged=True, message="CONVERGENCE"))
    return out


SUBJ = {  # id: (age, height, cobb_rest, cobb_after, force, steps, wall_s, fd (steps, wall_s) or None)
    "S1": (10.0, 157.0, 28.9, 15.7, 210.0, 9, 858.0, (14, 5376.0)),
    "S2": (11.0, 179.0, 5.5, 2.0, 152.0, 21, 996.0, (22, 4536.0)),
    "S10": (13.0, 168.0, 13.5, 11.7, 187.0, 17, 1392.0, None),
}


@pytest.fixture(scope="module")
def cohort(tmp_path_factory):
    root = tmp_path_factory.mktemp("work")
    paths = []
    for sid, (age, h, c0, c1, fN, st, ws, fd) in SUBJ.items():
        d = root / sid
        d.mkdir()
        write_synthetic(d / "opt.h5", sid, "adjoint", cobb_rest=c0, cobb_after=c1, force=fN, steps=st, wall_s=ws,
                        age=age, height_cm=h)
        if fd:
            write_synthetic(d / "opt_fd.h5", sid, "fd", cobb_rest=c0, cobb_after=c1 + 0.1, force=fN, steps=fd[0],
                            wall_s=fd[1], age=age, height_cm=h)
        paths.append(d / "opt.h5")
    return root, paths


@pytest.fixture(scope="module")
def report_dir(cohort, tmp_path_factory):
    _, paths = cohort
    out = tmp_path_factory.mktemp("results")
    rp.build_report(paths, out)
    return out


def _read_csv(path):
    with open(path, newline="") as fh:
        return list(csv.reader(fh))


ORDER = ["S1", "S2", "S10"]  # natural order of subject ids


def test_subjects_csv(report_dir):
    rows = _read_csv(report_dir / "subjects.csv")
    assert rows[0] == ["subject", "sex", "age_years", "height_cm", "cobb_deg", "tets", "skin_triangles"]
    assert len(rows) == 1 + len(SUBJ) + 1
    assert [r[0] for r in rows[1:]] == ORDER + ["avg"]
    V, F, nodes, T = _trunk()
    for r in rows[1:-1]:
        age, h, c0 = SUBJ[r[0]][:3]
        assert r[1] == "female"
        assert float(r[2]) == age and float(r[3]) == h and float(r[4]) == pytest.approx(c0, abs=1e-9)
        assert int(r[5]) == len(T) and int(r[6]) == len(F)
    avg = rows[-1]
    assert avg[1] == ""
    for j in range(2, 7):
        assert float(avg[j]) == pytest.approx(np.mean([float(r[j]) for r in rows[1:-1]]), rel=1e-9)


def test_cobb_csv(report_dir):
    rows = _read_csv(report_dir / "cobb.csv")
    assert rows[0] == ["subject", "cobb_before_deg", "cobb_after_deg", "reduction_deg", "reduction_pct", "force_N",
                       "N_per_deg", "strap_tension_N", "peak_pressure_kPa"]
    assert len(rows) == len(SUBJ) + 2
    for r in rows[1:-1]:
        _, _, c0, c1, fN = SUBJ[r[0]][:5]
        v = [float(x) for x in r[1:6]]
        assert v == pytest.approx([c0, c1, c0 - c1, 100 * (c0 - c1) / c0, fN], rel=1e-9)
        assert r[6] == "" if c0 <= c1 else float(r[6]) == pytest.approx(fN / (c0 - c1), rel=1e-9)
        assert r[7:] == ["", ""]  # these files have no strap tension or peak pressure
    for j in range(1, 6):
        assert float(rows[-1][j]) == pytest.approx(np.mean([float(r[j]) for r in rows[1:-1]]), rel=1e-9)
    assert rows[-1][0] == "avg"


def test_timing_csv(report_dir):
    rows = _read_csv(report_dir / "timing.csv")
    assert rows[0] == ["subject", "steps", "time_min", "time_per_step_min", "fd_steps", "fd_time_min",
                       "fd_time_per_step_min", "speedup_total", "speedup_per_step"]
    assert len(rows) == len(SUBJ) + 2
    for r in rows[1:-1]:
        st, ws, fd = SUBJ[r[0]][5:]
        assert int(r[1]) == st
        assert float(r[2]) == pytest.approx(ws / 60, rel=1e-9)
        assert float(r[3]) == pytest.approx(ws / 60 / st, rel=1e-9)
        if fd is None:
            assert r[4:] == [""] * 5
        else:
            fs, fw = fd
            assert int(r[4]) == fs
            assert float(r[5]) == pytest.approx(fw / 60, rel=1e-9)
            assert float(r[6]) == pytest.approx(fw / 60 / fs, rel=1e-9)
            assert float(r[7]) == pytest.approx(fw / ws, rel=1e-9)
            assert float(r[8]) == pytest.approx((fw / fs) / (ws / st), rel=1e-9)
    avg = rows[-1]
    for j in range(1, 9):  # mean over the subjects that have a value (speed-up: mean of the ratios)
        vals = [float(r[j]) for r in rows[1:-1] if r[j] != ""]
        assert float(avg[j]) == pytest.approx(np.mean(vals), rel=1e-9)


def test_markdown_copies(report_dir):
    for name, ncol in (("subjects", 7), ("cobb", 9), ("timing", 9)):
        lines = (report_dir / f"{name}.md").read_text().strip().splitlines()
        table = [ln for ln in lines if ln.startswith("|")]
        assert len(table) == 2 + len(SUBJ) + 1  # header, separator, subjects, avg
        assert table[-1].startswith("| avg")
        assert "±" in table[-1]
        assert all(ln.count("|") == ncol + 1 for ln in table)
    cobb = (report_dir / "cobb.md").read_text()
    c0 = [SUBJ[s][2] for s in ORDER]
    assert f"{np.mean(c0):.1f} ± {np.std(c0, ddof=1):.1f}" in cobb


def test_figures_written(report_dir):
    names = [f"{s}_{k}.png" for s in ORDER for k in ("trunk", "spine", "pressure", "convergence")] + ["cohort.png"]
    for n in names:
        p = report_dir / n
        assert p.exists(), n
        assert p.stat().st_size > 10_000, n
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(report_dir.glob("*.tmp"))


def test_pairing(cohort):
    root, paths = cohort
    pairs = rp.pair_inputs(paths)
    assert [fd is not None for _, fd in pairs] == [True, True, False]
    # a glob that also matches the fd files: they are not subjects of their own
    both = sorted(root.glob("*/opt*.h5"))
    assert len(both) == 5
    assert len(rp.pair_inputs(both)) == 3
    assert all(fd is None for _, fd in rp.pair_inputs(paths, fd_suffix="_nope"))


def test_cli_report_tables_only(cohort, tmp_path):
    root, _ = cohort
    out = tmp_path / "res"
    files = [str(p) for p in sorted(root.glob("*/opt*.h5"))]
    r = CliRunner().invoke(main, ["report", *files, "-o", str(out), "--no-figures"])
    assert r.exit_code == 0, r.output
    assert len(_read_csv(out / "cobb.csv")) == len(SUBJ) + 2
    assert not list(out.glob("*.png"))
    assert "report: 3 subjects" in r.stderr


def test_cli_report_no_fd_suffix(cohort, tmp_path):
    root, paths = cohort
    out = tmp_path / "res"
    r = CliRunner().invoke(main, ["report", str(paths[0]), "-o", str(out), "--no-figures", "--fd-suffix", "_x"])
    assert r.exit_code == 0, r.output
    rows = _read_csv(out / "timing.csv")
    assert len(rows) == 3 and rows[1][4:] == [""] * 5 and rows[2][4:] == [""] * 5


def test_summary_logged(cohort, tmp_path, caplog):
    _, paths = cohort
    with caplog.at_level(logging.INFO, logger="brace.report"):
        rp.build_report(paths[:2], tmp_path, figures=False)
    text = caplog.text
    assert "report: 2 subjects" in text and "speed-up" in text and "Cobb" in text


def test_bad_inputs(tmp_path):
    good = tmp_path / "g" / "opt.h5"
    good.parent.mkdir()
    write_synthetic(good)
    # wrong stage
    sim = tmp_path / "sim.h5"
    write_synthetic(sim, stage="sim")
    with pytest.raises(StageFileError):
        rp.load_result(sim)
    # missing metric attribute
    bad = tmp_path / "b" / "opt.h5"
    bad.parent.mkdir()
    write_synthetic(bad, sid="S9")
    with h5py.File(bad, "r+") as f:
        del f["metrics"].attrs["total_force_N"]
    with pytest.raises(InputError) as e:
        rp.load_result(bad)
    assert "/metrics@total_force_N" in str(e.value) and str(bad) in str(e.value)
    # wrong shape of a figure dataset
    bad2 = tmp_path / "c" / "opt.h5"
    bad2.parent.mkdir()
    write_synthetic(bad2, sid="S8")
    with h5py.File(bad2, "r+") as f:
        del f["state/brace/vertex_pressure_Pa"]
        f["state/brace/vertex_pressure_Pa"] = np.zeros(3)
    with pytest.raises(InputError, match="pressure_Pa"):
        rp.load_result(bad2)
    # duplicate subject ids
    dup = tmp_path / "d" / "opt.h5"
    dup.parent.mkdir()
    write_synthetic(dup, sid="S1")
    with pytest.raises(InputError, match="one file per subject"):
        rp.load_cohort([good, dup])
    # through the CLI: one line, exit code of the error class, no partial output
    out = tmp_path / "res"
    for args, code in (([str(bad)], 2), ([str(sim)], 4), ([str(tmp_path / "none.h5")], 4)):
        r = CliRunner().invoke(main, ["report", *args, "-o", str(out)])
        assert r.exit_code == code, r.output
        assert r.stderr.startswith("error: ") and len(r.stderr.strip().splitlines()) == 1
    assert not out.exists() or not list(out.iterdir())


def test_fd_file_checked(tmp_path):
    d = tmp_path / "S1"
    d.mkdir()
    write_synthetic(d / "opt.h5", "S1")
    write_synthetic(d / "opt_fd.h5", "S1", gradient="adjoint")  # not an fd run
    with pytest.raises(InputError, match="gradient"):
        rp.load_cohort([d / "opt.h5"])
    write_synthetic(d / "opt_fd.h5", "S2", gradient="fd")  # another subject
    with pytest.raises(InputError, match="subject"):
        rp.load_cohort([d / "opt.h5"])


def test_single_subject_markdown_has_no_std(tmp_path):
    d = tmp_path / "S1"
    d.mkdir()
    write_synthetic(d / "opt.h5", "S1")
    rp.build_report([d / "opt.h5"], tmp_path / "r", figures=False)
    last = (tmp_path / "r" / "cobb.md").read_text().strip().splitlines()[-1]
    assert last.startswith("| avg") and "±" not in last and "nan" not in last
