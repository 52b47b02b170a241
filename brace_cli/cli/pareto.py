"""`brace pareto SIM.h5 -o PARETO.h5 [--points N] [--force-max-N F] [--cobb-max-deg C]`: the
Cobb–force front of a subject's brace design."""
import click

from brace_cli.cli.options import check_output, output_option, stage_options
from brace_cli.stages.pareto import pareto


@click.command("pareto")
@click.argument("input_file", type=click.Path(dir_okay=False))
@output_option
@click.option("--points", type=int, default=None, help="Points of the λ front (default: pareto.points).")
@click.option("--force-max-N", "force_max_n", type=float, default=None,
              help="Also the least Cobb angle with total force ≤ F (N).")
@click.option("--cobb-max-deg", type=float, default=None, help="Also the least force with Cobb angle ≤ C (deg).")
@stage_options
def command(input_file, output, points, force_max_n, cobb_max_deg, pipeline, overrides):
    """The front of in-brace Cobb angle against total force, by continuation in λ."""
    check_output(output, input_file)
    pareto(input_file, points, force_max_n, cobb_max_deg, pipeline=pipeline, overrides=overrides).save(output)
