"""The `brace` console script: a click group, one module per subcommand in commands/.

-v/-q map to logging on stderr; data goes only to files. Errors are one line on stderr with
a distinct exit code per kind (errors.py); -v adds the traceback.
"""
import logging
import sys
import traceback

import click

from . import __version__
from .errors import BraceError

log = logging.getLogger("brace")


class BraceGroup(click.Group):
    """Runs subcommands under one error handler."""

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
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


def _register():
    from .commands import mesh, inspect_cmd  # noqa: local imports keep `brace --help` fast
    for module in (mesh, inspect_cmd):
        main.add_command(module.command)
    for name in ("init_brace", "simulate", "optimize", "gradcheck", "report", "export", "sweep",
                 "export_subject"):
        try:
            module = __import__(f"brace_cli.commands.{name}", fromlist=["command"])
        except ModuleNotFoundError as exc:
            if exc.name != f"brace_cli.commands.{name}":
                raise
            continue
        main.add_command(module.command)


_register()


if __name__ == "__main__":
    main(prog_name="brace")  # `python -m brace_cli.cli` names itself like the console script
