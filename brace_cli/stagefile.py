"""HDF5 stage files (DESIGN.md sections 2 and 7): atomic writes, provenance, validated reads.

A stage file is self-contained: each stage copies forward every group of its input that it
does not replace, and adds its own. Writes go to NAME.h5.tmp and are renamed on success, so a
killed stage leaves no NAME.h5.
"""
import contextlib
import hashlib
import os
import time
from pathlib import Path

import h5py
import numpy as np

from . import __version__
from .errors import OutputError, StageFileError

SCHEMA_VERSION = 1
STAGES = ("mesh", "brace", "sim", "opt")


def sha256_file(path):
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


@contextlib.contextmanager
def stage_writer(path, stage, config_yaml, input_path):
    """Yield an open h5py.File at PATH.tmp; rename to PATH only if the block succeeds.

    Root attributes (schema_version, brace_version, stage, config_yaml, input_sha256, wall_s)
    are written on exit. `wall_s` is the stage's wall time; per-phase times go in /timing.
    """
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    t0 = time.perf_counter()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        f = h5py.File(tmp, "w", track_order=True)
    except OSError as exc:
        raise OutputError(f"{path}: cannot write output ({exc.strerror or exc})") from None
    try:
        with f:
            yield f
            root = f.attrs
            root["schema_version"] = SCHEMA_VERSION
            root["brace_version"] = __version__
            root["stage"] = stage
            root["config_yaml"] = config_yaml
            root["input_sha256"] = sha256_file(input_path)
            root["wall_s"] = time.perf_counter() - t0
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def open_stage(path, accept):
    """Open a stage file for reading after checking it is one of the `accept` stages."""
    path = Path(path)
    if not path.exists():
        raise StageFileError(path, "", "file does not exist")
    try:
        f = h5py.File(path, "r")
    except OSError:
        raise StageFileError(path, "", "not a readable HDF5 file (truncated or corrupt?)") from None
    try:
        attrs = f.attrs
        for key in ("schema_version", "stage"):
            if key not in attrs:
                raise StageFileError(path, f"/@{key}", "missing: not a brace-design stage file")
        version = int(attrs["schema_version"])
        if version > SCHEMA_VERSION:
            raise StageFileError(path, "/@schema_version",
                                 f"file has schema {version}, this brace reads up to {SCHEMA_VERSION}; upgrade brace-design")
        stage = str(attrs["stage"])
        if stage not in accept:
            raise StageFileError(path, "/@stage", f"expected a stage file of stage {'|'.join(accept)}, got {stage!r}")
    except BaseException:
        f.close()
        raise
    return f


def read(f, name, path=None):
    """Dataset as numpy (strings decoded); a clear error if it is absent."""
    if name not in f:
        raise StageFileError(path or f.filename, name, "missing dataset")
    data = f[name][()]
    if isinstance(data, bytes):
        return data.decode()
    if isinstance(data, np.ndarray) and data.dtype.kind in "SO":
        return np.array([d.decode() if isinstance(d, bytes) else d for d in data.ravel()]).reshape(data.shape)
    return data


def copy_forward(src, dst, exclude=()):
    """Copy every top-level group of src into dst except those named in `exclude`."""
    for name in src:
        if name not in exclude:
            src.copy(src[name], dst, name=name)


def write_strings(group, name, values):
    group.create_dataset(name, data=np.array(list(values), dtype=h5py.string_dtype()))


def check_finite(arrays, path):
    """Refuse to write NaN/inf: name the first offending dataset."""
    for name, arr in arrays.items():
        a = np.asarray(arr)
        if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
            raise StageFileError(path, name, "non-finite values (NaN or inf) — refusing to write")
