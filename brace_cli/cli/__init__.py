"""The `brace` console script: a click group, one module per subcommand in cli/.

Each subcommand parses its arguments, calls one library function (the Python API,
`brace_cli.stages`) and writes its outputs; -v/-q map to logging on stderr; data goes only to
files. Errors are one line on stderr with a distinct exit code per kind (errors.py); -v adds
the traceback.
"""
import importlib
import logging
import sys
import traceback

import click

from brace_cli import __version__
from brace_cli.errors import BraceError, DesignError, InputError

log = logging.getLogger("brace")


class BraceGroup(click.Group):
    """Runs subcommands under one error handler."""

    def invoke(self, ctx):
        try:
            try:
                return super().invoke(ctx)
            except DesignError as exc:  # the library's `design` is the CLI's --design
                raise InputError("--design", exc.field, exc.expected) from exc
        except BraceError as exc:
            _fail(ctx, f"error: {exc}", exc.exit_code)
        except click.UsageError as exc:  # one line too (click's default prints the usage block)
            cmd = exc.ctx.command_path if exc.ctx is not None else ctx.command_path
            _fail(ctx, f"error: {cmd}: {exc.format_message()} (see {cmd} --help)", exc.exit_code)
        except (click.exceptions.Exit, click.ClickException, click.Abort):
            raise
        except KeyboardInterrupt:
            _fail(ctx, "error: interrupted", 130)
        except Exception as exc:  # a bug: still one line unless -v
            _fail(ctx, f"internal error: {type(exc).__name__}: {exc} (rerun with -v for the traceback)", 70)

    def list_commands(self, ctx):
        return list(self.commands)  # keep pipeline order in --help


def _fail(ctx, message, code):
    verbose = (ctx.obj or {}).get("verbosity", 0) > 0
    if verbose:
        traceback.print_exc()
    click.echo(message.splitlines()[0] if message else "error", err=True)
    sys.exit(code)


@click.group(cls=BraceGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="brace")
@click.option("-v", "--verbose", count=True, help="More log output on stderr (-vv for debug).")
@click.option("-q", "--quiet", count=True, help="Less log output (errors only).")
@click.pass_context
def main(ctx, verbose, quiet):
    """Design personalized scoliosis braces by differentiable biomechanics.

    Stages: mesh -> init-brace -> simulate -> optimize -> report. Each reads the previous
    stage's HDF5 file and writes its own.
    """
    level = verbose - quiet
    levels = {-2: logging.ERROR, -1: logging.WARNING, 0: logging.INFO, 1: logging.DEBUG}
    logging.basicConfig(level=levels[max(-2, min(1, level))], format="%(message)s",
                        stream=sys.stderr, force=True)
    ctx.obj = {"verbosity": level}


# name -> (module, one-line help). Commands are imported only when invoked, so that `brace
# --help` does not import the numerical stack (numpy, scipy, h5py: ~0.5 s); a test checks that
# each line here is the first line of its command's docstring.
COMMANDS = {
    "mesh": ("mesh", "Anatomy (synthetic, or fitted to the subject's `geometry:` files) and tissue tet mesh."),
    "calibrate": ("calibrate", "Fit stiffness scales to the subject's flexibility radiograph."),
    "init-brace": ("init_brace", "Reference brace surface, straps, hinge and design space from a mesh stage file."),
    "simulate": ("simulate", "Static equilibrium: bones, tissue and (if present) the brace at design p."),
    "optimize": ("optimize", "Optimise the brace design p from the initial design, writing the history and optimum."),
    "uq": ("uq", "Sensitivity and uncertainty of an optimised design: Latin hypercube samples of the scales."),
    "pareto": ("pareto", "The front of in-brace Cobb angle against total force, by continuation in λ."),
    "gradcheck": ("gradcheck", "Compare dL/dp (adjoint) with central differences; exit 1 above --tolerance."),
    "report": ("report", "Cohort tables (subjects, cobb, timing) and per-subject figures from optimisation files."),
    "export": ("export", "Export a stage file: trunk to VTU, brace to a watertight STL, brace pressure to VTU."),
    "inspect": ("inspect", "Summarise a stage file: subject, stage, counts, mesh quality, metrics, provenance."),
    "sweep": ("sweep", "Mesh level x Newton tolerance x gradient: time against error, on one subject."),
    "export-subject": ("export_subject", "Write a subject as user data: skin STL + landmark CSV + subject YAML."),
}


class LazyGroup(BraceGroup):
    """Loads a subcommand's module only when the subcommand runs."""

    def list_commands(self, ctx):
        return list(COMMANDS)  # pipeline order in --help

    def get_command(self, ctx, name):
        if name not in COMMANDS:
            return None
        module = importlib.import_module(f"brace_cli.cli.{COMMANDS[name][0]}")
        return module.command

    def format_commands(self, ctx, formatter):
        rows = [(name, COMMANDS[name][1] or self.get_command(ctx, name).get_short_help_str(80))
                for name in COMMANDS]
        with formatter.section("Commands"):
            formatter.write_dl(rows)


main.__class__ = LazyGroup
