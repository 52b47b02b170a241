"""`brace optimize sim.h5 -o opt.h5 --gradient adjoint|fd`: the brace design by L-BFGS-B."""
import click

from brace_cli.cli.options import check_output, output_option, record_failure_option, recorded, stage_options
from brace_cli.stages.simulate import optimize


@click.command("optimize")
@click.argument("input_file", type=click.Path(dir_okay=False))
@output_option
@click.option("--gradient", "method", type=click.Choice(["adjoint", "fd"]), default="adjoint", show_default=True)
@record_failure_option
@stage_options
def command(input_file, output, method, record_failure, pipeline, overrides):
    """Optimise the brace design p from the initial design, writing the history and optimum."""
    check_output(output, input_file)
    recorded("optimize", input_file, output, record_failure,
             lambda: optimize(input_file, gradient=method, pipeline=pipeline, overrides=overrides).save(output))
