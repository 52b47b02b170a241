"""Subject files (`subjects/*.yaml`, docs/design.md 3.1): schema check with one-line errors, and
the subject file of a subject exported as user data.

Values a subject file may leave out and the anatomy has a default for (kyphosis, lordosis) are
not filled in here: the pipeline's `anatomy.spine` section is their one source.
"""
import math
import re
from pathlib import Path

import yaml

from brace_cli import __version__
from brace_cli.errors import InputError
from brace_cli.io.config import VERTEBRAE, parse_yaml, read_text

CURVE_KEYS = {"cobb_deg", "apex", "upper_end", "lower_end", "convex_side"}
TOP_KEYS = {"id", "sex", "age_years", "height_cm", "curve", "secondary_curves",
            "kyphosis_deg", "lordosis_deg", "geometry", "seed", "flexibility"}
FLEXIBILITY_KEYS = {"test", "cobb_deg", "side", "source"}
FLEXIBILITY_TESTS = ("supine", "side_bending", "fulcrum_bending")
SIDED_TESTS = ("side_bending", "fulcrum_bending")
GEOMETRY_KEYS = {"skin", "landmarks", "units"}

DEFAULTS = {"sex": "female", "age_years": None, "secondary_curves": [], "seed": 0}
DEMOGRAPHIC_KEYS = ("id", "sex", "age_years", "height_cm", "seed")


def _number(src, field, value, lo, hi, unit):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(src, field, f"expected a number in {unit}, got {value!r}")
    if not (lo <= value <= hi):  # also rejects NaN
        raise InputError(src, field, f"expected {lo}..{hi} {unit}, got {value!r}")
    return float(value)


def _curve(src, field, curve):
    if not isinstance(curve, dict):
        raise InputError(src, field, "expected a mapping with keys " + ", ".join(sorted(CURVE_KEYS)))
    for key in curve:
        if key not in CURVE_KEYS:
            raise InputError(src, f"{field}.{key}", "unknown key")
    for key in sorted(CURVE_KEYS):
        if key not in curve:
            raise InputError(src, f"{field}.{key}", "required key is missing")
    out = {"cobb_deg": _number(src, f"{field}.cobb_deg", curve["cobb_deg"], 0, 90, "deg")}
    for key in ("apex", "upper_end", "lower_end"):
        if curve[key] not in VERTEBRAE:
            raise InputError(src, f"{field}.{key}", f"expected a vertebra T1..L5, got {curve[key]!r}")
        out[key] = curve[key]
    up, apex, low = (VERTEBRAE.index(curve[k]) for k in ("upper_end", "apex", "lower_end"))
    if not up < apex < low:
        raise InputError(src, field, "expected upper_end above apex above lower_end "
                         f"(got {curve['upper_end']}, {curve['apex']}, {curve['lower_end']})")
    if curve["convex_side"] not in ("right", "left"):
        raise InputError(src, f"{field}.convex_side", f"expected right|left, got {curve['convex_side']!r}")
    out["convex_side"] = curve["convex_side"]
    return out


def _flexibility(src, flex):
    """The `flexibility:` section: the test, the Cobb angle measured on its radiograph (signed:
    negative = the curve reversed, which bending tests often do), the side bent toward (or lain
    on, over the fulcrum) for the sided tests, an optional source. All three tests correct the
    curve, so the angle must be below the standing one and the side must be the convex one:
    `brace calibrate` checks both against the curve measured on the mesh (the same check for
    synthetic and user-data subjects, and a subject file edited elsewhere stays readable)."""
    field = "flexibility"
    if not isinstance(flex, dict):
        raise InputError(src, field, "expected a mapping with keys test, cobb_deg, side (sided tests), source")
    for key in flex:
        if key not in FLEXIBILITY_KEYS:
            raise InputError(src, f"{field}.{key}", "unknown key")
    for key in ("test", "cobb_deg"):
        if key not in flex:
            raise InputError(src, f"{field}.{key}", "required key is missing")
    test = flex["test"]
    if test not in FLEXIBILITY_TESTS:
        raise InputError(src, f"{field}.test", f"expected {'|'.join(FLEXIBILITY_TESTS)}, got {test!r}")
    out = {"test": test, "cobb_deg": _number(src, f"{field}.cobb_deg", flex["cobb_deg"], -90, 90, "deg")}
    if test == "supine" and out["cobb_deg"] < 0:
        raise InputError(src, f"{field}.cobb_deg", f"expected >= 0 deg for a supine film (lying does not reverse "
                         f"a curve), got {flex['cobb_deg']!r}")
    if test in SIDED_TESTS:
        if "side" not in flex:
            raise InputError(src, f"{field}.side", f"required key is missing (the side of the {test} test: right|left)")
        if flex["side"] not in ("right", "left"):
            raise InputError(src, f"{field}.side", f"expected right|left, got {flex['side']!r}")
        out["side"] = flex["side"]
    elif "side" in flex:
        raise InputError(src, f"{field}.side", f"not used by the {test} test: remove it")
    if "source" in flex:
        if not isinstance(flex["source"], str):
            raise InputError(src, f"{field}.source", f"expected a string, got {flex['source']!r}")
        out["source"] = flex["source"]
    return out


def validate_subject(data, src="<subject>"):
    """Validated, defaulted copy of a subject mapping; raises InputError naming the field."""
    if not isinstance(data, dict):
        raise InputError(src, "", "expected a YAML mapping")
    for key in data:
        if key not in TOP_KEYS:
            raise InputError(src, key, "unknown key")
    for key in ("id", "height_cm"):
        if key not in data:
            raise InputError(src, key, "required key is missing")
    out = dict(DEFAULTS)
    sid = data["id"]
    if not isinstance(sid, str) or not re.fullmatch(r"[A-Za-z0-9_-]+", sid):
        raise InputError(src, "id", f"expected [A-Za-z0-9_-]+, got {sid!r}")
    out["id"] = sid
    if "sex" in data:
        if data["sex"] not in ("female", "male"):
            raise InputError(src, "sex", f"expected female|male, got {data['sex']!r}")
        out["sex"] = data["sex"]
    if data.get("age_years") is not None:
        out["age_years"] = _number(src, "age_years", data["age_years"], 1, 100, "years")
    out["height_cm"] = _number(src, "height_cm", data["height_cm"], 80, 230, "cm")
    for key in ("kyphosis_deg", "lordosis_deg"):
        if key in data:
            out[key] = _number(src, key, data[key], 0, 90, "deg")
    if "seed" in data:
        if isinstance(data["seed"], bool) or not isinstance(data["seed"], int) or data["seed"] < 0:
            raise InputError(src, "seed", f"expected a non-negative integer, got {data['seed']!r}")
        out["seed"] = data["seed"]
    if "geometry" in data and data["geometry"] is not None:
        geo = data["geometry"]
        if not isinstance(geo, dict):
            raise InputError(src, "geometry", "expected a mapping with skin, landmarks, units")
        for key in geo:
            if key not in GEOMETRY_KEYS:
                raise InputError(src, f"geometry.{key}", "unknown key")
        for key in ("skin", "landmarks"):
            if not isinstance(geo.get(key), str):
                raise InputError(src, f"geometry.{key}", "expected a file path")
        units = geo.get("units", "m")
        if units not in ("m", "mm"):
            raise InputError(src, "geometry.units", f"expected m|mm, got {units!r}")
        base = Path(src).parent if src != "<subject>" else Path(".")
        out["geometry"] = {"skin": str(base / geo["skin"]), "landmarks": str(base / geo["landmarks"]),
                           "units": units}
    if "curve" in data:
        out["curve"] = _curve(src, "curve", data["curve"])
    elif "geometry" not in out:
        raise InputError(src, "curve", "required key is missing (synthetic subjects need a main curve)")
    sec = data.get("secondary_curves", [])
    if sec is None:
        sec = []
    if not isinstance(sec, list):
        raise InputError(src, "secondary_curves", "expected a list of curves")
    out["secondary_curves"] = [_curve(src, f"secondary_curves[{i}]", c) for i, c in enumerate(sec)]
    if data.get("flexibility") is not None:
        out["flexibility"] = _flexibility(src, data["flexibility"])
    return out


def load_subject(path):
    """Read and validate a subject YAML file; returns (subject dict, raw text)."""
    path = Path(path)
    text = read_text(path, error=InputError)
    subject = validate_subject(parse_yaml(text, path, error=InputError), str(path))
    return subject, text


def user_data_yaml(subject, source, units, skin_name, landmarks_name):
    """The subject file of a subject exported as user data: demographics and a `geometry:`
    section; no curve (it is measured on the landmarks when the file is read back)."""
    data = {}
    for key in DEMOGRAPHIC_KEYS:
        value = subject.get(key)
        if value is None or (isinstance(value, float) and not math.isfinite(value)):
            continue
        if isinstance(value, float) and value.is_integer():
            value = int(value)
        data[key] = value
    data["geometry"] = {"skin": skin_name, "landmarks": landmarks_name, "units": units}
    if isinstance(subject.get("flexibility"), dict):
        data["flexibility"] = dict(subject["flexibility"])
    head = [f"# Exported by `brace export-subject` (brace-design {__version__}) from {source}.",
            "# User-data form of the subject: skin surface + spine landmarks (docs/user-data.md).",
            "# No curve: it is measured on the landmarks when the file is read back."]
    curve = subject.get("curve")
    if isinstance(curve, dict) and {"cobb_deg", "upper_end", "apex", "lower_end", "convex_side"} <= set(curve):
        head.append("# Original synthetic curve (not read): {cobb_deg} deg {upper_end}-{apex}-{lower_end} "
                    "{convex_side}".format(**curve))
    return "\n".join(head) + "\n" + yaml.safe_dump(data, sort_keys=False)
