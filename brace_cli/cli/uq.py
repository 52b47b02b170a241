"""`brace uq OPT.h5 -o UQ.h5 --samples N --seed S [--jobs J] [--csv F] [--figure F] [--chunk I/N]`."""
import click

from brace_cli.cli.options import check_output, output_option, stage_options
from brace_cli.errors import InputError
from brace_cli.stages.uq import uq, write_csv


def _chunk(text):
    if text is None:
        return None
    try:
        k, n = (int(v) for v in text.split("/"))
    except ValueError:
        raise InputError("--chunk", "", f"expected I/N (integers), got {text!r}") from None
    return k, n


@click.command("uq")
@click.argument("input_file", type=click.Path(dir_okay=False))
@output_option
@click.option("--samples", type=int, default=200, show_default=True, help="Latin-hypercube samples.")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of the hypercube.")
@click.option("--jobs", type=int, default=1, show_default=True, help="Worker processes.")
@click.option("--chunk", default=None, metavar="I/N", help="Only the I-th of N slices of the samples.")
@click.option("--csv", "csv_path", type=click.Path(dir_okay=False), default=None, help="Also write the samples as CSV.")
@click.option("--figure", type=click.Path(dir_okay=False), default=None,
              help="Also write the figure (PNG): Cobb and force distributions, sensitivity bars.")
@stage_options
def command(input_file, output, samples, seed, jobs, chunk, csv_path, figure, pipeline, overrides):
    """Sensitivity and uncertainty of an optimised design: Latin hypercube samples of the scales."""
    check_output(output, input_file)
    out = uq(input_file, samples=samples, seed=seed, jobs=jobs, chunk=_chunk(chunk), pipeline=pipeline,
             overrides=overrides).save(output)
    if csv_path:
        write_csv(csv_path, out.uq)
    if figure:
        from brace_cli.report.uq_figure import uq_figure  # noqa: PLC0415  (matplotlib: 1.0 s measured, only with --figure)
        uq_figure(figure, out.uq, out.trunk.subject["id"])
