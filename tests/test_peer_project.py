"""The project's own entry in the peer benchmark (benchmarks/peers/project.py: a System built
from mesh arrays, with its own body-force term) still runs on the engine's term interface, and
converges to the tolerance the benchmark checks every peer against (problem.Reference)."""
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks" / "peers"))
import problem as P  # noqa: E402
import project  # noqa: E402


def test_peer_project_solves_the_benchmark_problem_on_a_small_mesh():
    mesh = P.make_mesh(800)
    out = project.run(mesh)
    resid = P.Reference(mesh).residual(out["u"])
    assert out["iterations"] >= 2 and resid <= P.TOLERANCE_N, (out["iterations"], resid)
    assert P.max_displacement(out["u"]) > 1e-4 and np.isfinite(out["u"]).all()
