"""Pipeline configuration: a YAML file of sections, plus `--set key.path=value` overrides.

The shipped `pipelines/default.yaml` is the full schema: every key a pipeline may use exists
there with its default, so a user pipeline only lists what it changes (`base:` names the file
it extends, default `default.yaml` next to it). Unknown keys are errors, not ignored.
"""
import copy
import math
from pathlib import Path

import yaml

from .errors import ConfigError

PIPELINE_DIR = Path(__file__).resolve().parent.parent / "pipelines"
DEFAULT_PIPELINE = PIPELINE_DIR / "default.yaml"


def read_yaml(path, error=ConfigError):
    """safe_load a YAML mapping; one-line errors naming the file."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise error(path, "", f"cannot read file ({exc.strerror})") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}" if mark else "?"
        raise error(path, where, f"malformed YAML ({getattr(exc, 'problem', exc)})") from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise error(path, "", "expected a YAML mapping at the top level")
    return data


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
        return value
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
        return float(value) if isinstance(ref, float) else value
    if isinstance(ref, str):
        if not isinstance(value, str):
            raise ConfigError(source, path, f"expected a string, got {value!r}")
        return value
    if isinstance(ref, list):
        if not isinstance(value, list):
            raise ConfigError(source, path, f"expected a list, got {value!r}")
        if ref and all(isinstance(r, (int, float)) and not isinstance(r, bool) for r in ref):
            for v in value:
                check_value(ref[0] if isinstance(ref[0], float) else 0.0, v, source, path)
        return value
    return value


def parse_set(items):
    """`--set a.b=value` strings -> nested dict (values parsed as YAML scalars/lists)."""
    tree = {}
    for item in items or ():
        if "=" not in item:
            raise ConfigError("--set", item, "expected key.path=value")
        key, text = item.split("=", 1)
        try:
            value = yaml.safe_load(text)
        except yaml.YAMLError:
            raise ConfigError("--set", key, f"cannot parse value {text!r}") from None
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


def load_pipeline(path=None, overrides=()):
    """Resolved configuration: default.yaml <- pipeline file (<- its base) <- --set."""
    cfg = read_yaml(DEFAULT_PIPELINE)
    if path is not None:
        cfg = _apply_file(cfg, Path(path), depth=0)
    return merge_checked(cfg, parse_set(overrides), "--set")


def _apply_file(cfg, path, depth):
    if depth > 5:
        raise ConfigError(path, "base", "too many nested bases")
    data = read_yaml(path)
    base = data.pop("base", None)
    if path.resolve() == DEFAULT_PIPELINE:
        return cfg
    if base is not None:
        base_path = (path.parent / base).resolve()
        if base_path != DEFAULT_PIPELINE:
            cfg = _apply_file(cfg, base_path, depth + 1)
    return merge_checked(cfg, data, path)


def dump(cfg):
    return yaml.safe_dump(cfg, sort_keys=False)
