"""Synthetic anatomy (docs/design.md 3.2): Cobb, skin, samples, joints, determinism."""
import ast
import importlib.util
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh
from literature import WILKE_MOMENT_NM, WILKE_ROM_DEG
from scipy.spatial import cKDTree

from brace_cli.anatomy.cobb import cobb_angle
from brace_cli.anatomy.joints import age_factor
from brace_cli.anatomy.subject import load_subject
from brace_cli.anatomy.synthetic import VERTEBRAE, anatomy_config, build_anatomy
from brace_cli.geometry.grid import GRID_M, snap
from brace_cli.io.config import load_pipeline
from brace_cli.validation import flexibility as fx

ROOT = Path(__file__).resolve().parent.parent

# the anatomy defaults: the `anatomy:` section of pipelines/default.yaml
DEFAULTS = load_pipeline(None)["anatomy"]


def subj(sid, h, cobb, apex, up, lo, side="right", age=12, sec=None):
    d = {"id": sid, "sex": "female", "age_years": age, "height_cm": h,
         "curve": {"cobb_deg": cobb, "apex": apex, "upper_end": up, "lower_end": lo,
                   "convex_side": side}, "seed": 0}
    if sec is not None:
        d["secondary_curves"] = sec
    return d


# Table 1 of the paper (female, age, height, Cobb); apex/ends chosen plausibly
COHORT = [
    subj("S1", 157, 28.9, "T8", "T5", "T12", age=10),
    subj("S2", 179, 5.5, "T9", "T6", "T11", age=11),
    subj("S3", 168, 13.5, "T12", "T9", "L2", age=13),
    subj("S4", 150, 22.8, "T8", "T5", "T11", age=11),
    subj("S5", 164, 16.5, "L2", "T11", "L4", age=13),
]
EXTRA = [
    subj("lumbar_left", 164, 40.0, "L2", "T12", "L4", "left"),
    subj("thoracolumbar", 160, 25.0, "T12", "T10", "L3", "right"),
    subj("to_L5", 160, 20.0, "L3", "T12", "L5", "right"),
    subj("from_T1_left", 157, 15.0, "T3", "T1", "T6", "left"),
    subj("h140_c5_left", 140, 5.0, "T8", "T5", "T12", "left"),
    subj("h190_c60", 190, 60.0, "T8", "T5", "T12", "right"),
    subj("c60_lumbar_left", 150, 60.0, "L2", "T11", "L4", "left"),
    subj("double", 157, 30.0, "T8", "T5", "T11", "right",
         sec=[{"cobb_deg": 20.0, "apex": "L2", "upper_end": "T11", "lower_end": "L4",
               "convex_side": "left"}]),
]
ALL = COHORT + EXTRA
_CACHE = {}


def build(s):
    if s["id"] not in _CACHE:
        _CACHE[s["id"]] = build_anatomy(s, DEFAULTS)
    return _CACHE[s["id"]]


def ids(cases):
    return [c["id"] for c in cases]


# ---------------------------------------------------------------- independent geometry

def winding(points, V, F):
    """Winding number by the Van Oosterom-Strackee solid angle (independent of the module)."""
    T = V[F][None] - points[:, None, None, :]
    a, b, c = T[:, :, 0], T[:, :, 1], T[:, :, 2]
    la, lb, lc = (np.linalg.norm(x, axis=-1) for x in (a, b, c))
    num = np.sum(a * np.cross(b, c), -1)
    den = (la * lb * lc + np.sum(a * b, -1) * lc + np.sum(b * c, -1) * la
           + np.sum(c * a, -1) * lb)
    return np.arctan2(num, den).sum(1) / (2 * np.pi)


def skin_distance(points, V, F):
    """Distance to the nearest skin triangle using trimesh's closest-point routine."""
    tri = V[F]
    n, m = len(points), len(F)
    q = trimesh.triangles.closest_point(np.repeat(tri[None], n, 0).reshape(-1, 3, 3),
                                        np.repeat(points, m, 0))
    return np.linalg.norm(q.reshape(n, m, 3) - points[:, None], axis=-1).min(1)


def ray_hit(origin, direction, V, F):
    """Distance along a ray to the nearest triangle (Moller-Trumbore)."""
    A, B, C = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    e1, e2 = B - A, C - A
    p = np.cross(direction, e2)
    with np.errstate(divide="ignore", invalid="ignore"):
        return _mt(origin, direction, A, e1, e2, p)


def _mt(origin, direction, A, e1, e2, p):
    det = np.sum(e1 * p, 1)
    s = origin - A
    u = np.sum(s * p, 1) / det
    q = np.cross(s, e1)
    v = np.sum(direction * q, 1) / det
    t = np.sum(e2 * q, 1) / det
    ok = (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
    return t[ok].min()


# ---------------------------------------------------------------- Cobb and curve shape

@pytest.mark.parametrize("s", ALL, ids=ids(ALL))
def test_cobb_and_end_vertebrae(s):
    A = build(s)
    ang, i, j = cobb_angle(A.rest_rotation[A.spine_bone_index], A.endplate_sup,
                           A.endplate_inf)
    assert abs(np.degrees(ang) - s["curve"]["cobb_deg"]) < 0.05
    assert VERTEBRAE[i] == s["curve"]["upper_end"]
    assert VERTEBRAE[j] == s["curve"]["lower_end"]
    # the apex is the most laterally displaced vertebra of the main curve, toward
    # the convex side (right = -x)
    x = A.vertebra_centres[:, 0]
    up, lo = VERTEBRAE.index(s["curve"]["upper_end"]), VERTEBRAE.index(s["curve"]["lower_end"])
    k = up + int(np.argmax(np.abs(x[up:lo + 1])))
    assert VERTEBRAE[k] == s["curve"]["apex"]
    sign = -1.0 if s["curve"]["convex_side"] == "right" else 1.0
    assert sign * x[k] > 0
    # apical axial rotation toward the convexity: body anterior axis leans to that side
    z_axis = A.rest_rotation[k][:, 2]
    assert sign * z_axis[0] > 0


def test_spine_length_and_sizes():
    s = COHORT[0]
    A = build(s)
    H = s["height_cm"] / 100
    c = A.vertebra_centres
    step = np.linalg.norm(np.diff(c, axis=0), axis=1)
    assert np.all(np.diff(step) > 0)          # segments grow T1 -> L5
    # T1 centre to S1 origin along the polyline, plus half of T1, about 0.27 H
    length = step.sum() + np.linalg.norm(c[-1]) + 0.5 * step[0]
    assert 0.25 * H < length < 0.29 * H
    # sagittal profile: kyphosis T4-T12 and lordosis L1-L5 from the body y axes
    ey = A.rest_rotation[:17, :, 1]
    g = np.degrees(np.arctan2(ey[:, 2], ey[:, 1]))
    assert g[3] - g[11] == pytest.approx(35.0, abs=1.5)
    assert g[16] - g[12] == pytest.approx(45.0, abs=1.5)


def test_secondary_curve_validation():
    bad = subj("bad", 157, 20.0, "T8", "T5", "T11", sec=[
        {"cobb_deg": 25.0, "apex": "L2", "upper_end": "T11", "lower_end": "L4",
         "convex_side": "left"}])
    with pytest.raises(ValueError, match="main curve"):
        build_anatomy(bad, DEFAULTS)
    overlap = subj("ov", 157, 30.0, "T8", "T5", "T12", sec=[
        {"cobb_deg": 10.0, "apex": "L1", "upper_end": "T10", "lower_end": "L3",
         "convex_side": "left"}])
    with pytest.raises(ValueError, match="overlap"):
        build_anatomy(overlap, DEFAULTS)
    with pytest.raises(ValueError):
        build_anatomy(subj("x", 157, 20.0, "T4", "T5", "T12"), DEFAULTS)


def test_config_merge():
    cfg = anatomy_config({"skin": {"n_around": 20}})
    assert cfg["skin"]["n_around"] == 20
    assert anatomy_config()["skin"]["n_around"] == 24        # defaults untouched
    with pytest.raises(KeyError, match="skin.n_arond"):
        anatomy_config({"skin": {"n_arond": 20}})
    with pytest.raises(KeyError, match="bogus"):
        anatomy_config({"bogus": 1})
    A = build_anatomy(COHORT[0], cfg)
    assert len(A.skin_faces) == 2 * 20 * (cfg["skin"]["n_levels"] - 1) + 2 * 20


# ---------------------------------------------------------------- skin

@pytest.mark.parametrize("s", ALL, ids=ids(ALL))
def test_skin_closed_manifold_outward(s):
    A = build(s)
    m = trimesh.Trimesh(A.skin_vertices, A.skin_faces, process=False)
    assert m.is_watertight and m.is_winding_consistent
    assert m.volume > 0
    assert 500 <= len(A.skin_faces) <= 700
    y = A.skin_vertices[:, 1]
    assert -0.08 <= y.min() <= -0.04
    assert y.max() > A.vertebra_centres[0, 1]


def test_skin_dimensions_157cm():
    A = build(COHORT[0])
    V = A.skin_vertices
    na = DEFAULTS["skin"]["n_around"]
    lev = A.skin_level_y
    sec = [V[l * na:(l + 1) * na] for l in range(len(lev))]
    chest = sec[int(np.argmin(np.abs(lev - A.landmarks_y["chest"])))]
    waist = sec[int(np.argmin(np.abs(lev - A.landmarks_y["waist"])))]
    assert 0.24 <= np.ptp(chest[:, 0]) <= 0.27
    assert 0.16 <= np.ptp(chest[:, 2]) <= 0.19
    assert 0.21 <= np.ptp(waist[:, 0]) <= 0.24
    assert np.ptp(sec[-1][:, 0]) < 0.6 * np.ptp(chest[:, 0])   # narrows to the neck
    # vertebral bodies 3-6 cm in front of the back skin
    for name in ("T3", "T8", "L1", "L4"):
        c = A.vertebra_centres[VERTEBRAE.index(name)]
        assert 0.03 <= ray_hit(c, np.array([0, 0, -1.0]), V, A.skin_faces) <= 0.06


def test_rib_hump_on_convex_side():
    A = build(COHORT[0])                     # right convex thoracic
    names = A.bone_names
    apex_ribs = [names.index("rib8_L"), names.index("rib8_R")]
    zmin = [A.sample_points[A.sample_bone == b][:, 2].min() for b in apex_ribs]
    assert zmin[1] < zmin[0] - 0.005         # right (convex) rib further back
    # the skin's back is further posterior on the right than on the left at the apex
    V = A.skin_vertices
    y = A.landmarks_y["apex"]
    c = A.vertebra_centres[VERTEBRAE.index("T8")]
    back_r = ray_hit(c + [-0.06, 0, 0], np.array([0, 0, -1.0]), V, A.skin_faces)
    back_l = ray_hit(c + [0.06, 0, 0], np.array([0, 0, -1.0]), V, A.skin_faces)
    assert back_r > back_l + 0.003
    assert abs(y - c[1]) < 1e-12


# ---------------------------------------------------------------- bones and samples

@pytest.mark.parametrize("s", ALL, ids=ids(ALL))
def test_samples_inside_and_separated(s):
    A = build(s)
    P, b = A.sample_points, A.sample_bone
    assert 600 <= len(P) <= 1500
    assert np.all(winding(P, A.skin_vertices, A.skin_faces) > 0.5)
    assert skin_distance(P, A.skin_vertices, A.skin_faces).min() >= 0.01 - 1e-9
    pairs = cKDTree(P).query_pairs(0.005, output_type="ndarray")
    if len(pairs):
        assert np.all(b[pairs[:, 0]] == b[pairs[:, 1]])
    assert set(np.unique(b)) == set(range(43))     # every bone carries points


def test_bones():
    A = build(COHORT[0])
    assert len(A.bone_names) == 43
    assert A.bone_names[:17] == VERTEBRAE
    assert A.bone_names[17:19] == ["rib1_L", "rib1_R"] and A.bone_names[40] == "rib12_R"
    assert A.bone_names[41] == "sternum" and A.bone_names[42] == "pelvis"
    assert A.bone_kind.count("vertebra") == 17 and A.bone_kind.count("rib") == 24
    assert np.flatnonzero(A.fixed).tolist() == [42]
    R = A.rest_rotation
    np.testing.assert_allclose(R @ np.swapaxes(R, 1, 2), np.tile(np.eye(3), (43, 1, 1)),
                               atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    np.testing.assert_array_equal(A.vertebra_centres, A.rest_translation[:17])
    np.testing.assert_allclose(np.linalg.norm(A.endplate_sup, axis=1), 1.0)
    # ribs: left ribs on +x, sternum anterior of the spine, pelvis below L5
    for k in range(1, 13):
        pl = A.sample_points[A.sample_bone == A.bone_names.index(f"rib{k}_L")]
        pr = A.sample_points[A.sample_bone == A.bone_names.index(f"rib{k}_R")]
        cx = A.vertebra_centres[k - 1, 0]
        assert pl[:, 0].max() > cx + 0.05 and pr[:, 0].min() < cx - 0.05
    st = A.sample_points[A.sample_bone == 41]
    assert st[:, 2].min() > A.vertebra_centres[:, 2].max() + 0.05
    pel = A.sample_points[A.sample_bone == 42]
    assert pel[:, 1].max() < A.vertebra_centres[VERTEBRAE.index("L4"), 1]  # iliac crest
    assert pel[:, 1].min() < -0.02                                          # sacrum


def test_deterministic():
    s = COHORT[2]
    A1 = build_anatomy(s, DEFAULTS)
    A2 = build_anatomy(s, anatomy_config(None))
    for f in ("rest_translation", "rest_rotation", "sample_points", "sample_bone",
              "skin_vertices", "skin_faces", "joint_anchor", "joint_frame",
              "joint_k_rotation", "joint_k_translation", "endplate_sup"):
        np.testing.assert_array_equal(getattr(A1, f), getattr(A2, f))


# ---------------------------------------------------------------- joints

@pytest.mark.parametrize("s", [COHORT[0], EXTRA[5]], ids=["S1", "h190_c60"])
def test_joints(s):
    A = build(s)
    nj = len(A.joint_kind)
    assert A.joint_kind.count("intervertebral") == 16
    assert A.joint_kind.count("lumbosacral") == 1
    assert A.joint_kind.count("costovertebral") == 24
    assert A.joint_kind.count("costosternal") == 20
    for arr in (A.joint_bone_a, A.joint_bone_b):
        assert arr.shape == (nj,) and arr.min() >= 0 and arr.max() < 43
    assert np.all(A.joint_bone_a != A.joint_bone_b)
    Fr = A.joint_frame
    np.testing.assert_allclose(Fr @ np.swapaxes(Fr, 1, 2), np.tile(np.eye(3), (nj, 1, 1)),
                               atol=1e-10)
    np.testing.assert_allclose(np.linalg.det(Fr), 1.0, atol=1e-10)
    # row 1 along the spine (up-ish) and row 2 anterior-ish; the costovertebral joints have the
    # rib-neck frame (row 2 from the tubercle to the head, posterolateral at ~45 deg; docs/anatomy.md)
    cv = np.array(A.joint_kind) == "costovertebral"
    assert np.all(Fr[~cv, 1, 1] > 0.7) and np.all(Fr[~cv, 2, 2] > 0.7)
    assert np.all(Fr[cv, 1, 1] > 0.7) and np.all(Fr[cv, 2, 2] > 0.6)
    assert np.all(winding(A.joint_anchor, A.skin_vertices, A.skin_faces) > 0.5)
    spinal = np.isin(A.joint_kind, ["intervertebral", "lumbosacral", "costovertebral"])
    # spinal joints are stiff in translation; costal cartilage is deliberately soft
    # (docs/validation_flexibility.md), but never zero
    assert np.all(A.joint_k_translation[spinal] >= 1e4)
    assert np.all(A.joint_k_translation > 0) and np.all(A.joint_k_rotation > 0)
    iv = [i for i, k in enumerate(A.joint_kind) if k == "intervertebral"]
    assert [(A.joint_bone_a[i], A.joint_bone_b[i]) for i in iv] == [(i, i + 1) for i in range(16)]
    ls = A.joint_kind.index("lumbosacral")
    assert (A.joint_bone_a[ls], A.joint_bone_b[ls]) == (16, 42)
    # disc anchors lie between the two vertebra centres
    c = A.vertebra_centres
    for n, i in enumerate(iv):
        assert c[n + 1, 1] < A.joint_anchor[i, 1] < c[n, 1]
    # costosternal: ribs 1-7 stiffer than 8-10
    cs = [i for i, k in enumerate(A.joint_kind) if k == "costosternal"]
    ribk = [int(A.bone_names[A.joint_bone_a[i]][3:].split("_")[0]) for i in cs]
    kt = A.joint_k_translation[cs, 0]
    assert min(kt[np.array(ribk) <= 7]) > max(kt[np.array(ribk) >= 8])
    assert all(A.joint_bone_b[i] == 41 for i in cs)


# Where the joints deviate from Wilke et al. 2017 (tests/literature.py), measured on S1.
STIFFNESS_DEVIATIONS = {
    ("flexion_extension", "T1-T2"): "2M/k = 7.0° at T1-T2 as at every thoracic segment; Wilke: 14°",
    ("axial_rotation", "T1-T10"): "2M/k = 9.5° at every thoracic segment; Wilke: 10-12°",
    ("axial_rotation", "T10-T12"): "2M/k = 9.5° at every thoracic segment; Wilke: 7-8°",
}
ROTATION_INDEX = {"flexion_extension": 0, "axial_rotation": 1, "lateral_bending": 2}  # /joints/k_rotation columns


@pytest.mark.parametrize("axis,region", [
    pytest.param(*key, id="-".join(key),
                 marks=[pytest.mark.xfail(strict=True, reason=STIFFNESS_DEVIATIONS[key])] if key in STIFFNESS_DEVIATIONS
                 else []) for key in WILKE_ROM_DEG])
def test_thoracic_stiffness_gives_the_in_vitro_range(axis, region):
    """A single joint of rotational stiffness k under ±M turns by ±M/k: the full range 2M/k of
    every thoracic intervertebral joint at Wilke's M = 7.5 N·m inside the range Wilke et al. 2017
    report for its region (the published values, tests/literature.py; not the code's formula).
    The specimens are adult: the joints without the subject's age factor."""
    A = build_anatomy(COHORT[0], {**DEFAULTS, "joints": {**DEFAULTS["joints"], "scale_with_age": False}})
    segments, (lo, hi) = WILKE_ROM_DEG[(axis, region)]
    iv = [i for i, k in enumerate(A.joint_kind) if k == "intervertebral"]
    rom = {f"{A.bone_names[A.joint_bone_a[i]]}-{A.bone_names[A.joint_bone_b[i]]}":
           np.degrees(2 * WILKE_MOMENT_NM / A.joint_k_rotation[i, ROTATION_INDEX[axis]]) for i in iv}
    assert set(segments) <= set(rom)
    bad = {n: round(rom[n], 3) for n in segments if not lo <= rom[n] <= hi}
    assert not bad, (axis, region, (lo, hi), bad)


# ---------------------------------------------------------------- per-part modules

# The single-module builder (brace_cli/anatomy/synthetic.py at this commit) that the per-part
# modules (spine, ribs, sternum, pelvis, skin, samples, joints) were split from.
SINGLE_MODULE_COMMIT = "0f38a2e"


@pytest.fixture(scope="module")
def single_module(tmp_path_factory):
    src = subprocess.run(["git", "show", f"{SINGLE_MODULE_COMMIT}:brace_cli/anatomy/synthetic.py"],
                         cwd=ROOT, capture_output=True, text=True)
    if src.returncode != 0:
        pytest.skip(f"git history with {SINGLE_MODULE_COMMIT} not available: {src.stderr.strip()}")
    path = tmp_path_factory.mktemp("single") / "synthetic_single.py"
    path.write_text(src.stdout)
    spec = importlib.util.spec_from_file_location("synthetic_single", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["synthetic_single"] = mod  # dataclasses look their module up
    spec.loader.exec_module(mod)
    yield mod
    del sys.modules["synthetic_single"]


def _fields(a):
    return {k: v for k, v in vars(a).items()}


@pytest.mark.parametrize("pipeline", ["default", "coarse"])
def test_per_part_modules_build_the_single_module_anatomy(single_module, pipeline):
    """Every field of the Anatomy of S1-S5 bit for bit as the single-module builder made it;
    the mesh's input (skin vertices, sample points) is that builder's snapped to the grid."""
    path = None if pipeline == "default" else ROOT / "pipelines" / f"{pipeline}.yaml"
    # the joints of that builder: costovertebral frames of the vertebrae, no intercostal joints,
    # adult stiffnesses
    cfg = load_pipeline(path, {"anatomy.joints.costovertebral_frame": "vertebra",
                               "anatomy.joints.intercostal_k_trans_N_per_m": [0.0, 0.0, 0.0],
                               "anatomy.joints.intercostal_k_rot_Nm_per_rad": [0.0, 0.0, 0.0],
                               "anatomy.joints.scale_with_age": False})["anatomy"]
    for sid in ("S1", "S2", "S3", "S4", "S5"):
        s = load_subject(ROOT / "subjects" / f"{sid}.yaml")[0]
        new, old = _fields(build_anatomy(s, cfg)), _fields(single_module.build_anatomy(s, cfg))
        assert new.keys() == old.keys()
        for k in ("skin_vertices", "sample_points"):
            assert np.abs(new[k] - old[k]).max() <= 0.5 * GRID_M
            old[k] = snap(old[k])
        for k, v in new.items():
            w = old[k]
            if isinstance(v, np.ndarray):
                assert v.dtype == w.dtype and v.shape == w.shape and v.tobytes() == w.tobytes(), (sid, k)
            else:
                assert v == w, (sid, k)


def _anatomy_keys():
    """The anatomy's keys that no other pipeline section uses (brace.n_around is not skin's)."""
    full = load_pipeline(None)
    other = {k for name, sec in full.items() if name != "anatomy" and isinstance(sec, dict) for k in sec}
    return {k for sec in DEFAULTS.values() for k in sec} - other


def test_no_code_default_for_an_anatomy_key():
    """pipelines/default.yaml is the only source of the anatomy defaults: no dict literal,
    ``.get(key, default)`` or keyword default in brace_cli names one of its keys, except the
    flexibility calibration's overrides, which must differ from the pipeline."""
    keys = _anatomy_keys()
    found = []
    for path in sorted((ROOT / "brace_cli").rglob("*.py")):
        tree = ast.parse(path.read_text())
        allowed = {id(node.value) for node in ast.walk(tree) if isinstance(node, ast.Assign)
                   and [getattr(t, "id", None) for t in node.targets] == ["ISOTROPIC_JOINTS"]}
        for node in ast.walk(tree):
            if isinstance(node, ast.Dict) and id(node) not in allowed:
                found += [(path.name, k.lineno, k.value) for k in node.keys
                          if isinstance(k, ast.Constant) and k.value in keys]
            if isinstance(node, ast.Call) and len(node.args) >= 2 and \
                    getattr(node.func, "attr", getattr(node.func, "id", None)) in ("get", "_get", "setdefault"):
                found += [(path.name, a.lineno, a.value) for a in node.args[:2]
                          if isinstance(a, ast.Constant) and a.value in keys]
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                args = node.args.args[len(node.args.args) - len(node.args.defaults):] + node.args.kwonlyargs
                found += [(path.name, node.lineno, a.arg) for a in args if a.arg in keys]
    assert not found, f"code defaults for pipeline keys (give them in pipelines/default.yaml): {found}"
    for k, v in fx.ISOTROPIC_JOINTS.items():
        assert k in DEFAULTS["joints"] and v != DEFAULTS["joints"][k], k


def test_the_check_finds_a_code_default(tmp_path):
    """The AST rule above on a module that brings a default back."""
    tree = ast.parse('D = {"spine": {"length_T1_L5_over_height": 0.27}}\nx = cfg.get("n_levels", 12)\n')
    keys = _anatomy_keys()
    dict_keys = [k.value for n in ast.walk(tree) if isinstance(n, ast.Dict) for k in n.keys
                 if isinstance(k, ast.Constant) and k.value in keys]
    calls = [a.value for n in ast.walk(tree) if isinstance(n, ast.Call) for a in n.args
             if isinstance(a, ast.Constant) and a.value in keys]
    assert dict_keys == ["length_T1_L5_over_height"] and calls == ["n_levels"]


def test_build_anatomy_without_a_pipeline_uses_the_pipeline_defaults():
    s = COHORT[0]
    a, b = build_anatomy(s), build_anatomy(s, load_pipeline(None)["anatomy"])
    np.testing.assert_array_equal(a.sample_points, b.sample_points)
    np.testing.assert_array_equal(a.joint_k_rotation, b.joint_k_rotation)
    assert anatomy_config() == DEFAULTS


def test_age_factor_scales_every_joint():
    """Joint stiffness x age factor: Meijer et al. 2010 as tabulated in the pipeline (0.714 at 10
    years, 0.905 at 14, 1 from 18), linear between, held outside; adult values without an age or
    with the scaling off; every joint of a 12-year-old is the adult's times the factor exactly."""
    j = DEFAULTS["joints"]
    assert age_factor(10.0, j) == pytest.approx(0.714) and age_factor(14.0, j) == pytest.approx(0.905)
    assert age_factor(12.0, j) == pytest.approx(0.5 * (0.714 + 0.905))
    assert age_factor(8.0, j) == pytest.approx(0.714) and age_factor(25.0, j) == 1.0
    assert age_factor(None, j) == 1.0 and age_factor(float("nan"), j) == 1.0
    assert age_factor(10.0, {**j, "scale_with_age": False}) == 1.0
    s = dict(COHORT[0], age_years=12.0)
    adult = build_anatomy({k: v for k, v in s.items() if k != "age_years"}, anatomy_config(None))
    young = build_anatomy(s, anatomy_config(None))
    f = age_factor(12.0, j)
    assert np.array_equal(young.joint_k_rotation, f * adult.joint_k_rotation)
    assert np.array_equal(young.joint_k_translation, f * adult.joint_k_translation)
    assert np.array_equal(young.joint_frame, adult.joint_frame)


def test_rib_neck_frame_and_intercostal_joints():
    """Costovertebral row 2 is the unit vector from the rib's tubercle (its first arc point) to its
    head; intercostal joints tie rib k to rib k+1 of the same side at the midpoint of their most
    lateral samples."""
    A = build(COHORT[0])
    kinds = np.array(A.joint_kind)
    cv = np.flatnonzero(kinds == "costovertebral")
    ic = np.flatnonzero(kinds == "intercostal")
    assert len(ic) == 22
    names = A.bone_names
    for j in cv:
        head = A.joint_anchor[j]
        assert np.allclose(head, A.rest_translation[A.joint_bone_b[j]])
        row2 = A.joint_frame[j, 2]
        # the tubercle lies behind and lateral of the head: row 2 points forward and medially
        assert row2[2] > 0 and np.sign(row2[0]) == (1.0 if names[A.joint_bone_b[j]].endswith("_R") else -1.0)
    for j in ic:
        a, b = names[A.joint_bone_a[j]], names[A.joint_bone_b[j]]
        ka, kb = int(a[3:].split("_")[0]), int(b[3:].split("_")[0])
        assert kb == ka + 1 and a[-1] == b[-1]
        lat = []
        for bone in (A.joint_bone_a[j], A.joint_bone_b[j]):
            P = A.sample_points[A.sample_bone == bone]
            lat.append(np.abs(P[:, 0] - A.rest_translation[bone, 0]).max())
        assert abs(abs(A.joint_anchor[j, 0] - A.rest_translation[A.joint_bone_a[j], 0])) < max(lat) + 0.01
