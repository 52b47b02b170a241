"""The richer design against the paper's (docs/objective.md, "Richer pads"): per subject, the
adjoint optimisation of the paper's six parameters (K = 3, axes [x]) and of the richer design
(K = 6, axes [x, z]: 24 parameters), both from the same mesh and the default pipeline otherwise.
Reports L, Cobb, force, kyphosis (and its change from rest against the kyphosis band), steps and
time of each.

    python benchmarks/richer_design.py --work work --out results/richer_design.json
"""
import argparse
import json
import sys
import time
from pathlib import Path

import brace_cli as bc
from brace_cli.io.config import pipeline_defaults

RICH = {"design.n_heights": 6, "design.axes": ["x", "z"]}
KEYS = ("objective", "cobb_deg", "total_force_N", "kyphosis_deg", "kyphosis_rest_deg", "lordosis_deg",
        "peak_pressure_kPa")


def run(brace):
    t0 = time.perf_counter()
    opt = bc.optimize(brace)
    out = {k: opt.metrics[k] for k in KEYS}
    out.update(steps=int(opt.optimization["attrs"]["steps"]), seconds=time.perf_counter() - t0,
               parameters=int(len(opt.optimization["design"])), reason=str(opt.optimization["attrs"]["reason"]))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", default="work")
    ap.add_argument("--out", default="results/richer_design.json")
    ap.add_argument("--subjects", default="S1,S2,S3,S4,S5")
    a = ap.parse_args(argv)
    band = pipeline_defaults()["objective"]["terms"]["kyphosis"]
    res = {}
    for sid in a.subjects.split(","):
        d = Path(a.work) / sid
        paper = run(d / "brace.h5")
        rich = run(bc.init_brace(d / "mesh.h5", overrides=RICH))
        r = {"paper": paper, "rich": rich, "lower_L": rich["objective"] < paper["objective"],
             "no_more_force": rich["total_force_N"] <= paper["total_force_N"],
             "kyphosis_change_deg": rich["kyphosis_deg"] - rich["kyphosis_rest_deg"],
             "kyphosis_in_band": abs(rich["kyphosis_deg"] - rich["kyphosis_rest_deg"]) <= band["band_deg"]}
        res[sid] = r
        print(f"{sid}: paper L {paper['objective']:.4f} Cobb {paper['cobb_deg']:.2f} F {paper['total_force_N']:.1f} N "
              f"({paper['steps']} steps, {paper['seconds']:.0f} s) | [x, z] K=6 L {rich['objective']:.4f} Cobb "
              f"{rich['cobb_deg']:.2f} F {rich['total_force_N']:.1f} N ({rich['steps']} steps, {rich['seconds']:.0f} s)"
              f" | kyphosis {r['kyphosis_change_deg']:+.2f} deg", flush=True)
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
