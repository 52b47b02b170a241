"""`brace simulate IN.h5 -o sim.h5 [--design ...]`: static equilibrium of the scene."""
import click

from brace_cli.cli.options import (
    check_output,
    output_option,
    parse_design,
    parse_load,
    record_failure_option,
    recorded,
    stage_options,
)
from brace_cli.stages.simulate import simulate


@click.command("simulate")
@click.argument("input_file", type=click.Path(dir_okay=False))
@output_option
@click.option("--design", default=None, metavar="S1,..,SK,E1,..,EK", help="Brace design p (e in metres).")
@click.option("--gradient", "with_gradient", is_flag=True, help="Also write dL/dp (adjoint) to /state/gradient.")
@click.option("--load", "loads", multiple=True, metavar="BONE:fx,fy,fz:mx,my,mz",
              help="Applied force (N) and moment (N*m) on a bone (repeatable).")
@record_failure_option
@stage_options
def command(input_file, output, design, with_gradient, loads, record_failure, pipeline, overrides):
    """Static equilibrium: bones, tissue and (if present) the brace at design p."""
    check_output(output, input_file)
    design = parse_design(design) if design is not None else None
    loads = [parse_load(s) for s in loads]
    recorded("simulate", input_file, output, record_failure,
             lambda: simulate(input_file, design=design, gradient=with_gradient, extra_loads=loads,
                              pipeline=pipeline, overrides=overrides).save(output))
