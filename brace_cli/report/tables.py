"""Cohort report: the paper's Tables 1–3 as CSV + Markdown, and the figures (figures.py).

`build_report(inputs, outdir)` reads every `opt.h5` (and a sibling `opt<fd_suffix>.h5` with the
finite-difference optimisation, if present) and writes

* `subjects.csv`  — Table 1: subject, sex, age_years, height_cm, cobb_deg (rest), tets, skin_triangles
* `cobb.csv`      — Table 2: subject, cobb_before_deg, cobb_after_deg, reduction_deg, reduction_pct, force_N,
  then those of the clinical metrics of report/clinical.CLINICAL_METRICS (peak pressure, apical
  rotation, kyphosis, lordosis and trunk shift, rest and braced) that the files have
* `timing.csv`    — Table 3: subject, steps, time_min, time_per_step_min, fd_steps, fd_time_min,
  fd_time_per_step_min, speedup_total, speedup_per_step (fd columns blank without an fd file)

each with a final `avg` row (column means over the subjects that have a value; the speed-up
average is the mean of the per-subject ratios, as in the paper), a Markdown copy `.md` whose
avg row is `mean ± std` (sample standard deviation, n − 1), and the figures. Every file is
written atomically (NAME.tmp, then rename).

A subject whose optimisation failed (an input `opt.h5` that does not exist, with the failure
record `opt.h5.failed` of `brace optimize --record-failure` beside it; io/failure.py) is a row
of Table 1, a row with blanks in Tables 2 and 3, and a row of `failed.csv` / `failed.md`
(subject, stage, file, reason), written only when something failed; likewise a failed fd run.
With a `pareto.h5` beside a subject's `opt.h5` (`brace pareto`), `pareto.csv` / `.md` and
`<id>_pareto.png` (report/clinical.py).
"""
from __future__ import annotations

import csv
import io
import logging
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from brace_cli.errors import InputError
from brace_cli.io.atomic import atomic_path
from brace_cli.io.failure import read_failure, record_path
from brace_cli.io.stagefile import open_stage, read
from brace_cli.report.clinical import CLINICAL_METRICS, PARETO_COLUMNS, load_front, pareto_rows, pareto_sibling
from brace_cli.report.uq import uq_intervals, write_intervals

log = logging.getLogger("brace.report")

SUBJECT_COLUMNS = ("subject", "sex", "age_years", "height_cm", "cobb_deg", "tets", "skin_triangles")
COBB_COLUMNS = ("subject", "cobb_before_deg", "cobb_after_deg", "reduction_deg", "reduction_pct", "force_N",
                "N_per_deg", "strap_tension_N", "peak_pressure_kPa")
FAILED_COLUMNS = ("subject", "optimisation", "file", "reason")
TIMING_COLUMNS = ("subject", "steps", "time_min", "time_per_step_min", "fd_steps", "fd_time_min",
                  "fd_time_per_step_min", "speedup_total", "speedup_per_step")

# Markdown number formats per column (the CSV keeps full precision).
MD_FORMATS = {
    "age_years": ".1f", "height_cm": ".1f", "cobb_deg": ".1f", "tets": ".0f", "skin_triangles": ".0f",
    "cobb_before_deg": ".1f", "cobb_after_deg": ".1f", "reduction_deg": ".1f", "reduction_pct": ".1f",
    "force_N": ".1f", "N_per_deg": ".1f", "strap_tension_N": ".1f", "peak_pressure_kPa": ".1f", "steps": ".1f",
    "time_min": ".2f", "time_per_step_min": ".3f", "fd_steps": ".1f",
    "fd_time_min": ".2f", "fd_time_per_step_min": ".3f", "speedup_total": ".1f", "speedup_per_step": ".1f",
    **{k: ".1f" for k in CLINICAL_METRICS}, "lambda": ".3g", "bound": ".4g", "objective": ".4f",
    "seconds": ".1f", "default": ".0f",
}
MD_SUFFIX = {"speedup_total": "×", "speedup_per_step": "×"}


# ---------------------------------------------------------------------------------------------
# Reading
# ---------------------------------------------------------------------------------------------

@dataclass
class Result:
    """Everything the tables and figures need from one opt stage file (SI units)."""
    path: str
    subject: dict
    metrics: dict
    optimization: dict
    history: np.ndarray
    columns: list
    n_tets: int
    n_skin_triangles: int
    arrays: dict = field(default_factory=dict, repr=False)
    failed: str = None  # the reason, for a failed optimisation (its failure record)

    @property
    def id(self):
        return str(self.subject["id"])

    def col(self, name):
        """History column by name (None if the file has no such column)."""
        if name not in self.columns or self.history.size == 0:
            return None
        return self.history[:, self.columns.index(name)]


def _attr(f, group, key, kind, path):
    g = f[group] if group in f else None
    if g is None:
        raise InputError(path, f"/{group}", "missing group")
    if key not in g.attrs:
        raise InputError(path, f"/{group}@{key}", "missing attribute")
    v = g.attrs[key]
    if isinstance(v, bytes):
        v = v.decode()
    if kind is str:
        return str(v)
    if kind is bool:
        return bool(v)
    try:
        x = float(np.asarray(v).item())
    except (TypeError, ValueError):
        raise InputError(path, f"/{group}@{key}", f"expected a number, got {v!r}") from None
    if not math.isfinite(x):
        raise InputError(path, f"/{group}@{key}", f"expected a finite number, got {x}")
    return int(round(x)) if kind is int else x


def _ds(f, name, path, shape_tail=None, dtype=float, optional=False):
    if name not in f:
        if optional:
            return None
        raise InputError(path, f"/{name}", "missing dataset")
    a = np.asarray(read(f, name, path))
    if dtype is not None and a.dtype.kind not in "US":
        a = a.astype(dtype)
    if shape_tail is not None:
        ok = a.ndim == 1 + len(shape_tail) and all(s is None or a.shape[1 + k] == s for k, s in enumerate(shape_tail))
        if not ok:
            tail = ", ".join("k" if s is None else str(s) for s in shape_tail)
            raise InputError(path, f"/{name}", f"expected shape (n{', ' if tail else ''}{tail}), got {a.shape}")
    if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
        raise InputError(path, f"/{name}", "expected finite values (found NaN or inf)")
    return a


# Datasets read for the figures: name -> (shape tail, dtype, optional)
_FIGURE_DATA = {
    "skin/vertices": ((3,), float, False), "skin/faces": ((3,), np.int64, False),
    "tissue/nodes": ((3,), float, False),
    "bones/rest_translation": ((3,), float, False), "bones/rest_rotation": ((3, 3), float, False),
    "bones/sample_points": ((3,), float, True), "bones/sample_bone": ((), np.int64, True),
    "bones/kind": ((), None, True),
    "spine/names": ((), None, False), "spine/bone_index": ((), np.int64, False),
    "spine/endplate_sup": ((3,), float, False), "spine/endplate_inf": ((3,), float, False),
    "brace/vertices": ((3,), float, False), "brace/faces": ((3,), np.int64, False),
    "brace/half": ((), np.int64, False),
    "brace/heights_m": ((), float, False), "brace/design_initial": ((), float, False),
    "brace/center_x_m": (None, float, True),
    "state/design": ((), float, True), "state/bones/translation": ((3,), float, False),
    "state/bones/rotation": ((3, 3), float, False), "state/tissue/nodes": ((3,), float, False),
    "state/brace/vertices": ((3,), float, False), "state/brace/vertex_pressure_Pa": ((), float, False),
    "state/contact/area_m2": ((), float, True), "state/contact/pressure_Pa": ((), float, True),
}


def load_result(path, with_arrays=True):
    """Read one opt stage file into a `Result`; one-line `InputError`s for anything missing."""
    path = str(path)
    with open_stage(path, ("opt",)) as f:
        if "subject" not in f:
            raise InputError(path, "/subject", "missing group")
        subj = {"id": _attr(f, "subject", "id", str, path)}
        for k, kind in (("sex", str), ("age_years", float), ("height_cm", float)):
            subj[k] = _attr(f, "subject", k, kind, path)
        metrics = {k: _attr(f, "metrics", k, float, path) for k in ("cobb_rest_deg", "cobb_deg", "total_force_N")}
        for k in ("cobb_upper_end", "cobb_lower_end"):
            if "metrics" in f and k in f["metrics"].attrs:
                metrics[k] = _attr(f, "metrics", k, str, path)
        for k in ("objective", "peak_pressure_kPa", "strap_tension_N", *CLINICAL_METRICS):
            if "metrics" in f and k in f["metrics"].attrs:
                metrics[k] = _attr(f, "metrics", k, float, path)
        opt = {"gradient": _attr(f, "optimization", "gradient", str, path),
               "steps": _attr(f, "optimization", "steps", int, path),
               "wall_s": _attr(f, "optimization", "wall_s", float, path)}
        for k, kind in (("evaluations", int), ("converged", bool), ("message", str)):
            if k in f["optimization"].attrs:
                opt[k] = _attr(f, "optimization", k, kind, path)
        if opt["steps"] < 0 or opt["wall_s"] < 0:
            raise InputError(path, "/optimization@steps", "expected non-negative steps and wall_s")
        hist = _ds(f, "optimization/history", path, (None,), float, optional=True)
        cols = list(_ds(f, "optimization/columns", path, (), None, optional=True) if "optimization/columns" in f
                    else [])
        if hist is None:
            hist = np.zeros((0, 0))
        elif hist.shape[1] != len(cols):
            raise InputError(path, "/optimization/columns",
                             f"expected {hist.shape[1]} names (one per history column), got {len(cols)}")
        tets = f["tissue/tets"] if "tissue/tets" in f else None
        faces = f["skin/faces"] if "skin/faces" in f else None
        if tets is None:
            raise InputError(path, "/tissue/tets", "missing dataset")
        if faces is None:
            raise InputError(path, "/skin/faces", "missing dataset")
        arrays = {}
        if with_arrays:
            for name, (tail, dtype, optional) in _FIGURE_DATA.items():
                a = _ds(f, name, path, tail, dtype, optional)
                if a is not None:
                    arrays[name] = a
            _check_figure_data(arrays, path)
        return Result(path, subj, metrics, opt, hist, [str(c) for c in cols], int(tets.shape[0]),
                      int(faces.shape[0]), arrays)


def _check_figure_data(a, path):
    nb = len(a["bones/rest_translation"])
    for name in ("bones/rest_rotation", "state/bones/translation", "state/bones/rotation"):
        if len(a[name]) != nb:
            raise InputError(path, f"/{name}", f"expected {nb} bones like /bones/rest_translation, got {len(a[name])}")
    if a["state/tissue/nodes"].shape != a["tissue/nodes"].shape:
        raise InputError(path, "/state/tissue/nodes", f"expected shape {a['tissue/nodes'].shape} like /tissue/nodes")
    if len(a["tissue/nodes"]) and len(a["tissue/nodes"]) < len(a["skin/vertices"]):
        raise InputError(path, "/tissue/nodes", "expected the skin vertices as the first tissue nodes")
    ns = len(a["spine/names"])
    for name in ("spine/bone_index", "spine/endplate_sup", "spine/endplate_inf"):
        if len(a[name]) != ns:
            raise InputError(path, f"/{name}", f"expected {ns} entries like /spine/names")
    if ns < 2 or a["spine/bone_index"].min() < 0 or a["spine/bone_index"].max() >= nb:
        raise InputError(path, "/spine/bone_index", f"expected at least 2 vertebrae with bone indices in [0, {nb})")
    nv = len(a["brace/vertices"])
    for name in ("brace/half", "state/brace/vertices"):
        if len(a[name]) != nv:
            raise InputError(path, f"/{name}", f"expected {nv} entries like /brace/vertices, got {len(a[name])}")
    if a["brace/faces"].size and (a["brace/faces"].min() < 0 or a["brace/faces"].max() >= nv):
        raise InputError(path, "/brace/faces", f"expected vertex indices in [0, {nv})")
    if a["skin/faces"].size and (a["skin/faces"].min() < 0 or a["skin/faces"].max() >= len(a["skin/vertices"])):
        raise InputError(path, "/skin/faces", f"expected vertex indices in [0, {len(a['skin/vertices'])})")
    if len(a["state/brace/vertex_pressure_Pa"]) != nv:
        raise InputError(path, "/state/brace/vertex_pressure_Pa", f"expected {nv} values (one per brace vertex)")
    if len(a.get("state/contact/area_m2", ())) != len(a.get("state/contact/pressure_Pa", ())):
        raise InputError(path, "/state/contact/area_m2", "expected one area per skin point of /state/contact")
    if "bones/sample_points" in a and len(a.get("bones/sample_bone", ())) != len(a["bones/sample_points"]):
        raise InputError(path, "/bones/sample_bone", "expected one bone index per sample point")
    if 2 * len(a["brace/heights_m"]) != len(a["brace/design_initial"]):
        raise InputError(path, "/brace/design_initial", f"expected {2 * len(a['brace/heights_m'])} values (2K)")


def fd_sibling(path, fd_suffix="_fd"):
    """`work/S1/opt.h5` -> `work/S1/opt_fd.h5`."""
    p = Path(path)
    return p.with_name(p.stem + fd_suffix + p.suffix)


def _natural_key(s):
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", s)]


def pair_inputs(paths, fd_suffix="_fd"):
    """[(opt path, fd path or None)]: each input paired with its sibling fd file if it exists.

    An input that is itself the fd sibling of another input (e.g. from `work/*/opt*.h5`) is
    not a subject of its own.
    """
    paths = [Path(p) for p in paths]
    given = {p.resolve() for p in paths}
    pairs, seen = [], set()
    for p in paths:
        if fd_suffix and p.stem.endswith(fd_suffix):
            base = p.with_name(p.stem[: -len(fd_suffix)] + p.suffix)
            if base.resolve() in given:
                continue
        if p.resolve() in seen:
            continue
        seen.add(p.resolve())
        fd = fd_sibling(p, fd_suffix) if fd_suffix else None
        pairs.append((p, fd if fd is not None and (fd.exists() or record_path(fd).exists()) else None))
    return pairs


def failed_result(path):
    """The `Result` of a failed optimisation, from its failure record (io/failure.py)."""
    rec = read_failure(record_path(path))
    subj = dict(rec["subject"])
    metrics = {"cobb_rest_deg": rec["cobb_rest_deg"]} if rec["cobb_rest_deg"] is not None else {}
    return Result(str(path), subj, metrics, {}, np.zeros((0, 0)), [], rec["tets"], rec["skin_triangles"],
                  failed=f"{rec['stage']}: {rec['error']}")


def _load(path, with_arrays):
    p = Path(path)
    if not p.exists() and record_path(p).exists():
        return failed_result(p)
    return load_result(p, with_arrays)


def load_cohort(paths, fd_suffix="_fd", with_arrays=True):
    """[(Result, fd Result or None)] sorted by subject id (natural order: S2 before S10)."""
    if not paths:
        raise InputError("brace report", "FILES", "expected at least one opt.h5 file")
    out = []
    for p, fd in pair_inputs(paths, fd_suffix):
        r = _load(p, with_arrays)
        rf = None
        if fd is not None:
            rf = _load(fd, with_arrays=False)
            if rf.id != r.id:
                raise InputError(fd, "/subject@id", f"expected subject {r.id!r} like {p}, got {rf.id!r}")
            if not rf.failed and rf.optimization["gradient"] != "fd":
                raise InputError(fd, "/optimization@gradient", f"expected 'fd', got {rf.optimization['gradient']!r}")
        if not r.failed and r.optimization["gradient"] != "adjoint":
            log.warning("%s: /optimization@gradient is %r, not 'adjoint'", p, r.optimization["gradient"])
        out.append((r, rf))
    ids = [r.id for r, _ in out]
    dup = sorted({i for i in ids if ids.count(i) > 1})
    if dup:
        files = [r.path for r, _ in out if r.id == dup[0]]
        raise InputError(files[1], "/subject@id", f"expected one file per subject; {dup[0]!r} is also in {files[0]}")
    out.sort(key=lambda rr: _natural_key(rr[0].id))
    return out


# ---------------------------------------------------------------------------------------------
# Tables
# ---------------------------------------------------------------------------------------------

@dataclass
class Table:
    name: str
    columns: tuple
    rows: list  # per subject: list of values (str, int, float or None = blank)

    def numeric(self, j):
        return all(isinstance(r[j], (int, float)) or r[j] is None for r in self.rows) and \
            any(isinstance(r[j], (int, float)) for r in self.rows)

    def stats(self):
        """Per column: (mean, std, n) over the non-blank values, or None for text columns."""
        out = []
        for j in range(len(self.columns)):
            if j == 0 or not self.numeric(j):
                out.append(None)
                continue
            v = np.array([r[j] for r in self.rows if r[j] is not None], float)
            out.append((float(v.mean()), float(v.std(ddof=1)) if len(v) > 1 else None, len(v)) if len(v) else None)
        return out


def _div(a, b):
    return a / b if (a is not None and b not in (None, 0)) else None


def subjects_table(cohort):
    rows = [[r.id, *(r.subject.get(k) for k in ("sex", "age_years", "height_cm")), r.metrics.get("cobb_rest_deg"),
             r.n_tets, r.n_skin_triangles] for r, _ in cohort]
    return Table("subjects", SUBJECT_COLUMNS, rows)


def cobb_table(cohort):
    """Table 2; with the clinical metrics (CLINICAL_METRICS) that at least one subject's file has."""
    extra = [k for k in CLINICAL_METRICS if any(r.metrics.get(k) is not None for r, _ in cohort)]
    rows = []
    for r, _ in cohort:
        before, after = r.metrics.get("cobb_rest_deg"), r.metrics.get("cobb_deg")
        red = before - after if after is not None else None
        force = r.metrics.get("total_force_N")
        rows.append([r.id, before, after, red, _div(100.0 * red, before) if red is not None else None,
                     force, _div(force, red) if red is not None and red > 0 else None,  # N per degree
                     r.metrics.get("strap_tension_N"), r.metrics.get("peak_pressure_kPa")])
        rows[-1] += [r.metrics.get(k) for k in extra]
    return Table("cobb", COBB_COLUMNS + tuple(extra), rows)


def timing_table(cohort):
    rows = []
    for r, rf in cohort:
        steps = r.optimization.get("steps")
        tmin = r.optimization["wall_s"] / 60.0 if not r.failed else None
        tps = _div(tmin, steps)
        fs = ft = ftps = None
        if rf is not None and not rf.failed:
            fs, ft = rf.optimization["steps"], rf.optimization["wall_s"] / 60.0
            ftps = _div(ft, fs)
        rows.append([r.id, steps, tmin, tps, fs, ft, ftps, _div(ft, tmin), _div(ftps, tps)])
    return Table("timing", TIMING_COLUMNS, rows)


def failed_table(cohort):
    """Failed optimisations (adjoint and fd): subject, stage, file, reason."""
    rows = [[r.id, "adjoint" if k == 0 else "fd", r.path, r.failed] for rr in cohort
            for k, r in enumerate(rr) if r is not None and r.failed]
    return Table("failed", FAILED_COLUMNS, rows)


def _csv_value(v):
    if v is None:
        return ""
    if isinstance(v, (bool, np.bool_)):
        return str(int(v))
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return f"{float(v):.10g}"
    return str(v)


def csv_text(table):
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(table.columns)
    for r in table.rows:
        w.writerow([_csv_value(v) for v in r])
    avg = ["avg"] + [("" if s is None else _csv_value(s[0])) for s in table.stats()[1:]]
    w.writerow(avg)
    return buf.getvalue()


def _md_value(col, v):
    if v is None:
        return "—"
    if isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool):
        fmt = MD_FORMATS.get(col, ".4g")
        if isinstance(v, (int, np.integer)) and fmt.endswith("f"):
            return f"{int(v)}" + MD_SUFFIX.get(col, "")
        return f"{float(v):{fmt}}" + MD_SUFFIX.get(col, "")
    return str(v).replace("|", "\\|")


def markdown_text(table, title=None):
    cols = table.columns
    lines = []
    if title:
        lines += [f"**{title}**", "", "avg: mean ± sample standard deviation (n − 1) over the subjects with a value.",
                  ""]
    lines.append("| " + " | ".join(cols) + " |")
    align = ["---"] + ["---:" if table.numeric(j) else "---" for j in range(1, len(cols))]
    lines.append("| " + " | ".join(align) + " |")
    for r in table.rows:
        lines.append("| " + " | ".join(_md_value(c, v) for c, v in zip(cols, r)) + " |")
    cells = ["avg"]
    for c, s in zip(cols[1:], table.stats()[1:]):
        if s is None:
            cells.append("—")
        else:
            mean, std, _ = s
            fmt = MD_FORMATS.get(c, ".4g")
            fmt = ".1f" if fmt == ".0f" else fmt  # a mean of counts keeps one decimal
            txt = f"{mean:{fmt}}"
            if std is not None:
                txt += f" ± {std:{fmt}}"
            cells.append(txt + MD_SUFFIX.get(c, ""))
    lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


TITLES = {
    "subjects": "Table 1 — subjects (Cobb angle at rest; simulation mesh sizes)",
    "cobb": "Table 2 — in-brace Cobb angle before/after optimisation and total contact force",
    "timing": "Table 3 — optimisation time: adjoint (ours) vs finite differences (fd); minutes",
    "failed": "Failed optimisations (no equilibrium; blank rows in Tables 2 and 3)",
    "pareto": "Cobb–force fronts (`brace pareto`): one row per point; default = the configuration's λ",
}


def write_text(path, text):
    with atomic_path(path) as tmp:
        with open(tmp, "w", encoding="utf-8", newline="") as fh:
            fh.write(text)


def write_table(table, outdir):
    outdir = Path(outdir)
    paths = [outdir / f"{table.name}.csv", outdir / f"{table.name}.md"]
    write_text(paths[0], csv_text(table))
    write_text(paths[1], markdown_text(table, TITLES.get(table.name)))
    return paths


# ---------------------------------------------------------------------------------------------
# Driver
# ---------------------------------------------------------------------------------------------

def summary_lines(cohort, tables):
    sub, cobb, tim = (t.stats() for t in tables)
    n = len(cohort)
    nfd = sum(1 for _, rf in cohort if rf is not None)

    def ms(s, unit="", fmt=".1f"):
        if s is None:
            return "n/a"
        return f"{s[0]:{fmt}}" + (f" ± {s[1]:{fmt}}" if s[1] is not None else "") + unit

    c = dict(zip(COBB_COLUMNS, cobb))
    t = dict(zip(TIMING_COLUMNS, tim))
    lines = [f"report: {n} subject{'s' if n != 1 else ''} ({', '.join(r.id for r, _ in cohort)}), {nfd} with fd",
             f"Cobb {ms(c['cobb_before_deg'], ' deg')} -> {ms(c['cobb_after_deg'], ' deg')}; reduction "
             f"{ms(c['reduction_deg'], ' deg')} ({ms(c['reduction_pct'], ' %')}); force {ms(c['force_N'], ' N')}"
             f" ({ms(c['N_per_deg'], ' N/deg')}); strap {ms(c['strap_tension_N'], ' N')}; "
             f"peak pressure {ms(c['peak_pressure_kPa'], ' kPa')}",
             f"time adjoint {ms(t['time_min'], ' min', '.2f')} ({ms(t['steps'], ' steps')})"
             + (f"; fd {ms(t['fd_time_min'], ' min', '.2f')}; speed-up {ms(t['speedup_total'], 'x')} total, "
                f"{ms(t['speedup_per_step'], 'x')} per step" if nfd else "; no fd files")]
    return lines


def build_report(paths, outdir, fd_suffix="_fd", figures=True, dpi=110):
    """Write tables (and figures) for the opt files `paths` into `outdir`; returns written paths."""
    outdir = Path(outdir)
    cohort = load_cohort(paths, fd_suffix, with_arrays=figures)
    tables = [subjects_table(cohort), cobb_table(cohort), timing_table(cohort)]
    failed = failed_table(cohort)
    written = []
    fronts = {r.id: load_front(p, r.id) for r, _ in cohort if not r.failed and (p := pareto_sibling(r.path))}
    pareto = Table("pareto", PARETO_COLUMNS, [row for sid, f in fronts.items() for row in pareto_rows(sid, f)])
    for t in tables + ([failed] if failed.rows else []) + ([pareto] if pareto.rows else []):
        written += write_table(t, outdir)
    intervals = uq_intervals(paths)  # the uncertainty studies beside the opt files, if any
    if intervals:
        written.append(write_intervals(outdir / "uq_intervals.csv", intervals))
    done = [(r, rf if rf is None or not rf.failed else None) for r, rf in cohort if not r.failed]
    if figures and done:
        from brace_cli.report import figures as fg  # noqa: PLC0415 (matplotlib: 0.5 s, not for --no-figures)
        for r, rf in done:
            written += fg.subject_figures(r, rf, outdir, dpi=dpi)
            if r.id in fronts:
                written.append(fg.pareto_figure(r.id, fronts[r.id], r.metrics, outdir / f"{r.id}_pareto.png", dpi))
        written.append(fg.cohort_figure(done, outdir / "cohort.png", dpi=dpi))
    for line in summary_lines(cohort, tables):
        log.info("%s", line)
    for sid, kind, path, reason in failed.rows:
        log.warning("report: %s (%s) failed: %s", sid, kind, reason)
    log.info("report: wrote %d files to %s", len(written), outdir)
    return written
