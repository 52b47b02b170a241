"""HDF5 stage files (docs/design.md sections 2 and 7): atomic writes, provenance, validated reads.

A stage file is self-contained: it holds everything of its input that the stage does not
replace, and its own groups (`brace_cli.stages.objects` carries them in memory; `schema.py`
reads and writes each group). `stage_writer` writes NAME.h5.tmp, flushes it to disk and renames
it on success (io/atomic.py), so a killed stage leaves no NAME.h5 (at most a stale NAME.h5.tmp,
which the next run overwrites). The root attribute `content_sha256` is a digest of every
dataset and attribute (`content_digest`); `open_stage` recomputes it, so a file corrupted in
the middle of its raw data (which HDF5 itself does not notice) is refused instead of silently
read.
"""
import contextlib
import hashlib
from pathlib import Path

import h5py
import numpy as np

from brace_cli import __version__
from brace_cli.errors import StageFileError
from brace_cli.io.atomic import atomic_path

SCHEMA_VERSION = 2
STAGES = ("mesh", "brace", "sim", "opt", "pareto")
ROOT_ATTRS = ("stage", "config_yaml", "input_sha256", "wall_s")


def sha256_file(path):
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def seal(f, attrs):
    """Write the root attributes of a stage file (`attrs`: stage, config_yaml, input_sha256,
    wall_s; plus schema_version, brace_version) and, last, its `content_sha256`."""
    root = f.attrs
    root["schema_version"] = SCHEMA_VERSION
    root["brace_version"] = __version__
    for key in ROOT_ATTRS:
        root[key] = attrs[key]
    root["content_sha256"] = content_digest(f)


@contextlib.contextmanager
def stage_writer(path, attrs):
    """Yield an open h5py.File at PATH.tmp; rename it to PATH only if the block succeeds.

    `attrs`: the root attributes `stage`, `config_yaml`, `input_sha256`, `wall_s` (the
    stage's wall time; per-phase times go in /timing). `schema_version`, `brace_version` and
    `content_sha256` are added on exit."""
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w", track_order=True) as f:  # "w" truncates a stale .tmp of a killed run
            yield f
            seal(f, attrs)


@contextlib.contextmanager
def memory_image(name):
    """Yield a writable h5py.File held in memory only (never on disk), closed on exit: an
    in-memory stage written like a file (then `seal`ed) for the file-based readers."""
    f = h5py.File(name, "w", driver="core", backing_store=False, track_order=True)
    try:
        yield f
    finally:
        f.close()


def _canonical(value):
    """Bytes of a dataset or attribute value, independent of how h5py returns strings."""
    a = np.asarray(value)
    if a.dtype.kind in "OSU":
        items = [v if isinstance(v, bytes) else str(v).encode() for v in a.ravel()]
        return repr(a.shape).encode() + b"".join(len(v).to_bytes(8, "little") + v for v in items)
    a = np.ascontiguousarray(a)
    return a.dtype.str.encode() + repr(a.shape).encode() + a.tobytes()


def content_digest(f):
    """SHA-256 over every dataset (name, dtype, shape, values) and every attribute, in sorted
    order, except the root `content_sha256` itself."""
    h = hashlib.sha256()
    objects = [("", f)]
    f.visititems(lambda name, obj: objects.append((name, obj)))
    for name, obj in sorted(objects, key=lambda t: t[0]):
        h.update(b"\0obj\0" + name.encode())
        if isinstance(obj, h5py.Dataset):
            h.update(_canonical(obj[()]))
        for key in sorted(obj.attrs):
            if name == "" and key == "content_sha256":
                continue
            h.update(b"\0attr\0" + key.encode() + _canonical(obj.attrs[key]))
    return h.hexdigest()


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
        try:
            version = int(attrs["schema_version"])
        except (TypeError, ValueError):
            raise StageFileError(path, "/@schema_version", f"expected an integer, got {attrs['schema_version']!r}") \
                from None
        if version > SCHEMA_VERSION:
            raise StageFileError(path, "/@schema_version",
                                 f"file has schema {version}, this brace reads up to {SCHEMA_VERSION}; "
                                 "upgrade brace-design")
        stage = str(attrs["stage"])
        if stage not in accept:
            raise StageFileError(path, "/@stage", f"expected a stage file of stage {'|'.join(accept)}, got {stage!r}")
        if "content_sha256" in attrs:  # files of older writers have none
            try:
                digest = content_digest(f)
            except (OSError, RuntimeError, KeyError, ValueError):
                raise StageFileError(path, "", "not a readable HDF5 file (truncated or corrupt?)") from None
            if digest != str(attrs["content_sha256"]):
                raise StageFileError(path, "/@content_sha256", "content checksum mismatch: expected an intact "
                                     "stage file (corrupt, or modified outside brace-design)")
    except StageFileError:
        f.close()
        raise
    except (OSError, RuntimeError, KeyError) as exc:
        f.close()
        raise StageFileError(path, "", f"not a readable HDF5 file (truncated or corrupt?: {exc})") from None
    except BaseException:
        f.close()
        raise
    return f


def reseal(path):
    """Recompute `content_sha256` of a stage file edited in place (tests, repair tools)."""
    with h5py.File(path, "r+") as f:
        f.attrs["content_sha256"] = content_digest(f)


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
