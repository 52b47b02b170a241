"""Options and argument parsing shared by the subcommands, and the failure records of
--record-failure (`brace --help` loads the command table only, not this module)."""
import logging
import os
import tempfile
from pathlib import Path

import click

from brace_cli.errors import ConfigError, ConvergenceError, InputError, OutputError
from brace_cli.io import failure

pipeline_option = click.option(
    "--pipeline", "pipeline", type=click.Path(dir_okay=False), default=None,
    help="Scene/solver configuration YAML (default: pipelines/default.yaml).")
set_option = click.option(
    "--set", "overrides", multiple=True, metavar="KEY.PATH=VALUE",
    help="Override one configuration value (repeatable).")
output_option = click.option(
    "-o", "--output", "output", required=True, type=click.Path(dir_okay=False),
    help="Output HDF5 stage file.")


def stage_options(f):
    return pipeline_option(set_option(f))


def check_output(output, *inputs):
    """Fail early (before any computation) if OUTPUT cannot be written: an existing directory,
    a path under a file, an unwritable directory, or one of the inputs."""
    out = Path(output)
    if out.is_dir():
        raise OutputError(f"{out}: -o: expected a file path, got a directory")
    for inp in inputs:
        if inp is not None and Path(inp).exists() and out.exists() and out.resolve() == Path(inp).resolve():
            raise OutputError(f"{out}: -o: expected a new file, got the input file (it would be replaced)")
    parent = out.absolute().parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise OutputError(f"{out}: -o: cannot write output: {parent} is not a directory")
    if not (os.access(parent, os.W_OK | os.X_OK) and _can_create_in(parent)):
        raise OutputError(f"{out}: -o: cannot write output: directory {parent} is not writable")


def _can_create_in(directory):
    """Whether a file can be created in `directory` (permission bits do not tell for root, an
    immutable directory or a read-only mount): by creating and removing one."""
    try:
        fd, name = tempfile.mkstemp(dir=directory, prefix=".brace-write-test-")
    except OSError:
        return False
    os.close(fd)
    os.unlink(name)
    return True


def parse_design(text):
    """`--design s1,..,sK,e1,..,eK` -> the list of its comma-separated items (checked by the
    library: brace.file.as_design)."""
    return text.split(",")


def parse_load(text):
    """`--load BONE:fx,fy,fz:mx,my,mz` -> {bone, force_N, moment_Nm} (N, N*m)."""
    parts = text.split(":")
    try:
        force = [float(v) for v in parts[1].split(",")] if len(parts) > 1 and parts[1] else [0.0] * 3
        moment = [float(v) for v in parts[2].split(",")] if len(parts) > 2 and parts[2] else [0.0] * 3
    except ValueError:
        force = moment = None
    if force is None or len(force) != 3 or len(moment) != 3:
        raise InputError("--load", text, "expected BONE:fx,fy,fz:mx,my,mz")
    return {"bone": parts[0], "force_N": force, "moment_Nm": moment}


def parse_floats(text, option):
    """`1e-1,1e-2` -> [0.1, 0.01]; a ConfigError naming the option otherwise."""
    try:
        return [float(s) for s in text.split(",")]
    except ValueError:
        raise ConfigError(option, "", f"expected comma-separated numbers, got {text!r}") from None


record_failure_option = click.option(
    "--record-failure", "record_failure", is_flag=True,
    help="If no equilibrium is found (exit code 5), write OUTPUT.failed (the reason, for `brace report`) "
         "instead and exit 0; likewise when the input is missing and INPUT.failed exists. For cohort runs.")


def recorded(stage, input_file, output, enabled, run):
    """run(); with `enabled` (--record-failure) a ConvergenceError, or an input that is missing
    because its own stage failed (INPUT.failed), becomes the failure record OUTPUT.failed
    (io/failure.py) and a warning instead of an error; a success removes a stale one."""
    if not enabled:
        return run()
    upstream = failure.record_path(input_file)
    if not Path(input_file).exists() and upstream.exists():
        rec = failure.read_failure(upstream)
        rec.update(stage=stage, input=str(input_file), error=f"{rec['stage']} failed: {rec['error']}")
        return _recorded(output, rec)
    try:
        out = run()
    except ConvergenceError as exc:
        rec = dict(failure.stage_summary(input_file), stage=stage, input=str(input_file), error=str(exc),
                   exit_code=exc.exit_code)
        return _recorded(output, rec)
    failure.clear_failure(output)
    return out


def _recorded(output, rec):
    Path(output).unlink(missing_ok=True)  # a stale result of an earlier run must not be reported
    path = failure.write_failure(output, rec)
    logging.getLogger("brace").warning("%s: %s (recorded in %s)", rec["stage"], rec["error"], path)
    return None
