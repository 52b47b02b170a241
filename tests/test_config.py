"""Configuration: pipelines/default.yaml is the one source of every default; YAML files with a
key given twice are refused; overrides as a mapping (API) and as `--set` strings (CLI) agree."""
import ast

import numpy as np
import pytest
from conftest import ROOT

import brace_cli as bc
from brace_cli.anatomy import synthetic
from brace_cli.anatomy.subject import load_subject
from brace_cli.brace.geometry import BRACE_DEFAULTS, regularization_stiffness, resolve_brace_config
from brace_cli.design.scene import RegTerm, StrapTerm
from brace_cli.errors import ConfigError, InputError, StageFileError
from brace_cli.io.config import load_pipeline, pipeline_defaults, read_yaml, resolve_config

# Dicts in the code whose keys are pipeline keys but which are deliberately other values than
# the defaults (name -> reason). Everything else that restates a pipeline key must equal it.
ALTERNATIVES = {
    "ISOTROPIC_JOINTS": "validation/flexibility.py: the costovertebral joint without its rib-neck "
                          "anisotropy, documented as an alternative to the defaults",
}


def _mappings(d, prefix=""):
    out = [(prefix, d)]
    for k, v in d.items():
        if isinstance(v, dict):
            out += _mappings(v, f"{prefix}{k}.")
    return out


def _literal(node):
    try:
        return True, ast.literal_eval(node)
    except (ValueError, TypeError, SyntaxError, MemoryError, RecursionError):
        return False, None


def code_defaults(source, name, defaults):
    """Every value `source` (Python text) states for a pipeline key: dict literals whose keys
    all belong to one section, keyword defaults and dataclass fields named like a key that
    exists once in the pipeline, and `x.get("key", value)` of such a key.
    Returns [(where, key path, code value, pipeline value)]."""
    sections = _mappings(defaults)
    leaves = {}
    for prefix, d in sections:
        for k, v in d.items():
            if not isinstance(v, dict):
                leaves.setdefault(k, []).append((prefix + k, v))
    unique = {k: v[0] for k, v in leaves.items() if len(v) == 1}
    tree = ast.parse(source)
    skip = {id(n.value) for n in ast.walk(tree) if isinstance(n, ast.Assign)
            and any(isinstance(t, ast.Name) and t.id in ALTERNATIVES for t in n.targets)}
    found = []

    def named(where, key, value_node):
        ok, value = _literal(value_node)
        if ok and value is not None and key in unique:
            found.append((where, unique[key][0], value, unique[key][1]))

    for node in ast.walk(tree):
        where = f"{name}:{getattr(node, 'lineno', '?')}"
        if isinstance(node, ast.Dict) and id(node) not in skip and len(node.keys) >= 2 and all(
                isinstance(k, ast.Constant) and isinstance(k.value, str) for k in node.keys):
            keys = [k.value for k in node.keys]
            for prefix, d in sections:
                if set(keys) <= set(d):
                    for k, v in zip(keys, node.values):
                        ok, value = _literal(v)
                        if ok and not isinstance(d[k], dict):
                            found.append((where, prefix + k, value, d[k]))
        elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            a = node.args
            for arg, dflt in zip(a.args[len(a.args) - len(a.defaults):], a.defaults):
                named(where, arg.arg, dflt)
            for arg, dflt in zip(a.kwonlyargs, a.kw_defaults):
                if dflt is not None:
                    named(where, arg.arg, dflt)
        elif isinstance(node, ast.ClassDef):
            for st in node.body:
                if isinstance(st, ast.AnnAssign) and isinstance(st.target, ast.Name) and st.value is not None:
                    named(f"{name}:{st.lineno}", st.target.id, st.value)
        elif isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "get" \
                and len(node.args) == 2 and isinstance(node.args[0], ast.Constant):
            named(where, node.args[0].value, node.args[1])
    return found


def test_no_code_default_disagrees_with_the_pipeline():
    """Any value the package's code states for a pipeline key equals pipelines/default.yaml's
    (the brace section keeps no copy at all; the anatomy's table is compared value by value)."""
    defaults = pipeline_defaults()
    found, disagree = 0, []
    for path in sorted((ROOT / "brace_cli").rglob("*.py")):
        for where, key, code, yaml_value in code_defaults(path.read_text(), str(path.relative_to(ROOT)), defaults):
            found += 1
            if code != yaml_value:
                disagree.append(f"{where}: {key} = {code!r} in the code, {yaml_value!r} in default.yaml")
    assert not disagree, "\n".join(disagree)
    assert found > 0  # the check sees the code's defaults (e.g. the optimiser's fd_eps)


def test_the_default_check_catches_the_old_brace_drift():
    """Negative control: the brace defaults the code used to keep (strap 2000 N/m, regularisation
    100 N/m and 1 N*m/rad, against the pipeline's 500, 5000, 50) are reported, and so is a
    keyword default and a `.get` default that differ."""
    old = ('BRACE = {"n_straps": 2, "k_strap_N_per_m": 2000.0, "k_reg_translation_N_per_m": 100.0,\n'
           '         "k_reg_rotation_Nm_per_rad": 1.0}\n'
           'def optimize(fd_eps=1e-3):\n    return opt.get("ftol", 1e-7)\n')
    found = code_defaults(old, "old.py", pipeline_defaults())
    wrong = {key: (code, y) for _, key, code, y in found if code != y}
    assert wrong == {"brace.k_strap_N_per_m": (2000.0, 500.0), "brace.k_reg_translation_N_per_m": (100.0, 5000.0),
                     "brace.k_reg_rotation_Nm_per_rad": (1.0, 50.0), "gradient.fd_eps": (1e-3, 1e-4),
                     "optimizer.ftol": (1e-7, 1e-9)}


def test_brace_defaults_are_the_pipeline_values(coarse_s1):
    """Callers without a pipeline (resolve_brace_config(), regularization_stiffness()) get the
    pipeline's brace section, and the braced model of a stage uses its configuration's values."""
    yaml_brace = pipeline_defaults()["brace"]
    assert resolve_brace_config() == yaml_brace == BRACE_DEFAULTS
    assert (yaml_brace["k_strap_N_per_m"], yaml_brace["k_reg_translation_N_per_m"],
            yaml_brace["k_reg_rotation_Nm_per_rad"]) == (500.0, 5000.0, 50.0)
    kt, kr, kh = (yaml_brace[k] for k in ("k_reg_translation_N_per_m", "k_reg_rotation_Nm_per_rad",
                                          "k_reg_hinge_Nm_per_rad"))
    assert np.array_equal(regularization_stiffness(), [kt, kt, kt, kr, kr, kr, kh])
    model = bc.model_of(coarse_s1 / "brace.h5")
    strap = next(t for t in model.system.terms if isinstance(t, StrapTerm))
    reg = next(t for t in model.system.terms if isinstance(t, RegTerm))
    assert strap.k == yaml_brace["k_strap_N_per_m"] and np.array_equal(reg.k, regularization_stiffness())
    model = bc.model_of(coarse_s1 / "brace.h5", overrides={"brace.k_strap_N_per_m": 700.0})
    assert next(t for t in model.system.terms if isinstance(t, StrapTerm)).k == 700.0


def test_subject_without_kyphosis_gets_the_pipelines_default():
    """A subject file without kyphosis_deg/lordosis_deg: the pipeline's anatomy.spine defaults
    (35 and 45 deg) shape the spine, exactly as if the file gave them; another pipeline value
    gives another spine."""
    subj, _ = load_subject(ROOT / "subjects/S1.yaml")
    given = dict(subj, kyphosis_deg=35.0, lordosis_deg=45.0)
    omitted = {k: v for k, v in subj.items() if k not in ("kyphosis_deg", "lordosis_deg")}
    cfg = pipeline_defaults()["anatomy"]
    assert (cfg["spine"]["kyphosis_T4_T12_default_deg"], cfg["spine"]["lordosis_L1_L5_default_deg"]) == (35.0, 45.0)
    a = synthetic.build_anatomy(given, synthetic.anatomy_config(cfg))
    b = synthetic.build_anatomy(omitted, synthetic.anatomy_config(cfg))
    assert np.array_equal(a.rest_rotation, b.rest_rotation) and np.array_equal(a.rest_translation, b.rest_translation)
    cfg["spine"]["kyphosis_T4_T12_default_deg"] = 20.0
    c = synthetic.build_anatomy(omitted, synthetic.anatomy_config(cfg))
    assert not np.allclose(c.rest_rotation, b.rest_rotation)


@pytest.mark.parametrize("text,line,key,first", [
    ("solver:\n  tolerance_N: 1.0e-3\n  tolerance_N: 1.0e-6\n", 3, "tolerance_N", 2),
    ("mesh: {max_volume_m3: 1.0e-5}\nsolver: {}\nmesh: {min_dihedral_deg: 5}\n", 3, "mesh", 1),
])
def test_pipeline_with_a_key_twice_is_refused(tmp_path, text, line, key, first):
    p = tmp_path / "twice.yaml"
    p.write_text(text)
    with pytest.raises(ConfigError) as exc:
        load_pipeline(p)
    assert str(exc.value) == (f"{p}: line {line}: key {key!r} given twice (first on line {first}); "
                              "expected each key once")
    assert exc.value.exit_code == 3


def test_subject_with_a_key_twice_is_refused(tmp_path):
    """YAML alone would mesh the second height; the subject file is refused instead (exit 2)."""
    text = (ROOT / "subjects/S1.yaml").read_text()
    p = tmp_path / "S1.yaml"
    p.write_text(text + "height_cm: 180\n")
    n = len(p.read_text().splitlines())
    first = next(i for i, ln in enumerate(text.splitlines(), 1) if ln.startswith("height_cm:"))
    with pytest.raises(InputError) as exc:
        load_subject(p)
    assert str(exc.value) == (f"{p}: line {n}: key 'height_cm' given twice (first on line {first}); "
                              "expected each key once")
    assert exc.value.exit_code == 2 and not isinstance(exc.value, ConfigError)


def test_merge_keys_are_not_duplicates(tmp_path):
    """YAML merge keys (`<<`) override on purpose: not a key given twice."""
    p = tmp_path / "m.yaml"
    p.write_text("a: &base {x: 1, y: 2}\nb:\n  <<: *base\n  y: 3\n")
    assert read_yaml(p) == {"a": {"x": 1, "y": 2}, "b": {"x": 1, "y": 3}}


def test_stored_config_with_a_key_twice_is_refused():
    with pytest.raises(StageFileError, match="expected the stored configuration as a YAML mapping"):
        resolve_config(None, (), "solver:\n  tolerance_N: 1\n  tolerance_N: 2\n", "x.h5: /@config_yaml")


@pytest.mark.parametrize("path", sorted(str(p.relative_to(ROOT)) for p in
                                        [*(ROOT / "subjects").glob("*.yaml"), *(ROOT / "pipelines").glob("*.yaml")]))
def test_shipped_yaml_files_give_each_key_once(path):
    data = read_yaml(ROOT / path)
    assert isinstance(data, dict) and data


def test_overrides_mapping_equals_set_strings():
    """overrides={"a.b": v} (Python) and --set a.b=v (CLI) resolve to the same configuration;
    errors name their source: `overrides` or `--set`."""
    a = load_pipeline(None, {"solver.tolerance_N": 1e-6, "brace.scale_bounds": [0.8, 1.1]})
    b = load_pipeline(None, ["solver.tolerance_N=1e-6", "brace.scale_bounds=[0.8, 1.1]"])
    assert a == b and a["solver"]["tolerance_N"] == 1e-6 and a != load_pipeline(None)
    with pytest.raises(ConfigError, match=r"^overrides: solver\.tolerance: unknown key"):
        load_pipeline(None, {"solver.tolerance": 1.0})
    with pytest.raises(ConfigError, match=r"^--set: solver\.tolerance: unknown key"):
        load_pipeline(None, ["solver.tolerance=1"])
