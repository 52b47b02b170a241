"""The HDF5 groups of a stage file (docs/hdf5.md), one read/write pair per group.

`GROUPS` lists each group's datasets: dtype and shape, the shape in named sizes ("n_nodes", 3).
`write_group` checks every array against its entry before writing it (a wrong dtype or shape is
a bug of the caller: `SchemaError`) and `read_group` checks a file the same way (`StageFileError`
naming the dataset, exit code 4). Both bind the named sizes in `dims`, one dict per file, so a
size is the same in every group: /state/tissue/nodes must have the shape of /tissue/nodes.
Attribute groups (`/metrics`, `/timing`, `/tissue/material`, `/subject/geometry`) hold scalars
and strings: `write_attrs` / `read_attrs`.
"""
from dataclasses import dataclass

import h5py
import numpy as np

from brace_cli.errors import StageFileError


class SchemaError(ValueError):
    """Data that does not fit the stage-file schema was about to be written (a bug)."""


@dataclass(frozen=True)
class D:
    """A dataset: dtype (`float64|int64|bool|str|text`; `str` arrays, `text` one string) and
    shape (ints and size names); `optional` datasets may be absent; `finite` ones refuse NaN/inf."""
    dtype: str
    shape: tuple = ()
    optional: bool = False
    finite: bool = False


F, I, B, S = "float64", "int64", "bool", "str"

GROUPS = {
    "subject": {"yaml": D("text")},
    "skin": {"vertices": D(F, ("n_skin_vertices", 3), finite=True), "faces": D(I, ("n_skin_faces", 3))},
    "bones": {"names": D(S, ("n_bones",)), "kind": D(S, ("n_bones",)),
              "rest_translation": D(F, ("n_bones", 3), finite=True), "rest_rotation": D(F, ("n_bones", 3, 3)),
              "fixed": D(B, ("n_bones",)), "sample_points": D(F, ("n_samples", 3), optional=True),
              "sample_bone": D(I, ("n_samples",), optional=True)},
    "spine": {"names": D(S, ("n_vertebrae",)), "bone_index": D(I, ("n_vertebrae",)),
              "endplate_sup": D(F, ("n_vertebrae", 3)), "endplate_inf": D(F, ("n_vertebrae", 3))},
    "tissue": {"nodes": D(F, ("n_nodes", 3), finite=True), "tets": D(I, ("n_tets", 4)),
               "attached_bone": D(I, ("n_nodes",)), "region": D(I, ("n_tets",), optional=True),
               "region_names": D(S, ("n_regions",), optional=True),
               "mu_Pa": D(F, ("n_tets",), optional=True, finite=True),
               "lambda_Pa": D(F, ("n_tets",), optional=True, finite=True)},
    "joints": {"bone_a": D(I, ("n_joints",)), "bone_b": D(I, ("n_joints",)), "anchor": D(F, ("n_joints", 3)),
               "frame": D(F, ("n_joints", 3, 3)), "k_translation_N_per_m": D(F, ("n_joints", 3)),
               "k_rotation_Nm_per_rad": D(F, ("n_joints", 3)), "kind": D(S, ("n_joints",))},
    "brace": {"vertices": D(F, ("n_brace_vertices", 3)), "faces": D(I, ("n_brace_faces", 3)),
              "half": D(I, ("n_brace_vertices",)), "face_half": D(I, ("n_brace_faces",)),
              "heights_m": D(F, ("n_heights",)), "center_x_m": D(F), "design_initial": D(F, ("n_design",)),
              "design_bounds": D(F, ("n_design", 2)),
              "strap_left": D(F, ("n_straps", 3)), "strap_right": D(F, ("n_straps", 3)),
              "hinge_point": D(F, (3,)), "k_reg": D(F, ("n_brace_dofs",))},
    "state": {"design": D(F, ("n_design",), optional=True),
              "bones/translation": D(F, ("n_bones", 3), finite=True), "bones/rotation": D(F, ("n_bones", 3, 3)),
              "tissue/nodes": D(F, ("n_nodes", 3), finite=True),
              "brace/vertices": D(F, ("n_brace_vertices", 3), optional=True),
              "brace/dofs": D(F, ("n_brace_dofs",), optional=True),
              "brace/vertex_pressure_Pa": D(F, ("n_brace_vertices",), optional=True),
              "contact/points": D(F, ("n_contact_points", 3), optional=True),
              "contact/area_m2": D(F, ("n_contact_points",), optional=True),
              "contact/window": D(F, ("n_contact_points",), optional=True),
              "contact/pressure_Pa": D(F, ("n_contact_points",), optional=True),
              "contact/half_window": D(F, ("n_contact_points", 2), optional=True),
              "contact/half_pressure_Pa": D(F, ("n_contact_points", 2), optional=True),
              "gradient": D(F, ("n_design",), optional=True)},
    "optimization": {"history": D(F, ("n_steps", "n_columns")), "columns": D(S, ("n_columns",)),
                     "design": D(F, ("n_design",))},
    "calibration": {"names": D(S, ("n_scales",)), "scales": D(F, ("n_scales",), finite=True),
                    "history": D(F, ("n_calibration_evaluations", 3))},
    "uq": {"parameter_names": D(S, ("n_uq_parameters",)), "ranges": D(F, ("n_uq_parameters", 2)),
           "samples": D(F, ("n_uq_samples", "n_uq_parameters")), "cobb_deg": D(F, ("n_uq_samples",)),
           "force_N": D(F, ("n_uq_samples",)), "converged": D(B, ("n_uq_samples",)),
           "sensitivity": D(F, ("n_uq_parameters", 2))},
    "pareto": {"kind": D(S, ("n_points",)), "lambda": D(F, ("n_points",)), "bound": D(F, ("n_points",)),
               "cobb_deg": D(F, ("n_points",)), "force_N": D(F, ("n_points",)), "objective": D(F, ("n_points",)),
               "peak_pressure_kPa": D(F, ("n_points",)), "kyphosis_deg": D(F, ("n_points",)),
               "lordosis_deg": D(F, ("n_points",)), "apical_rotation_deg": D(F, ("n_points",)),
               "designs": D(F, ("n_points", "n_design")), "steps": D(I, ("n_points",)),
               "seconds": D(F, ("n_points",)), "converged": D(B, ("n_points",))},
}

# Attributes of the groups above: name -> dtype; required when written and read, except those
# of OPTIONAL_ATTRS (files of older writers have no `solves`, `newton_iterations_total`, `fd_solve`).
GROUP_ATTRS = {
    "subject": {"id": S, "sex": S, "age_years": F, "height_cm": F},
    "brace": {"k_strap_N_per_m": F, "y_bottom_m": F, "y_top_m": F},
    "optimization": {"gradient": S, "steps": I, "evaluations": I, "solves": I, "wall_s": F, "converged": B,
                     "message": S, "reason": S, "newton_iterations_total": I, "fd_solve": S, "rejected": I,
                     "cobb": S},
    "pareto": {"lambda_default": F, "default_index": I, "wall_s": F, "first_s": F},
}
GROUP_ATTRS["calibration"] = {"test": S, "measured_cobb_deg": F, "calibrated_cobb_deg": F, "residual_deg": F,
                              "factor": F, "iterations": I, "evaluations": I, "input_sha256": S}
GROUP_ATTRS["uq"] = {"seed": I, "n_samples": I, "distribution": S, "cobb_nominal_deg": F, "force_nominal_N": F}
OPTIONAL_ATTRS = {"optimization": {"solves", "newton_iterations_total", "fd_solve", "reason", "rejected", "cobb"}}


def _shape_text(shape, dims):
    return "(" + ", ".join(str(dims.get(s, s)) for s in shape) + ("," if len(shape) == 1 else "") + ")"


def _fits(shape, spec, dims):
    """Whether `shape` fits `spec`, binding new size names into a copy of dims; (ok, new dims)."""
    if len(shape) != len(spec):
        return False, dims
    bound = dict(dims)
    for n, s in zip(shape, spec):
        if isinstance(s, int):
            if n != s:
                return False, dims
        elif bound.setdefault(s, n) != n:
            return False, dims
    return True, bound


def _as_array(value, d, where):
    """`value` as the array that is written, or SchemaError."""
    if d.dtype == "text":
        if not isinstance(value, str):
            raise SchemaError(f"{where}: expected a string, got {type(value).__name__}")
        return value
    if d.dtype == S:
        items = list(value)
        if not all(isinstance(v, str) for v in items):
            raise SchemaError(f"{where}: expected strings")
        return np.array(items, dtype=h5py.string_dtype())
    a = np.asarray(value)
    ok = {F: "fiu", I: "iu", B: "b"}[d.dtype]
    if a.dtype.kind not in ok or (a.dtype.kind == "u" and d.dtype == I and a.dtype.itemsize == 8):
        raise SchemaError(f"{where}: expected {d.dtype} values, got dtype {a.dtype}")
    return a.astype(d.dtype, copy=False)


def write_group(parent, name, data, dims, attrs=None):
    """Create group `name` under `parent` from `data` (keys: dataset paths inside the group),
    checked against GROUPS[name]; `attrs` against GROUP_ATTRS[name]. Updates `dims`."""
    spec = GROUPS[name]
    unknown = set(data) - set(spec)
    if unknown:
        raise SchemaError(f"/{name}: unknown datasets {sorted(unknown)}")
    arrays = {}
    for key, d in spec.items():
        where = f"/{name}/{key}"
        if data.get(key) is None:
            if not d.optional:
                raise SchemaError(f"{where}: missing")
            continue
        a = _as_array(data[key], d, where)
        if d.dtype != "text":
            ok, bound = _fits(a.shape, d.shape, dims)
            if not ok:
                raise SchemaError(f"{where}: expected shape {_shape_text(d.shape, dims)}, got {a.shape}")
            dims.update(bound)
        if d.finite and not np.all(np.isfinite(a)):
            raise StageFileError(parent.file.filename, where, "non-finite values (NaN or inf) — refusing to write")
        arrays[key] = a
    g = parent.create_group(name)
    for key, a in arrays.items():
        g.create_dataset(key, data=a)
    if attrs is not None or name in GROUP_ATTRS:
        _write_typed_attrs(g, name, attrs or {})
    return g


def _write_typed_attrs(g, name, attrs):
    spec = GROUP_ATTRS.get(name, {})
    missing = set(spec) - set(attrs) - OPTIONAL_ATTRS.get(name, set())
    if missing:
        raise SchemaError(f"/{name}: missing attributes {sorted(missing)}")
    for key, value in attrs.items():
        kind = spec.get(key)
        bad = (kind == S and not isinstance(value, str)) or \
              (kind == B and not isinstance(value, (bool, np.bool_))) or \
              (kind == I and (isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)))) or \
              (kind == F and (isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.number))))
        if bad:
            raise SchemaError(f"/{name}@{key}: expected {kind}, got {value!r}")
        g.attrs[key] = float(value) if kind == F else value


def write_attrs(parent, name, values):
    """Create group `name` holding `values` (scalars and strings) as attributes."""
    g = parent.create_group(name)
    for key, value in values.items():
        if isinstance(value, (str, np.str_)):
            value = str(value)
        elif not isinstance(value, (bool, int, float, np.number, np.bool_)):
            raise SchemaError(f"/{g.name.lstrip('/')}@{key}: expected a number or a string, got {value!r}")
        g.attrs[key] = value
    return g


def _plain(value):
    """An attribute as a Python scalar or str."""
    if isinstance(value, bytes):
        return value.decode()
    return value.item() if isinstance(value, np.generic) else value


def read_attrs(f, name):
    """The attributes of group `name` as a dict of Python scalars; {} if the group is absent."""
    return {k: _plain(v) for k, v in f[name].attrs.items()} if name in f else {}


def _read_dataset(f, path, d, dims, source):
    if path not in f:
        if d.optional:
            return None, dims
        raise StageFileError(source, f"/{path}", "missing dataset")
    obj = f[path]
    if not isinstance(obj, h5py.Dataset):
        raise StageFileError(source, f"/{path}", "expected a dataset, got a group")
    if d.dtype == "text":
        v = obj[()]
        if not isinstance(v, (bytes, str)):
            raise StageFileError(source, f"/{path}", "expected a string")
        return v.decode() if isinstance(v, bytes) else v, dims
    ok, bound = _fits(obj.shape, d.shape, dims)
    if not ok:
        raise StageFileError(source, f"/{path}", f"expected shape {_shape_text(d.shape, dims)}, got {obj.shape}")
    kind = obj.dtype.kind
    want = {F: "f", I: "iu", B: "b", S: "OSU"}[d.dtype]
    if kind not in want and not (d.dtype == F and kind in "iu"):
        raise StageFileError(source, f"/{path}", f"expected {d.dtype} values, got dtype {obj.dtype}")
    a = obj[()]
    if d.dtype == S:
        a = np.array([v.decode() if isinstance(v, bytes) else str(v) for v in np.ravel(a)]).reshape(obj.shape)
    elif d.dtype == F:
        a = np.asarray(a, float)
    return a, bound


def read_group(f, name, dims, optional=False):
    """The datasets of group `name` as a dict (keys as in GROUPS[name]) plus `attrs`; checked
    against the schema, binding sizes in `dims`. None if `optional` and the group is absent."""
    source = f.filename
    if name not in f:
        if optional:
            return None
        raise StageFileError(source, f"/{name}", "missing group")
    out = {}
    for key, d in GROUPS[name].items():
        value, bound = _read_dataset(f, f"{name}/{key}", d, dims, source)
        dims.update(bound)
        if value is not None:
            out[key] = value
    out["attrs"] = read_attrs(f, name)
    for key in sorted(set(GROUP_ATTRS.get(name, {})) - OPTIONAL_ATTRS.get(name, set())):
        if key not in out["attrs"]:
            raise StageFileError(source, f"/{name}@{key}", "missing attribute")
    return out
