"""End to end on a coarse S1: mesh -> init-brace -> simulate -> optimize, through the Python
API and the CLI.

Checks the braced mechanics (convergence, plausible force, corrective sign, free-body brace),
the adjoint gradient against central differences, that the README's API example gives the
CLI's stage files, that stage files are deterministic, and that docs/hdf5.md and the files
agree both ways.
"""
import contextlib
import io
import os
import re
import shutil

import h5py
import meshio
import numpy as np
import pytest
from click.testing import CliRunner
from conftest import COARSE, HAND_DESIGN, ROOT, brace

import brace_cli as bc
from brace_cli.cli import main
from brace_cli.mechanics.layout import State
from brace_cli.mechanics.sensitivity import mixed_parameter_product
from brace_cli.stages.engine import model_of


@pytest.fixture(scope="module")
def work(coarse_s1):
    """mesh.h5, brace.h5, sim.h5 (--gradient) of a coarse S1 (conftest.py, shared)."""
    return coarse_s1


def metrics(path):
    with h5py.File(path) as f:
        return dict(f["metrics"].attrs)


def test_braced_equilibrium_converges_with_plausible_force(work):
    m = metrics(work / "sim.h5")
    assert m["residual_N"] <= 1e-3
    # docs/parameters.md: k_strap 500 N/m is chosen for an initial braced force of 100-200 N on the
    # shipped subjects; a force off by a factor of 2 either way leaves the window (the exact
    # value against the pressures: test_objective_check.py)
    assert 100.0 <= m["total_force_N"] <= 200.0, m["total_force_N"]
    assert abs(m["cobb_rest_deg"] - 28.9) < 0.5


def test_corrective_design_lowers_cobb_mirrored_raises(work):
    """S1 is convex right (-x): pushing the apex toward +x corrects, the mirror worsens."""
    good = bc.simulate(work / "brace.h5", design=[1, 1, 1, -0.02, 0.02, -0.02]).metrics["cobb_deg"]
    bad = bc.simulate(work / "brace.h5", design=[1, 1, 1, 0.02, -0.02, 0.02]).metrics["cobb_deg"]
    rest = metrics(work / "sim.h5")["cobb_rest_deg"]
    assert good < rest < bad, (good, rest, bad)


def test_brace_is_a_free_body(work):
    """At equilibrium the contact forces on the brace balance the regularisation exactly
    (the strap is internal to the brace): Σ f_contact = k_t t, and both are small."""
    model = model_of(work / "sim.h5")
    with h5py.File(work / "sim.h5") as f:
        st = State(f["state/brace/dofs"][()], f["state/bones/translation"][()],
                   f["state/bones/rotation"][()], f["state/tissue/nodes"][()])
    ev = model.system.evaluate(st, gradient=True)
    c = ev.term_evals["contact"]
    brace_slots = np.isin(c.grad_index, model.contact.frame_q[:, 0])  # the halves' origins: ∂o/∂t = I
    f_on_brace = -c.grad[brace_slots].sum(axis=0)          # contact force on the brace
    k_t = model.system.terms[-1].k[:3]
    assert np.allclose(f_on_brace, k_t * st.q[:3], atol=2e-3), (f_on_brace, k_t * st.q[:3])
    total = metrics(work / "sim.h5")["total_force_N"]
    assert np.linalg.norm(f_on_brace) < 0.2 * total


def test_brace_touching_nothing_gives_unbraced_state(work):
    bc.simulate(work / "brace.h5", overrides={"brace.k_strap_N_per_m": 0}).save(work / "loose.h5")
    m = metrics(work / "loose.h5")
    assert m["total_force_N"] == 0.0
    assert abs(m["cobb_deg"] - m["cobb_rest_deg"]) < 1e-9
    with h5py.File(work / "loose.h5") as f:
        assert np.allclose(f["state/tissue/nodes"][()], f["tissue/nodes"][()], atol=1e-12)


def test_optimize_writes_history_and_lowers_objective(work):
    """Three L-BFGS-B iterations on the 7.7k-tet S1: the cap is honoured, every accepted step
    lowers L (the line search's sufficient decrease), the final metrics are the last row, and the
    design is inside its bounds."""
    brace("-q", "optimize", work / "sim.h5", "-o", work / "opt.h5", "--set", "optimizer.max_iterations=3",
          "--set", "optimizer.cobb=fixed_ends")
    with h5py.File(work / "opt.h5") as f:
        h = f["optimization/history"][()]
        assert f["optimization"].attrs["gradient"] == "adjoint"
        assert [c.decode() if isinstance(c, bytes) else c for c in f["optimization/columns"][()]][0] == "objective"
        steps, m = int(f["optimization"].attrs["steps"]), dict(f["metrics"].attrs)
        design, bounds = f["optimization/design"][()], f["brace/design_bounds"][()]
    assert h.shape[1] == 7 and len(h) >= 2
    assert h[-1, 0] < h[0, 0]
    assert 1 <= steps <= 3 and len(h) == steps + 1
    assert np.all(np.diff(h[:, 0]) < 0), h[:, 0]
    assert (h[-1, 0], h[-1, 1], h[-1, 2]) == (m["objective"], m["cobb_deg"], m["total_force_N"])
    assert np.all((bounds[:, 0] <= design) & (design <= bounds[:, 1]))


DOC_ROW = re.compile(r"^- `([^`]+)` \(([a-z \[\]]+)\)(.*)$", re.M)


def documented_paths():
    """(path, required stages, optional stages, attribute names, any attributes) per row of
    docs/hdf5.md's machine-checked list: `- `PATH` (stage stage [optional stage]) — text`; a
    group's attributes are the backticked names after `attrs` (`attrs: prose` allows any)."""
    rows = []
    for path, stages, rest in DOC_ROW.findall((ROOT / "docs/hdf5.md").read_text()):
        optional = " ".join(re.findall(r"\[([a-z ]+)\]", stages)).split()
        required = re.sub(r"\[[a-z ]+\]", "", stages).split()
        after = rest.split("attrs", 1)[1] if "attrs" in rest else ""
        free = after.startswith(":")
        names = set() if free else set(re.findall(r"`([A-Za-z_][A-Za-z_0-9]*)`", after))
        rows.append((path, set(required), set(optional), names, free))
    assert len(rows) > 50
    return rows


def _documented(rows):
    """({(group, stage): its documented attribute names, None for any}, the required
    (group, stage, attribute or None))."""
    allowed, required = {}, set()
    for path, req, opt, names, free in rows:
        group, attr = path.split("/@") if "/@" in path else (path, None)
        group = group or "/"
        for stage in req | opt:
            key = (group, stage)
            if free:
                allowed[key] = None
            elif allowed.get(key, set()) is not None:
                allowed[key] = allowed.get(key, set()) | names | ({attr} if attr else set())
        for stage in req:
            required |= {(group, stage, attr)} | {(group, stage, a) for a in names}
    return allowed, required


def schema_problems(files):
    """(missing, undocumented) of stage files against docs/hdf5.md: documented paths and
    attributes absent from a file of their stage, and objects or attributes of a file not
    documented for its stage."""
    allowed, required = _documented(documented_paths())
    missing, undocumented = [], []
    for path in files:
        with h5py.File(path) as f:
            stage = str(f.attrs["stage"])
            objs = _objects(f)
            for group, st, attr in sorted(required, key=str):
                if st == stage and not (group in objs and (attr is None or attr in objs[group].attrs)):
                    missing.append(f"{group}{'/@' + attr if attr else ''} in {path.name} ({stage})")
            for name, obj in objs.items():
                if (name, stage) not in allowed:
                    inner = isinstance(obj, h5py.Group) and any(g.startswith(name.rstrip("/") + "/") and st == stage
                                                                for g, st in allowed)
                    if not inner or len(obj.attrs):
                        undocumented.append(f"{name} in {path.name} ({stage})")
                    continue
                names = allowed[(name, stage)]
                undocumented += [f"{name}/@{k} in {path.name} ({stage})" for k in obj.attrs
                                 if names is not None and k not in names]
    return missing, undocumented


def schema_files(coarse_s1, coarse_pipeline_cli, coarse_pipeline_fd):
    """Every kind of stage file the code writes: mesh, brace, sim with and without the gradient,
    opt of the adjoint and of the fd optimiser (each a session fixture: no test order)."""
    files = [coarse_s1 / n for n in ("mesh.h5", "brace.h5", "sim.h5")]
    files += [coarse_pipeline_cli / n for n in ("mesh.h5", "brace.h5", "sim.h5", "opt.h5")]
    return files + [coarse_pipeline_fd]


def test_hdf5_doc_matches_files(coarse_s1, coarse_pipeline_cli, coarse_pipeline_fd):
    """Both ways, whatever the test order: every documented path and attribute is in every
    file of its stages, and every object and attribute of the files (all four stages, sim with
    and without the gradient, opt of both gradients) is documented for its stage."""
    files = schema_files(coarse_s1, coarse_pipeline_cli, coarse_pipeline_fd)
    with h5py.File(files[2]) as a, h5py.File(files[5]) as b, h5py.File(files[-1]) as c:
        assert "state/gradient" in a and "state/gradient" not in b  # sim with and without
        assert c["optimization"].attrs["gradient"] == "fd" and c["optimization"].attrs["fd_solve"] == "fresh"
    stages = set()
    for p in files:
        with h5py.File(p) as f:
            stages.add(str(f.attrs["stage"]))
    assert sorted(stages) == ["brace", "mesh", "opt", "sim"]
    missing, undocumented = schema_problems(files)
    assert not missing, missing
    assert not undocumented, undocumented


def test_hdf5_doc_check_sees_both_directions(coarse_pipeline_cli, tmp_path):
    """The check itself: an opt file with one documented attribute renamed and one documented
    dataset removed is reported, each way, exactly."""
    bad = tmp_path / "opt.h5"
    shutil.copy(coarse_pipeline_cli / "opt.h5", bad)
    with h5py.File(bad, "r+") as f:
        f["metrics"].attrs["total_force"] = f["metrics"].attrs["total_force_N"]
        del f["metrics"].attrs["total_force_N"]
        del f["state/contact/area_m2"]
    missing, undocumented = schema_problems([bad])
    assert missing == ["/metrics/@total_force_N in opt.h5 (opt)", "/state/contact/area_m2 in opt.h5 (opt)"]
    assert undocumented == ["/metrics/@total_force in opt.h5 (opt)"]


# Attributes that are wall-clock times, different on every run by nature (docs/design.md 7):
# the root `wall_s`, every attribute of /timing, and `content_sha256`, the integrity digest
# over all datasets *and* attributes (stagefile.content_digest), which therefore covers them.
# Between the Python API's in-memory chain and the CLI's files also the input's SHA-256 (the
# CLI's input files differ in their times; the in-memory chain has no input file), the
# optimisation's wall time and the history's `seconds` column.
TIMING_ATTRS = {("/", "wall_s"), ("/", "content_sha256")}
TIMING_GROUPS = {"/timing"}
PROVENANCE_ATTRS = TIMING_ATTRS | {("/", "input_sha256"), ("/optimization", "wall_s")}


def _objects(f):
    objs = {"/": f}
    f.visititems(lambda n, o: objs.__setitem__("/" + n, o))
    return objs


def assert_identical_stage_files(path_a, path_b, skip=TIMING_ATTRS):
    """Same objects; every dataset bitwise equal (dtype, shape, bytes); every attribute equal
    except the timing ones above (`skip`; with PROVENANCE_ATTRS the history's seconds too)."""
    with h5py.File(path_a) as a, h5py.File(path_b) as b:
        oa, ob = _objects(a), _objects(b)
        assert sorted(oa) == sorted(ob)
        n_data = 0
        for name, obj in oa.items():
            other = ob[name]
            if isinstance(obj, h5py.Dataset):
                x, y = np.asarray(obj[()]), np.asarray(other[()])
                if name == "/optimization/history" and skip is PROVENANCE_ATTRS:
                    x, y = np.delete(x, 4, axis=1), np.delete(y, 4, axis=1)  # the wall time column
                assert x.dtype == y.dtype and x.shape == y.shape, name
                if x.dtype.kind == "O":
                    assert x.tolist() == y.tolist(), name
                else:
                    assert x.tobytes() == y.tobytes(), name
                n_data += 1
            if name in TIMING_GROUPS:
                continue
            keys = {k for k in obj.attrs if (name, k) not in skip}
            assert keys == {k for k in other.attrs if (name, k) not in skip}, name
            for k in keys:
                assert np.asarray(obj.attrs[k]).tobytes() == np.asarray(other.attrs[k]).tobytes(), (name, k)
    assert n_data > 20
    return n_data


def assert_same_stage(a, b):
    """Two stage objects hold the same data (wall times and file provenance aside: the
    optimisation's wall_s and its history's `seconds` column)."""
    assert type(a) is type(b) and a.config_yaml == b.config_yaml and a.metrics == b.metrics
    ta, tb = vars(a.trunk), vars(b.trunk)
    assert ta.keys() == tb.keys()
    for k in ta:
        x, y = ta[k], tb[k]
        same = x == y if isinstance(x, dict) or x is None else np.array_equal(np.asarray(x), np.asarray(y))
        assert same, k
    for part in ("brace", "state", "optimization"):
        x, y = getattr(a, part, None), getattr(b, part, None)
        assert (x is None) == (y is None), part
        for k in (x or {}):
            u, v = x[k], y[k]
            if (part, k) == ("optimization", "history"):
                u, v = np.delete(u, 4, axis=1), np.delete(v, 4, axis=1)
            if (part, k) == ("optimization", "attrs"):
                u, v = ({n: w for n, w in d.items() if n != "wall_s"} for d in (u, v))
            same = u == v if isinstance(u, (dict, str, float)) else np.array_equal(u, v)
            assert same, (part, k)


def readme_example():
    """The README's Python example, as written."""
    blocks = re.findall(r"```python\n(.*?)```", (ROOT / "README.md").read_text(), re.S)
    return next(b for b in blocks if "import brace_cli as bc" in b)


def test_api_example_runs_as_written_and_gives_the_cli_files(coarse_pipeline_cli, tmp_path, monkeypatch):
    """The README example, run as written (in a directory with the repository's subjects/ and
    pipelines/), gives the stage files of the CLI chain mesh -> init-brace -> simulate
    --design -> optimize, dataset by dataset and attribute by attribute (times and the input
    files' SHA-256 aside); its stage objects hold what their files hold; what it prints is
    what the CLI's files say."""
    code = readme_example()
    assert 'bc.mesh("subjects/S1.yaml", pipeline="pipelines/coarse.yaml")' in code
    assert "bc.simulate(brace, design=[1, 1, 1, -0.02, 0.02, -0.02])" in code  # the CLI's HAND_DESIGN
    assert [float(v) for v in HAND_DESIGN.split(",")] == [1, 1, 1, -0.02, 0.02, -0.02]
    for d in ("subjects", "pipelines"):
        os.symlink(ROOT / d, tmp_path / d)
    monkeypatch.chdir(tmp_path)
    ns, printed = {}, io.StringIO()
    with contextlib.redirect_stdout(printed):
        exec(compile(code, "README.md", "exec"), ns)  # the README's own code
    cli = coarse_pipeline_cli
    stages = {"mesh": ns["trunk"], "brace": ns["brace"], "sim": ns["eq"], "opt": ns["opt"]}
    for name, stage in stages.items():
        if name != "opt":
            stage.save(tmp_path / f"{name}.h5")
        api_file = tmp_path / "work/S1/opt.h5" if name == "opt" else tmp_path / f"{name}.h5"
        skip = TIMING_ATTRS if name == "mesh" else PROVENANCE_ATTRS  # the mesh's input is the subject file
        assert_identical_stage_files(cli / f"{name}.h5", api_file, skip=skip)
        with h5py.File(cli / f"{name}.h5") as f:
            assert set(stage.metrics) == set(f["metrics"].attrs)
        assert stage.input_sha256 == ("" if name != "mesh" else bc.load(cli / "mesh.h5").input_sha256)
    assert_same_stage(ns["again"], ns["opt"])
    assert_same_stage(bc.load(cli / "opt.h5"), ns["opt"])
    with h5py.File(cli / "sim.h5") as s, h5py.File(cli / "opt.h5") as o:
        cobb, force = s["metrics"].attrs["cobb_deg"], o["metrics"].attrs["total_force_N"]
        design = o["optimization/design"][()]
    words = printed.getvalue().split()
    assert float(words[0]) == cobb and float(words[1]) == force
    assert np.array_equal(ns["opt"].design, design) and np.array_equal(ns["eq"].design, [1, 1, 1, -0.02, 0.02, -0.02])


def test_mesh_is_deterministic(work, tmp_path):
    """The CLI's mesh (with --vtu) equals the Python API's mesh.h5 of conftest, and its VTU is
    the stage's tissue mesh."""
    brace("-q", "mesh", ROOT / "subjects/S1.yaml", "-o", tmp_path / "again.h5", *COARSE, "--vtu", tmp_path / "m.vtu")
    assert_identical_stage_files(work / "mesh.h5", tmp_path / "again.h5")
    vtu = meshio.read(tmp_path / "m.vtu")
    with h5py.File(work / "mesh.h5") as f:
        assert np.array_equal(vtu.points, f["tissue/nodes"][()])
        assert np.array_equal(vtu.cells_dict["tetra"], f["tissue/tets"][()])
        assert np.array_equal(vtu.point_data["attached_bone"], f["tissue/attached_bone"][()])


def test_applied_load_cli_and_api(work, tmp_path):
    """`simulate --load T8:10,0,0:` (CLI) and extra_loads (API) give the same equilibrium, with
    the load stored in the configuration. The trunk is a cantilever on the fixed pelvis: a
    lateral push on T8 toward +x moves the spine that way, the more the farther from the pelvis
    (L5 < T8 < T1, the part above T8 carried along)."""
    load = {"bone": "T8", "force_N": [10.0, 0.0, 0.0], "moment_Nm": [0.0, 0.0, 0.0]}
    brace("-q", "simulate", work / "mesh.h5", "-o", tmp_path / "load.h5", "--load", "T8:10,0,0:")
    api = bc.simulate(work / "mesh.h5", extra_loads=[load])
    cli = bc.load(tmp_path / "load.h5")
    assert cli.config["scene"]["loads"] == [load] == api.config["scene"]["loads"]
    assert all(np.array_equal(cli.state[k], api.state[k]) for k in api.state) and cli.state.keys() == api.state.keys()
    rest = bc.simulate(work / "mesh.h5")
    names = list(cli.trunk.bone_names)
    dx = {n: cli.state["bones/translation"][names.index(n), 0] - rest.state["bones/translation"][names.index(n), 0]
          for n in ("T1", "T8", "L5")}
    assert 0 < dx["L5"] < dx["T8"] < dx["T1"], dx


def test_init_brace_and_simulate_are_deterministic(work, tmp_path):
    """The same input file run twice gives identical datasets: init-brace, and simulate with
    the adjoint gradient (Newton, CHOLMOD and the contact assignment are all deterministic)."""
    brace("-q", "init-brace", work / "mesh.h5", "-o", tmp_path / "brace.h5")
    assert_identical_stage_files(work / "brace.h5", tmp_path / "brace.h5")
    brace("-q", "simulate", work / "brace.h5", "-o", tmp_path / "sim.h5", "--gradient")
    n = assert_identical_stage_files(work / "sim.h5", tmp_path / "sim.h5")
    with h5py.File(tmp_path / "sim.h5") as f:
        assert "state/gradient" in f and "state/tissue/nodes" in f and n >= 30


def test_design_derivative_of_forces_taylor(work):
    """∂f/∂p at a fixed braced state: vᵀ ∂²W/∂x∂p vs central differences of g(p)·v,
    with O(h²) remainders (the contact energy is C² in the state and p)."""
    model = model_of(work / "sim.h5")
    with h5py.File(work / "sim.h5") as f:
        st = State(f["state/brace/dofs"][()], f["state/bones/translation"][()],
                   f["state/bones/rotation"][()], f["state/tissue/nodes"][()])
    sysm = model.system
    rng = np.random.default_rng(3)
    v = rng.normal(size=model.layout.n)
    p0 = model.brace_map.p.copy()
    ev = sysm.evaluate(st, gradient=True, hessian=True, project=False)
    code = mixed_parameter_product(sysm, ev, v)
    d = rng.normal(size=len(p0)) * np.r_[[0.01] * 3, [0.005] * 3]
    exact = code @ d

    def gv(h):
        model.set_design(p0 + h * d)
        return sysm.evaluate(st, gradient=True).grad @ v

    g0 = gv(0.0)
    hs = 0.5 ** np.arange(2, 10)
    rem = np.array([abs(gv(h) - g0 - h * exact) for h in hs])
    model.set_design(p0)
    rates = np.log2(rem[:-1] / rem[1:])
    assert np.median(rates) == pytest.approx(2.0, abs=0.2), (rem, rates)  # O(h²): rate 2, not more


def test_straight_spine_is_refused(tmp_path):
    """A rest Cobb angle under 1 deg has nothing to correct: optimize refuses, names the file."""
    text = (ROOT / "subjects/S2.yaml").read_text().replace("cobb_deg: 5.5", "cobb_deg: 0.5")
    subject = tmp_path / "S0.yaml"
    subject.write_text(text)
    brace("-q", "mesh", subject, "-o", tmp_path / "mesh.h5", *COARSE)
    brace("-q", "init-brace", tmp_path / "mesh.h5", "-o", tmp_path / "brace.h5")
    out = tmp_path / "opt.h5"
    r = CliRunner().invoke(main, ["optimize", str(tmp_path / "brace.h5"), "-o", str(out)])
    assert r.exit_code == 2
    assert "brace.h5" in r.output and "below 1 deg" in r.output
    assert not out.exists()
