"""Every exit code of the `brace` CLI, each provoked for real (errors.py: one code per error kind;
gradcheck's 1 is in test_taylor.py): the real CLI in a subprocess where the process's code is
the point, the in-process click runner where a function has to be replaced (70). Each failure is
one line on stderr, no traceback, and leaves no output file.
"""
import fcntl
import os
import signal
import subprocess

import numpy as np
import pytest
from click.testing import CliRunner
from conftest import ROOT
from test_bad_input import _skin_and_landmarks, _write_user_subject

import brace_cli.cli.init_brace as init_brace_command
from brace_cli import errors
from brace_cli.cli import main
from brace_cli.cli.testing import BRACE, run_cli

S1 = ROOT / "subjects/S1.yaml"


def assert_one_line_failure(r, code, needle, out):
    assert r.returncode == code, (r.returncode, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert lines and lines[-1].startswith("error: ") and needle in lines[-1], r.stderr
    assert "Traceback" not in r.stderr
    assert not out.exists() and not out.with_name(out.name + ".tmp").exists()


def test_the_codes_are_distinct():
    """One code per kind, as docs/design.md section 2 promises: input 2, config 3, stage file 4,
    convergence 5, meshing 6, output 7; design errors are input errors."""
    codes = {cls.__name__: cls.exit_code for cls in (errors.InputError, errors.ConfigError, errors.StageFileError,
                                                     errors.ConvergenceError, errors.MeshingError, errors.OutputError)}
    assert codes == {"InputError": 2, "ConfigError": 3, "StageFileError": 4, "ConvergenceError": 5,
                     "MeshingError": 6, "OutputError": 7}
    assert errors.DesignError.exit_code == 2


CHEAP = {  # code: (arguments with {out} and {tmp}, needle); each fails before any numerics
    2: (["mesh", "{tmp}/none.yaml", "-o", "{out}"], "cannot read file"),
    3: (["mesh", str(S1), "-o", "{out}", "--set", "mesh.nonsense=1"], "mesh.nonsense: unknown key"),
    4: (["simulate", "{tmp}/none.h5", "-o", "{out}"], "file does not exist"),
    7: (["mesh", str(S1), "-o", "{tmp}/file/mesh.h5"], "is not a directory"),
}


@pytest.mark.parametrize("code", sorted(CHEAP))
def test_input_config_stage_file_and_output_codes(tmp_path, code):
    (tmp_path / "file").write_text("a file, not a directory")
    args, needle = CHEAP[code]
    out = tmp_path / "out.h5"
    r = run_cli(*[a.format(out=out, tmp=tmp_path) for a in args], cwd=ROOT)
    assert_one_line_failure(r, code, needle, out if code != 7 else tmp_path / "file" / "mesh.h5")


def test_5_newton_that_cannot_converge(coarse_pipeline_cli, tmp_path):
    out = tmp_path / "sim.h5"
    r = run_cli("simulate", coarse_pipeline_cli / "brace.h5", "-o", out, "--set", "solver.max_iterations=1", cwd=ROOT)
    assert_one_line_failure(r, 5, "Newton did not converge in 1 iterations", out)


def test_6_tetgen_on_a_self_intersecting_skin(coarse_s1, tmp_path):
    """A closed, manifold user skin with one vertex pulled through the back: its triangles cross
    the back wall. TetGen's detector refuses it (without it TetGen's meshing aborts the process)."""
    V, F, names, t, sup, inf = _skin_and_landmarks(coarse_s1, tmp_path)
    V = V.copy()
    k = np.argmax(V[:, 2] - 10 * np.abs(V[:, 1] - np.median(V[:, 1])))  # front, mid-height
    V[k, 2] = V[:, 2].min() - 0.03
    subj = _write_user_subject(tmp_path, V, F, names, t, sup, inf)
    out = tmp_path / "mesh.h5"
    r = run_cli("mesh", subj, "-o", out, "--set", "mesh.max_volume_m3=3e-5", cwd=tmp_path)
    assert_one_line_failure(r, 6, "the skin surface intersects itself", out)
    assert not list(tmp_path.glob("tetgen*"))  # nothing left in the working directory


def test_70_internal_error(coarse_s1, tmp_path, monkeypatch):
    """A bug (any exception that is not a BraceError) is one line naming it, code 70, no output;
    -v adds the traceback. The bug is planted for this run only: the stage function the command
    calls replaced by one that fails."""
    def broken(*args, **kwargs):
        raise ZeroDivisionError("planted by the test")

    monkeypatch.setattr(init_brace_command, "init_brace", broken)
    out = tmp_path / "brace.h5"
    for verbose in ([], ["-v"]):
        r = CliRunner().invoke(main, [*verbose, "init-brace", str(coarse_s1 / "mesh.h5"), "-o", str(out)])
        assert r.exit_code == 70, r.output
        last = r.stderr.strip().splitlines()[-1]
        assert last == "internal error: ZeroDivisionError: planted by the test (rerun with -v for the traceback)"
        assert ("Traceback" in r.stderr) == bool(verbose)
        assert not out.exists()


def test_130_interrupted(coarse_s1, tmp_path):
    """SIGINT (Ctrl-C) in the middle of an optimisation's first Newton solve: code 130, one line,
    no output file.

    The child gets SIGINT's default disposition: a suite started in the background by a shell
    without job control (`make test &`) inherits SIGINT ignored, and Python then installs no
    KeyboardInterrupt handler (the run would finish with exit 0, as a background job should)."""
    out = tmp_path / "opt.h5"
    # a one-page pipe: the child blocks once it is 4 KB of log ahead of this reader, so on a loaded
    # machine it cannot finish the optimisation before the signal arrives
    r, w = os.pipe()
    fcntl.fcntl(w, fcntl.F_SETPIPE_SZ, 4096)
    p = subprocess.Popen(BRACE + ["-v", "optimize", str(coarse_s1 / "sim.h5"), "-o", str(out)], cwd=ROOT,
                         stdout=subprocess.DEVNULL, stderr=w,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    os.close(w)
    p.stderr = os.fdopen(r, "r")
    seen = []
    try:
        for line in p.stderr:
            seen.append(line)
            if line.startswith("newton equilibrium it  1 "):
                os.kill(p.pid, signal.SIGINT)
                break
        else:
            pytest.fail("no Newton iteration seen:\n" + "".join(seen[-20:]))
        rest = p.stderr.read()
        code = p.wait(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
        p.stderr.close()
    assert code == 130, (code, rest[-2000:])
    assert rest.strip().splitlines()[-1] == "error: interrupted"
    assert "KeyboardInterrupt" in rest  # -v: the traceback shows what was caught
    assert not out.exists() and not out.with_name(out.name + ".tmp").exists()
