"""Options and helpers shared by the stage subcommands."""
from pathlib import Path

import click

from ..config import load_pipeline, dump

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


def resolve_config(pipeline, overrides, stored_yaml=None):
    """The configuration of a run: the stored one of the input file (if any) is the base for
    stages after `mesh` unless --pipeline is given, so a chain of stages stays consistent."""
    import yaml
    from ..config import merge_checked, parse_set, read_yaml, DEFAULT_PIPELINE
    if pipeline is None and stored_yaml:
        cfg = merge_checked(read_yaml(DEFAULT_PIPELINE), yaml.safe_load(stored_yaml), "stored config")
        return merge_checked(cfg, parse_set(overrides), "--set")
    return load_pipeline(pipeline, overrides)


def config_text(cfg):
    return dump(cfg)


def out_path(output):
    return Path(output)
