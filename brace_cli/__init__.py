"""brace-design: personalised scoliosis braces by differentiable biomechanics.

The Python API, one function per stage and command of the `brace` CLI (which wraps them)::

    import brace_cli as bc
    trunk = bc.mesh("subjects/S1.yaml", pipeline="pipelines/coarse.yaml")
    brace = bc.init_brace(trunk)
    eq = bc.simulate(brace, design=[1, 1, 1, -0.02, 0.02, -0.02])
    opt = bc.optimize(eq, gradient="adjoint")
    opt.save("work/S1/opt.h5"); again = bc.load("work/S1/opt.h5")

Stages: `mesh`, `calibrate`, `init_brace`, `simulate`, `optimize` return stage objects (`MeshStage`,
`BraceStage`, `SimStage`, `OptStage`: stages/objects.py) that hold what their stage file holds;
`load` reads any stage file. Commands: `uq`, `gradcheck`, `build_report` (`brace report`; `brace_cli.report` is the
report subpackage), `export`, `export_subject`, `inspect`, `sweep`; `model_of` gives the scene
model of a stage (tests, benchmarks).

The names are loaded on first use (module `__getattr__`), because the start-up cost is
measured: `import brace_cli` takes 2 ms and `brace --help` about 0.07 s, while importing the
stage functions loads numpy, scipy, h5py and numba (0.8 s for stages.objects, 1.3-1.7 s for
stages.mesh or stages.simulate on the 2-core test machine); neither `import brace_cli` nor the
CLI's `brace --help` imports them (tests/test_cli.py).
"""
import importlib

__version__ = "0.1.0"

_API = {
    "mesh": "brace_cli.stages.mesh", "init_brace": "brace_cli.stages.init_brace",
    "calibrate": "brace_cli.stages.calibrate", "uq": "brace_cli.stages.uq",
    "simulate": "brace_cli.stages.simulate", "optimize": "brace_cli.stages.simulate",
    "pareto": "brace_cli.stages.pareto", "ParetoStage": "brace_cli.stages.objects",
    "load": "brace_cli.stages.objects", "MeshStage": "brace_cli.stages.objects",
    "BraceStage": "brace_cli.stages.objects", "SimStage": "brace_cli.stages.objects",
    "OptStage": "brace_cli.stages.objects", "build_report": "brace_cli.report.tables",
    "export": "brace_cli.stages.export", "export_subject": "brace_cli.stages.export",
    "inspect": "brace_cli.stages.summary",
    "gradcheck": "brace_cli.stages.gradcheck", "sweep": "brace_cli.stages.sweep", "model_of": "brace_cli.stages.engine",
}
__all__ = sorted(_API)


def __getattr__(name):
    if name not in _API:
        raise AttributeError(f"module 'brace_cli' has no attribute {name!r}")
    value = getattr(importlib.import_module(_API[name]), name)
    globals()[name] = value  # loaded once
    return value


def __dir__():
    return sorted(set(globals()) | set(_API))
