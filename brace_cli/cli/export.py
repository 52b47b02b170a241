"""`brace export FILE.h5 [--vtu trunk.vtu] [--stl brace.stl] [--brace-vtu brace.vtu] [--thickness-mm 4]`."""
import logging
from pathlib import Path

import click

from brace_cli.errors import InputError
from brace_cli.io.failure import record_path
from brace_cli.stages.export import export

log = logging.getLogger("brace.export")


@click.command("export")
@click.argument("input_file", type=click.Path(dir_okay=False))
@click.option("--vtu", "vtu", type=click.Path(dir_okay=False), default=None,
              help="Deformed trunk (tetrahedra + bone sample points) for ParaView.")
@click.option("--stl", "stl", type=click.Path(dir_okay=False), default=None,
              help="Designed brace as a closed solid shell (two components, metres).")
@click.option("--brace-vtu", "brace_vtu", type=click.Path(dir_okay=False), default=None,
              help="Designed brace surface with the contact pressure per vertex (pressure_Pa) for ParaView.")
@click.option("--thickness-mm", "thickness_mm", type=float, default=4.0, show_default=True,
              help="Brace wall thickness, offset outward from the designed surface.")
@click.option("--split", is_flag=True,
              help="Also write each half to its own STL (NAME_left.stl, NAME_right.stl).")
@click.option("--skip-failed", "skip_failed", is_flag=True,
              help="Write nothing and exit 0 if INPUT_FILE is missing and INPUT_FILE.failed exists (cohort runs).")
def command(input_file, vtu, stl, brace_vtu, thickness_mm, split, skip_failed):
    """Export a stage file: trunk to VTU, brace to a watertight STL, brace pressure to VTU."""
    if vtu is None and stl is None and brace_vtu is None:
        raise InputError("brace export", "--vtu/--stl", "expected at least one output (--vtu FILE, --stl FILE "
                         "and/or --brace-vtu FILE)")
    if not thickness_mm > 0:
        raise InputError("brace export", "--thickness-mm", f"expected a positive thickness, got {thickness_mm}")
    if skip_failed and not Path(input_file).exists() and record_path(input_file).exists():
        log.warning("%s: not exported, its stage failed (%s)", input_file, record_path(input_file))
        return
    out = export(input_file, vtu=vtu, stl=stl, thickness_mm=thickness_mm, split=split, brace_vtu=brace_vtu)
    if "vtu" in out:
        v = out["vtu"]
        log.info("wrote %s: %d points, %d tetrahedra (%s)", v["path"], v["points"], v["tetra"],
                 "deformed" if v["deformed"] else "rest: no state in file")
    if "stl" in out:
        s = out["stl"]
        log.info("wrote %s: %d triangles, %d closed shells, %.1f cm^3, %.1f mm thick (from %s)", s["path"],
                 s["triangles"], s["components"], s["volume_m3"] * 1e6, s["thickness_mm"], s["source"])
    if "brace_vtu" in out:
        b = out["brace_vtu"]
        log.info("wrote %s: %d vertices, peak pressure %.1f kPa", b["path"], b["points"], b["peak_pressure_Pa"] / 1e3)
