"""Volumetric locking of the linear tetrahedra in the near-incompressible regions (docs/calibration.md).

    .venv/bin/python benchmarks/locking_study.py [--subject subjects/S1.yaml] [--force 40] [--out FILE.md]

The clinical pad scene (brace_cli/validation/pads.py, pipelines/validation_pads.yaml) at one pad
force, on four meshes of the same anatomy (TetGen volume bound 1e-5, 3e-6 (default), 1e-6, 4e-7
m^3; the skin and bone nodes, hence the pad loads, are the same on every mesh), with the
near-incompressible regions (every region but the thoracic cavity) at Poisson's ratio 0.30 (no
volumetric locking: the discretisation error alone), 0.45 (the default) and 0.49. Reported: the
work of the pad forces W = sum f.u (the compliance times F^2), the Cobb reduction and the Newton
iterations. Locking shows as a compliance that is much lower on coarse meshes and keeps rising
with refinement, more so at the higher Poisson's ratio. About 2 min on an idle machine.
"""
import argparse
import time
from pathlib import Path

from brace_cli.anatomy.build import build_trunk
from brace_cli.anatomy.subject import load_subject
from brace_cli.anatomy.trunk import with_tissue_material
from brace_cli.io.config import load_pipeline
from brace_cli.validation.pads import pad_sweep

ROOT = Path(__file__).resolve().parent.parent
MESHES = [("coarser", 1e-5), ("default", 3e-6), ("refined", 1e-6), ("fine", 4e-7)]
INCOMPRESSIBLE = ("poisson", "outer_layer.poisson", "abdominal_cavity.poisson")


def case(subject, volume, nu, force):
    over = {"mesh.max_volume_m3": volume} | {f"tissue.{k}": nu for k in INCOMPRESSIBLE}
    cfg = load_pipeline(ROOT / "pipelines" / "validation_pads.yaml", over)
    t0 = time.perf_counter()
    trunk, _ = build_trunk(*subject, cfg)
    trunk = with_tissue_material(trunk, cfg["tissue"])
    r = pad_sweep(trunk, cfg, [force])[0]
    return len(trunk.tets), r, time.perf_counter() - t0


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--subject", default=str(ROOT / "subjects" / "S1.yaml"))
    ap.add_argument("--force", type=float, default=40.0)
    ap.add_argument("--out", default=None, help="also write the Markdown table here")
    args = ap.parse_args()
    subject = load_subject(args.subject)
    lines = [f"Pad scene, {Path(args.subject).stem}, apex pad force {args.force:g} N "
             f"(`benchmarks/locking_study.py`)\n",
             "| mesh | tets | ν | pad work W [mJ] | W / W(fine) | Cobb reduction [deg] | Newton its | time [s] |",
             "|---|---|---|---|---|---|---|---|"]
    for nu in (0.30, 0.45, 0.49):
        rows = [(name, *case(subject, v, nu, args.force)) for name, v in MESHES]
        w_fine = rows[-1][2]["work_J"]
        for name, nt, r, wall in rows:
            lines.append(f"| {name} | {nt} | {nu:.2f} | {1e3 * r['work_J']:.2f} | {r['work_J'] / w_fine:.3f} | "
                         f"{-r['delta_cobb_deg']:.2f} | {r['iterations']} | {wall:.0f} |")
            print(lines[-1], flush=True)
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        Path(args.out).write_text(text)


if __name__ == "__main__":
    main()
