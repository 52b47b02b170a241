"""Pipeline configuration: a YAML file of sections, plus `--set key.path=value` overrides.

The shipped `pipelines/default.yaml` is the full schema and the one source of every default:
every key a pipeline may use exists there with its value, so a user pipeline only lists what it
changes (`base:` names the file it extends, default `default.yaml` next to it), and library code
takes the resolved configuration instead of keeping defaults of its own (`pipeline_defaults()`
for callers without a pipeline). Unknown keys are errors, not ignored; so is a key given twice.
"""
import copy
import functools
import math
from collections.abc import Mapping
from pathlib import Path

import yaml

from brace_cli.errors import ConfigError, StageFileError

#: The vertebrae of the model, top to bottom (anatomy, subject files, design bounds). Defined
#: here, a light module, so that parsing settings does not import the anatomy's scipy.
VERTEBRAE = [f"T{i}" for i in range(1, 13)] + [f"L{i}" for i in range(1, 6)]

PIPELINE_DIR = Path(__file__).resolve().parents[2] / "pipelines"
DEFAULT_PIPELINE = PIPELINE_DIR / "default.yaml"


class DuplicateKeyError(yaml.constructor.ConstructorError):
    """A mapping gives the same key twice (YAML would silently keep the last one)."""

    def __init__(self, key, mark, first_mark):
        super().__init__(None, None, f"key {key!r} given twice (first on line {first_mark.line + 1})", mark)
        self.key = key


class UniqueKeyLoader(yaml.SafeLoader):
    """`yaml.SafeLoader` that refuses a mapping with a key given twice."""

    def construct_mapping(self, node, deep=False):
        if isinstance(node, yaml.MappingNode):
            seen = {}
            for key_node, _ in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":
                    continue
                key = self.construct_object(key_node, deep=True)
                try:
                    first = seen.setdefault(key, key_node.start_mark)
                except TypeError:  # an unhashable key: SafeLoader's own error
                    break
                if first is not key_node.start_mark:
                    raise DuplicateKeyError(key, key_node.start_mark, first)
        return super().construct_mapping(node, deep)


def safe_load(text):
    """`yaml.safe_load` that refuses duplicate keys (UniqueKeyLoader)."""
    return yaml.load(text, Loader=UniqueKeyLoader)


def parse_yaml(text, source, error=ConfigError):
    """YAML text of file `source` as a mapping; one-line errors naming the file and the line."""
    try:
        data = safe_load(text)
    except DuplicateKeyError as exc:
        raise error(source, f"line {exc.problem_mark.line + 1}", f"{exc.problem}; expected each key once") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}" if mark else "?"
        raise error(source, where, f"malformed YAML ({getattr(exc, 'problem', exc)})") from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise error(source, "", "expected a YAML mapping at the top level")
    return data


def read_text(path, error=ConfigError):
    path = Path(path)
    try:
        return path.read_text()
    except OSError as exc:
        raise error(path, "", f"cannot read file ({exc.strerror})") from None


def read_yaml(path, error=ConfigError):
    """A YAML file as a mapping; one-line errors naming the file."""
    return parse_yaml(read_text(path, error), Path(path), error)


@functools.lru_cache(maxsize=1)
def _default_pipeline():
    return read_yaml(DEFAULT_PIPELINE)


def pipeline_defaults():
    """The configuration of `pipelines/default.yaml` (a fresh copy): every key with its default."""
    return copy.deepcopy(_default_pipeline())


def merge_checked(base, over, source, prefix=""):
    """Recursive merge of `over` into a copy of `base`; keys must exist in `base`.

    Types must match (int is accepted where float is expected; None in base accepts any).
    """
    out = copy.deepcopy(base)
    for key, value in over.items():
        path = f"{prefix}{key}"
        if base is None:
            return copy.deepcopy(over)
        if key not in base:
            raise ConfigError(source, path, "unknown key (not in pipelines/default.yaml)")
        ref = base[key]
        if isinstance(ref, dict):
            if value is None:  # an empty section: keep the defaults
                continue
            if not isinstance(value, dict):
                raise ConfigError(source, path, "expected a mapping")
            out[key] = merge_checked(ref, value, source, path + ".")
        else:
            out[key] = check_value(ref, value, source, path)
    return out


def check_value(ref, value, source, path):
    if ref is None or value is None:
        if isinstance(value, str) and path in LIMITS:
            try:
                value = float(value)
            except ValueError:
                pass
        return check_limits(path, value, source)
    if isinstance(ref, bool):
        if not isinstance(value, bool):
            raise ConfigError(source, path, f"expected true/false, got {value!r}")
        return value
    if isinstance(ref, (int, float)):
        if isinstance(value, str):  # YAML 1.1 reads 1e-4 (no dot) as a string
            try:
                value = float(value)
            except ValueError:
                pass
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(source, path, f"expected a number, got {value!r}")
        if not math.isfinite(value):
            raise ConfigError(source, path, f"expected a finite number, got {value!r}")
        if isinstance(ref, int) and not isinstance(ref, bool):
            if value != int(value):
                raise ConfigError(source, path, f"expected an integer, got {value!r}")
            value = int(value)
        value = float(value) if isinstance(ref, float) else value
        return check_limits(path, value, source)
    if isinstance(ref, str):
        if not isinstance(value, str):
            raise ConfigError(source, path, f"expected a string, got {value!r}")
        return check_limits(path, value, source)
    if isinstance(ref, list):
        if not isinstance(value, list):
            raise ConfigError(source, path, f"expected a list, got {value!r}")
        if ref and all(isinstance(r, (int, float)) and not isinstance(r, bool) for r in ref):
            value = [check_value(ref[0] if isinstance(ref[0], float) else 0.0, v, source, f"{path}[{i}]")
                     for i, v in enumerate(value)]
        return check_limits(path, value, source)
    return value


# Admissible values of configuration keys, checked where a value enters (pipeline file, --set
# or a stage file's stored configuration), so a value out of range or in the wrong unit is a
# one-line ConfigError naming the key before any work is done, not a crash or NaN later.
# (lo, hi, lo_open, hi_open, unit); None = unbounded on that side.
LIMITS = {
    "mesh.max_volume_m3": (0.0, 1e-3, True, False, "m^3"),
    "mesh.radius_edge_ratio": (1.0, 100.0, False, False, ""),
    "mesh.min_dihedral_deg": (0.0, 30.0, False, False, "deg"),
    "tissue.young_Pa": (100.0, 1e9, False, False, "Pa"),
    "tissue.poisson": (0.0, 0.5, False, True, ""),
    "tissue.outer_layer.thickness_m": (0.0, 0.2, True, False, "m"),
    "tissue.outer_layer.young_Pa": (100.0, 1e9, False, False, "Pa"),
    "tissue.outer_layer.poisson": (0.0, 0.5, False, True, ""),
    "tissue.thoracic_cavity.inside_ribs_m": (0.0, 0.1, False, False, "m"),
    "tissue.thoracic_cavity.young_Pa": (100.0, 1e9, False, False, "Pa"),
    "tissue.thoracic_cavity.poisson": (0.0, 0.5, False, True, ""),
    "tissue.abdominal_cavity.young_Pa": (100.0, 1e9, False, False, "Pa"),
    "tissue.abdominal_cavity.poisson": (0.0, 0.5, False, True, ""),
    "pads.radius_m": (0.0, 0.3, True, False, "m"),
    "design.n_heights": (3, 50, False, False, ""),
    "brace.offset_m": (0.0, 0.05, False, False, "m"),
    "brace.gap_m": (0.0, 0.3, True, False, "m"),
    "brace.n_heights": (2, 1000, False, False, ""),
    "brace.n_around": (3, 1000, False, False, ""),
    "brace.bottom_margin_m": (0.0, 0.3, False, False, "m"),
    "brace.top_margin_m": (0.0, 0.3, False, False, "m"),
    "brace.height_margin_m": (0.0, 0.3, False, False, "m"),
    "brace.n_straps": (1, 50, False, False, ""),
    "brace.k_strap_N_per_m": (0.0, 1e8, False, False, "N/m"),
    "brace.k_reg_translation_N_per_m": (0.0, 1e9, True, False, "N/m"),
    "brace.k_reg_rotation_Nm_per_rad": (0.0, 1e8, True, False, "N*m/rad"),
    "brace.k_reg_hinge_Nm_per_rad": (0.0, 1e8, True, False, "N*m/rad"),
    "contact.k_contact_N_per_m3": (0.0, 1e13, False, False, "N/m^3"),
    "contact.smoothing_m": (0.0, 0.01, False, False, "m"),
    "contact.quadrature_points": (1, 10000, False, False, ""),
    "contact.rim_fade_m": (0.0, 0.1, True, False, "m"),
    "contact.front_fade_m": (0.0, 0.1, True, False, "m"),
    "contact.seam_blend_m": (0.0, 0.1, True, False, "m"),
    "solver.tolerance_N": (0.0, 1e3, True, False, "N"),
    "solver.max_iterations": (1, 100000, False, False, ""),
    "solver.line_search_max_halvings": (1, 200, False, False, ""),
    "solver.exact_hessian_below_N": (0.0, None, False, False, "N"),
    "objective.lambda_per_Pa2_m2": (0.0, None, False, False, "1/(Pa^2 m^2)"),
    "objective.reference_cobb_fraction": (0.0, 1.0, True, False, ""),
    "objective.reference_force_N": (0.0, None, True, False, "N"),
    "objective.reference_area_m2": (0.0, 10.0, True, False, "m^2"),
    **{f"objective.terms.{t}.weight": (0.0, None, False, False, "") for t in
       ("cobb", "contact", "apical_rotation", "kyphosis", "lordosis", "peak_pressure")},
    "objective.terms.apical_rotation.target_fraction": (-1.0, 2.0, False, False, ""),
    "objective.terms.kyphosis.band_deg": (0.0, 90.0, True, False, "deg"),
    "objective.terms.lordosis.band_deg": (0.0, 90.0, True, False, "deg"),
    "objective.terms.peak_pressure.limit_kPa": (0.0, 1e4, True, False, "kPa"),
    "objective.pressure_norm.exponent": (1.0, 64.0, False, False, ""),
    "objective.pressure_norm.area_m2": (0.0, 10.0, True, False, "m^2"),
    "optimizer.max_iterations": (1, 100000, False, False, ""),
    "optimizer.max_evaluations": (1, 100000, False, False, ""),
    "optimizer.gtol": (0.0, None, False, False, ""),
    "optimizer.ftol": (0.0, None, False, False, ""),
    "optimizer.tolerance_N": (0.0, 1e3, True, False, "N"),
    "optimizer.adjoint_tolerance_N": (0.0, 1e3, True, False, "N"),
    "optimizer.epigraph_margin": (0.0, 1.0, True, False, ""),
    "optimizer.epigraph_ftol": (0.0, None, True, False, ""),
    "optimizer.epigraph_rtol": (0.0, 1.0, False, False, ""),
    "pareto.epigraph_rtol": (0.0, 1.0, False, False, ""),
    "optimizer.epigraph_rounds": (1, 100, False, False, ""),
    "optimizer.epigraph_scale": (0.0, 1e3, True, False, ""),
    "gradient.fd_eps": (0.0, 0.1, True, False, "design units"),
    "pareto.points": (2, 200, False, False, ""),
    "pareto.gtol": (0.0, None, False, False, ""),
    "pareto.penalty_rho": (0.0, 1e8, True, False, ""),
    "pareto.outer_iterations": (1, 100, False, False, ""),
    "pareto.constraint_tolerance": (0.0, 1.0, True, False, ""),
}
COMPONENTS = ("vertebrae", "ribs", "sternum", "pelvis", "tissue", "brace")
TISSUE_REGIONS = ("outer_layer", "thoracic_cavity", "abdominal_cavity")  # in labelling order (anatomy/regions.py)
CHOICES = {
    "tissue.model": ("neohookean-logJ",),
    "anatomy.joints.costovertebral_frame": ("rib_neck", "vertebra"),
    "tissue.thoracic_cavity.top_level": tuple(VERTEBRAE),
    "tissue.thoracic_cavity.bottom_level": tuple(VERTEBRAE),
    "design.brace_bottom": tuple(VERTEBRAE),
    "design.brace_top": tuple(VERTEBRAE),
    "pads.counter_upper": ("end", *VERTEBRAE),
    "pads.counter_lower": ("end", *VERTEBRAE),
    "design.interpolation": ("rounded", "linear", "smoothstep", "spline"),
    "gradient.fd_scheme": ("forward", "central"),
    "optimizer.cobb": ("auto", "fixed_ends", "epigraph"),
    "gradient.fd_solve": ("fresh", "warm"),
}
# [lower, upper] pairs that must contain the initial design p0 = (1,..,1, 0,..,0)
BOUNDS = {
    "brace.scale_bounds": (1.0, 0.0, 3.0, ""),  # (p0, hard lower, hard upper, unit)
    "brace.eccentricity_bounds_m": (0.0, -0.2, 0.2, " m"),
    "brace.scale_z_bounds": (1.0, 0.0, 3.0, ""),
    "brace.eccentricity_z_bounds_m": (0.0, -0.2, 0.2, " m"),
}
# list-valued keys with a fixed set of admissible values
LIST_CHOICES = {"design.axes": (["x"], ["x", "z"])}


# Keys of earlier versions that a stored configuration may still hold: dropped when a stage file's
# configuration is read (they configured the tet-interpolated contact), refused in pipelines.
RETIRED = ("contact.layer_depth_m", "brace.quadrature")


def _drop_retired(cfg):
    for key in RETIRED:
        section, name = key.split(".")
        if isinstance(cfg.get(section), dict):
            cfg[section].pop(name, None)
    return cfg


def _check_components(value, source, path):
    for i, c in enumerate(value):
        if c not in COMPONENTS:
            raise ConfigError(source, f"{path}[{i}]", f"expected one of {'|'.join(COMPONENTS)}, got {c!r}")
    if "pelvis" not in value:
        raise ConfigError(source, path, "expected `pelvis` among the components (it anchors the spine)")
    if "brace" in value and "tissue" not in value:
        raise ConfigError(source, path, "expected `tissue` with `brace` (the brace presses on the soft tissue)")


def _check_loads(value, source, path):
    for i, load in enumerate(value):
        where = f"{path}[{i}]"
        if not isinstance(load, dict) or not isinstance(load.get("bone"), str):
            raise ConfigError(source, where, "expected {bone: NAME, force_N: [fx, fy, fz], "
                              f"moment_Nm: [mx, my, mz]}}, got {load!r}")
        for key, vec in load.items():
            if key == "bone":
                continue
            if key not in ("force_N", "moment_Nm"):
                raise ConfigError(source, f"{where}.{key}", "unknown key (expected bone, force_N, moment_Nm)")
            ok = isinstance(vec, list) and len(vec) == 3 and all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in vec)
            if not ok:
                raise ConfigError(source, f"{where}.{key}", f"expected 3 finite numbers, got {vec!r}")


def _interval(lo, hi, lo_open, hi_open, unit):
    if hi is None:
        text = f"{'>' if lo_open else '>='} {lo:g}"
    else:
        text = f"{lo:g} {'<' if lo_open else '<='} value {'<' if hi_open else '<='} {hi:g}"
    return f"{text} {unit}".rstrip()


def check_limits(path, value, source):
    """Range, choice and bounds checks of LIMITS/CHOICES/BOUNDS; returns the value."""
    if path in LIMITS and value is not None:
        lo, hi, lo_open, hi_open, unit = LIMITS[path]
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(source, path, f"expected a number ({_interval(*LIMITS[path])}), got {value!r}")
        bad = (value <= lo if lo_open else value < lo) or \
              (hi is not None and (value >= hi if hi_open else value > hi))
        if bad or not math.isfinite(value):
            raise ConfigError(source, path, f"expected {_interval(*LIMITS[path])}, got {value!r}")
    if path in LIST_CHOICES and value not in LIST_CHOICES[path]:
        raise ConfigError(source, path, "expected one of " + " | ".join(str(v) for v in LIST_CHOICES[path])
                          + f", got {value!r}")
    if path in CHOICES and value not in CHOICES[path]:
        raise ConfigError(source, path, f"expected one of {'|'.join(CHOICES[path])}, got {value!r}")
    if path == "scene.components":
        _check_components(value, source, path)
    if path == "scene.loads":
        _check_loads(value, source, path)
    if path == "tissue.regions":
        for i, r in enumerate(value):
            if r not in TISSUE_REGIONS or r in value[:i]:
                raise ConfigError(source, f"{path}[{i}]", f"expected distinct names of {'|'.join(TISSUE_REGIONS)}, "
                                  f"got {r!r}")
    if path in BOUNDS:
        p0, hard_lo, hard_hi, unit = BOUNDS[path]
        if len(value) != 2:
            raise ConfigError(source, path, f"expected [lower, upper], got {value!r}")
        lo, hi = value
        if lo > hi:
            raise ConfigError(source, path, f"expected lower <= upper, got lower {lo:g} > upper {hi:g}")
        if not (hard_lo <= lo and hi <= hard_hi):
            raise ConfigError(source, path, f"expected bounds within [{hard_lo:g}, {hard_hi:g}]{unit}, got {value!r}")
        if not (lo <= p0 <= hi):
            raise ConfigError(source, path, f"expected bounds containing the initial design {p0:g}{unit}, "
                              f"got {value!r}")
    return value


def parse_set(items):
    """Overrides -> nested dict. `items`: `--set a.b=value` strings (values parsed as YAML
    scalars/lists), or a mapping {"a.b": value} (values as given)."""
    if isinstance(items, Mapping):
        pairs = [(str(k), v) for k, v in items.items()]
    else:
        pairs = []
        for item in items or ():
            if "=" not in item:
                raise ConfigError("--set", item, "expected key.path=value")
            key, text = item.split("=", 1)
            try:
                pairs.append((key, safe_load(text)))
            except yaml.YAMLError:
                raise ConfigError("--set", key, f"cannot parse value {text!r}") from None
    tree = {}
    for key, value in pairs:
        node = tree
        parts = key.strip().split(".")
        if not all(parts):
            raise ConfigError("--set", key, "empty key component")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError("--set", key, "conflicting overrides")
        node[parts[-1]] = value
    return tree


def override_source(overrides):
    """How errors name the overrides: `--set` (CLI strings) or `overrides` (an API mapping)."""
    return "overrides" if isinstance(overrides, Mapping) else "--set"


def load_pipeline(path=None, overrides=()):
    """Resolved configuration: default.yaml <- pipeline file (<- its base) <- overrides."""
    cfg = pipeline_defaults()
    if path is not None:
        cfg = _apply_file(cfg, Path(path), depth=0)
    return merge_checked(cfg, parse_set(overrides), override_source(overrides))


def resolve_config(pipeline=None, overrides=(), stored_yaml=None, stored_source="stored config"):
    """The configuration of a run. For stages after `mesh` the stored configuration of the input
    (`stored_yaml`) is the base unless a pipeline is given, so a chain of stages stays
    consistent; `overrides` apply on top. `stored_source` names it in errors
    (e.g. "sim.h5: /@config_yaml")."""
    if pipeline is None and stored_yaml:
        try:
            stored = safe_load(stored_yaml)
        except yaml.YAMLError:
            stored = None
        if not isinstance(stored, dict):
            raise StageFileError(stored_source, "", "expected the stored configuration as a YAML mapping")
        cfg = merge_checked(pipeline_defaults(), _drop_retired(stored), stored_source)
        return merge_checked(cfg, parse_set(overrides), override_source(overrides))
    return load_pipeline(pipeline, overrides)


def _apply_file(cfg, path, depth):
    if depth > 5:
        raise ConfigError(path, "base", "too many nested bases")
    data = read_yaml(path)
    base = data.pop("base", None)
    if path.resolve() == DEFAULT_PIPELINE:
        return cfg
    if base is not None:
        if not isinstance(base, str):
            raise ConfigError(path, "base", f"expected a pipeline file name, got {base!r}")
        base_path = (path.parent / base).resolve()
        if not base_path.exists() and (PIPELINE_DIR / base).exists():
            base_path = (PIPELINE_DIR / base).resolve()  # `base: default.yaml` from anywhere
        if not base_path.is_file():
            raise ConfigError(path, "base", f"expected an existing pipeline file, {base_path} does not exist")
        if base_path != DEFAULT_PIPELINE:
            cfg = _apply_file(cfg, base_path, depth + 1)
    return merge_checked(cfg, data, path)


def dump(cfg):
    return yaml.safe_dump(cfg, sort_keys=False)
