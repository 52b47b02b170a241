"""`brace calibrate MESH.h5 -o CAL.h5 [--test T --cobb DEG]`: per-patient stiffness scales."""
import click

from brace_cli.cli.options import check_output, output_option, stage_options
from brace_cli.stages.calibrate import calibrate


@click.command("calibrate")
@click.argument("input_file", type=click.Path(dir_okay=False))
@output_option
@click.option("--test", default=None, help="Flexibility test (supine|side_bending); default: the subject file's.")
@click.option("--cobb", "cobb_deg", type=float, default=None,
              help="Cobb angle (deg) measured on the test's radiograph; default: the subject file's.")
@stage_options
def command(input_file, output, test, cobb_deg, pipeline, overrides):
    """Fit stiffness scales to the subject's flexibility radiograph."""
    check_output(output, input_file)
    calibrate(input_file, test=test, cobb_deg=cobb_deg, pipeline=pipeline, overrides=overrides).save(output)
