"""Measurements of docs/personalisation.md on one subject (default pipeline): the calibration
gradient against central differences of full equilibria, and recovery of known scales from a
synthetic radiograph. Usage: python benchmarks/personalisation.py MESH.h5"""
import sys
import time

import brace_cli as bc
from brace_cli.design.calibration import FlexibilityScene, flexibility_scene_config
from brace_cli.stages.engine import build_model, with_material
from brace_cli.stages.objects import stage_config

TRUNK = ("tissue", "joints_intervertebral", "joints_costal")


def main(mesh):
    st = bc.load(mesh)
    cfg = stage_config(st, None, {"solver.tolerance_N": 1e-10})
    tr = with_material(st.trunk, cfg)
    for test in ("side_bending", "supine"):
        sc = FlexibilityScene(build_model(tr, None, flexibility_scene_config(cfg, tr, test)))
        theta = dict.fromkeys(TRUNK, 0.6)
        _, g = sc.cobb(theta, TRUNK, gradient=True)
        for k, n in enumerate(TRUNK):
            h = 1e-4 * theta[n]
            up, down = sc.cobb(dict(theta, **{n: theta[n] + h}))[0], sc.cobb(dict(theta, **{n: theta[n] - h}))[0]
            fd = (up - down) / (2 * h)
            rel = abs(g[k] - fd) / abs(fd)
            print(f"gradient {test:12s} {n:22s} adjoint {g[k]: .8f}  central {fd: .8f}  rel {rel:.1e}")
    sc = FlexibilityScene(build_model(tr, None, flexibility_scene_config(cfg, tr, "side_bending")))
    for scales, truth in ((TRUNK, 0.6), (("joints_intervertebral",), 0.6), (TRUNK, 1.8)):
        radiograph = sc.cobb(dict.fromkeys(TRUNK, 1.0) | dict.fromkeys(scales, truth))[0]
        t0 = time.perf_counter()
        cal = bc.calibrate(mesh, test="side_bending", cobb_deg=radiograph,
                           overrides={"calibration.scales": list(scales)})
        a = cal.trunk.calibration["attrs"]
        print(f"recovery {'+'.join(scales):50s} truth {truth:.3f}  radiograph {radiograph:.4f} deg  "
              f"fitted {a['factor']:.6f} (error {abs(a['factor'] / truth - 1):.1e})  {a['evaluations']} solves "
              f"{time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main(sys.argv[1])
