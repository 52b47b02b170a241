"""Failure records: what a stage that found no equilibrium leaves in place of its stage file, so
that a cohort run finishes the other subjects and its report lists this one as failed.

`OUTPUT.failed` (next to the stage file the stage would have written) is a small YAML mapping:
`stage` (simulate|optimize), `error` (the one-line message), `exit_code`, `input` (the input
file), and what the report's Table 1 needs: `subject` (id, sex, age_years, height_cm),
`cobb_rest_deg`, `tets`, `skin_triangles`. One read/write pair; written atomically.
"""
from pathlib import Path

import yaml

from brace_cli.errors import InputError
from brace_cli.io.atomic import atomic_path
from brace_cli.io.config import parse_yaml, read_text
from brace_cli.io.stagefile import STAGES, open_stage

SUFFIX = ".failed"
KEYS = ("stage", "error", "exit_code", "input", "subject", "cobb_rest_deg", "tets", "skin_triangles")


def record_path(output):
    """The failure record of stage file `output`: `output` + `.failed`."""
    return Path(str(output) + SUFFIX)


def write_failure(output, record):
    """Write `record` (the KEYS) as the failure record of `output`; returns its path."""
    missing = [k for k in KEYS if k not in record]
    if missing:
        raise ValueError(f"failure record: missing {missing}")
    path = record_path(output)
    with atomic_path(path) as tmp:
        Path(tmp).write_text(yaml.safe_dump({k: record[k] for k in KEYS}, sort_keys=False))
    return path


def read_failure(path):
    """A failure record as a dict; one-line InputError naming the file for a malformed one."""
    data = parse_yaml(read_text(path, InputError), Path(path), InputError)
    missing = [k for k in KEYS if k not in data]
    if missing:
        raise InputError(path, missing[0], f"expected a failure record with {', '.join(KEYS)}")
    if not isinstance(data["subject"], dict) or "id" not in data["subject"]:
        raise InputError(path, "subject", "expected a mapping with the subject's id")
    return data


def clear_failure(output):
    """Remove a stale failure record of `output` (after the stage succeeded)."""
    record_path(output).unlink(missing_ok=True)


def stage_summary(path):
    """The KEYS of a failure record that come from the stage file a failed stage read: subject,
    rest Cobb angle, mesh sizes (None where the file has none)."""
    with open_stage(path, STAGES) as f:
        a = f["subject"].attrs if "subject" in f else {}
        subject = {k: _plain(a[k]) for k in ("id", "sex", "age_years", "height_cm") if k in a}
        m = f["metrics"].attrs if "metrics" in f else {}
        return {"subject": subject, "cobb_rest_deg": _plain(m["cobb_rest_deg"]) if "cobb_rest_deg" in m else None,
                "tets": int(f["tissue/tets"].shape[0]) if "tissue/tets" in f else None,
                "skin_triangles": int(f["skin/faces"].shape[0]) if "skin/faces" in f else None}


def _plain(v):
    if isinstance(v, bytes):
        return v.decode()
    return v.item() if hasattr(v, "item") else v
