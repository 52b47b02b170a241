"""Stage objects: what a stage file holds, in memory (docs/hdf5.md), and `load`.

`MeshStage` (mesh.h5), `BraceStage` (brace.h5), `SimStage` (sim.h5), `OptStage` (opt.h5),
`ParetoStage` (pareto.h5). Each
holds the root attributes (`config_yaml`, `input_sha256`, `wall_s`), the trunk (`Trunk`: /subject,
/skin, /bones, /spine, /tissue, /joints), `metrics` (the attributes of /metrics) and `timing`
(/timing), and by stage `brace` (the /brace dict of brace/file.py), `state` (/state: a dict keyed by
the dataset paths inside /state, e.g. "tissue/nodes") and `optimization` (/optimization: `history`,
`columns`, `design` and its attributes under `attrs`). A later stage carries the groups of its
input it does not replace, as its file does.

`save(path)` writes exactly the file the CLI writes, atomically; `load(path)` reads any stage
file. Stage objects are values: stage functions never modify their input, and nothing should.
"""
import contextlib
import dataclasses
from pathlib import Path
from typing import ClassVar

from brace_cli.anatomy.trunk import Trunk, read_trunk, write_trunk
from brace_cli.brace.file import read_brace, write_brace
from brace_cli.errors import StageFileError
from brace_cli.io.config import resolve_config, safe_load
from brace_cli.io.schema import read_attrs, read_group, write_attrs, write_group
from brace_cli.io.stagefile import STAGES, memory_image, open_stage, seal, sha256_file, stage_writer


@dataclasses.dataclass(kw_only=True, eq=False)
class Stage:
    stage: ClassVar[str] = ""
    trunk: Trunk
    config_yaml: str            # /@config_yaml: the full resolved configuration
    metrics: dict               # /metrics attributes
    timing: dict                # /timing attributes (per-phase wall times, s)
    input_sha256: str = ""      # /@input_sha256: SHA-256 of the input file ("" for an in-memory input)
    wall_s: float = 0.0         # /@wall_s: the stage's wall time (s), writing excluded
    path: Path = None           # the file this object was read from or last saved to
    file_sha256: str = None     # that file's SHA-256 (the input_sha256 of a stage run on it)

    @property
    def config(self):
        """The stored configuration as a dict (every key of pipelines/default.yaml)."""
        return safe_load(self.config_yaml)

    @property
    def name(self):
        """How messages name this stage: its file, or `<in-memory STAGE stage of ID>`."""
        if self.path is not None:
            return str(self.path)
        return f"<in-memory {self.stage} stage of {self.trunk.subject['id']}>"

    def root_attrs(self):
        return {"stage": self.stage, "config_yaml": self.config_yaml, "input_sha256": self.input_sha256,
                "wall_s": float(self.wall_s)}

    def write(self, f):
        """Write every group of this stage into the open h5py file `f` (then `seal` it)."""
        dims = {}
        write_trunk(f, self.trunk, dims)
        self._write_groups(f, dims)
        write_attrs(f, "metrics", self.metrics)
        write_attrs(f, "timing", self.timing)

    def _write_groups(self, f, dims):
        pass

    def save(self, path):
        """Write the stage file (atomically: PATH.tmp, renamed on success); returns self."""
        with stage_writer(path, self.root_attrs()) as f:
            self.write(f)
        self.path, self.file_sha256 = Path(path), sha256_file(path)
        return self

    @contextlib.contextmanager
    def h5(self):
        """This stage as an open, read-only-by-convention h5py.File: its file if it came from or
        went to one, else an in-memory image written like its file."""
        if self.path is not None:
            with open_stage(self.path, (self.stage,)) as f:
                yield f
            return
        with memory_image(self.name) as f:
            self.write(f)
            seal(f, self.root_attrs())
            yield f

    @classmethod
    def _read(cls, f, dims):
        """Keyword arguments of the stage's constructor from an open stage file."""
        a = f.attrs
        return dict(trunk=read_trunk(f, dims), config_yaml=str(a["config_yaml"]),
                    input_sha256=str(a.get("input_sha256", "")), wall_s=float(a.get("wall_s", 0.0)),
                    metrics=read_attrs(f, "metrics"), timing=read_attrs(f, "timing"))


@dataclasses.dataclass(kw_only=True, eq=False)
class MeshStage(Stage):
    """mesh.h5: the trunk; metrics `cobb_rest_deg`, `cobb_upper_end`, `cobb_lower_end`."""
    stage: ClassVar[str] = "mesh"


@dataclasses.dataclass(kw_only=True, eq=False)
class BraceStage(Stage):
    """brace.h5: the trunk and the reference brace with its design space (`brace`)."""
    stage: ClassVar[str] = "brace"
    brace: dict

    def _write_groups(self, f, dims):
        write_brace(f, self.brace, dims)

    @classmethod
    def _read(cls, f, dims):
        return super()._read(f, dims) | {"brace": read_brace(f, dims)}


@dataclasses.dataclass(kw_only=True, eq=False)
class SimStage(Stage):
    """sim.h5: an equilibrium (`state`) at a design; `brace` None on a file without one."""
    stage: ClassVar[str] = "sim"
    brace: dict = None
    state: dict

    @property
    def design(self):
        """The design p of the state (None without a brace)."""
        return self.state.get("design")

    def _write_groups(self, f, dims):
        if self.brace is not None:
            write_brace(f, self.brace, dims)
        write_group(f, "state", self.state, dims)

    @classmethod
    def _read(cls, f, dims):
        out = super()._read(f, dims)  # the trunk first: its sizes name the others' errors
        out["brace"] = read_brace(f, dims) if "brace" in f else None
        out["state"] = read_group(f, "state", dims)
        out["state"].pop("attrs")
        return out


@dataclasses.dataclass(kw_only=True, eq=False)
class OptStage(SimStage):
    """opt.h5: the optimised design's equilibrium and the optimisation (`optimization`)."""
    stage: ClassVar[str] = "opt"
    optimization: dict

    @property
    def design(self):
        """The optimised design p (/optimization/design)."""
        return self.optimization["design"]

    def _write_groups(self, f, dims):
        super()._write_groups(f, dims)
        o = self.optimization
        write_group(f, "optimization", {k: o[k] for k in ("history", "columns", "design")}, dims, attrs=o["attrs"])

    @classmethod
    def _read(cls, f, dims):
        return super()._read(f, dims) | {"optimization": read_group(f, "optimization", dims)}


@dataclasses.dataclass(kw_only=True, eq=False)
class ParetoStage(SimStage):
    """pareto.h5: the Cobb–force front (`pareto`: the /pareto datasets, attributes under
    `attrs`); `state` and `metrics` are the default-λ point's equilibrium."""
    stage: ClassVar[str] = "pareto"
    pareto: dict

    @property
    def design(self):
        """The default-λ point's design."""
        return self.pareto["designs"][int(self.pareto["attrs"]["default_index"])]

    def _write_groups(self, f, dims):
        super()._write_groups(f, dims)
        p = self.pareto
        write_group(f, "pareto", {k: v for k, v in p.items() if k != "attrs"}, dims, attrs=p["attrs"])

    @classmethod
    def _read(cls, f, dims):
        return super()._read(f, dims) | {"pareto": read_group(f, "pareto", dims)}


CLASSES = {c.stage: c for c in (MeshStage, BraceStage, SimStage, OptStage, ParetoStage)}


def load(path, accept=STAGES):
    """The stage object of a stage file (any of `accept`); typed errors (StageFileError, exit
    code 4) for a file that is missing, corrupt, of another stage or does not fit the schema."""
    with open_stage(path, accept) as f:
        stage = CLASSES[str(f.attrs["stage"])]
        obj = stage(**stage._read(f, {}))
    obj.path, obj.file_sha256 = Path(path), sha256_file(path)
    return obj


def as_stage(stage, accept=STAGES):
    """A stage object from a stage object or a path, checked to be one of `accept`."""
    if isinstance(stage, Stage):
        if stage.stage not in accept:
            raise StageFileError(stage.name, "/@stage",
                                 f"expected a stage file of stage {'|'.join(accept)}, got {stage.stage!r}")
        return stage
    return load(stage, accept)


def stage_config(stage, pipeline=None, overrides=()):
    """The configuration of a stage run on `stage`: its stored one (or `pipeline`) + overrides."""
    return resolve_config(pipeline, overrides or (), stage.config_yaml, f"{stage.name}: /@config_yaml")

