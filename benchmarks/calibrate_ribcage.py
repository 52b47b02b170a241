"""Fit the costal joint stiffnesses to the in-vitro rib-cage ratios (docs/calibration.md).

    .venv/bin/python benchmarks/calibrate_ribcage.py [--subject subjects/S1.yaml] [--max-evaluations 150]

The flexibility scenes of brace_cli/validation/flexibility.py (no tissue): the ratio of the
T1-T7 and T7-T12 mean segmental ROM with the intact rib cage to the spine alone, in lateral
bending, flexion/extension and axial rotation, T1-L1 specimen at +-7.5 N m. Target: every
group ratio inside 0.61-0.74, then near 0.675, the middle of 0.6-0.75 (Liebsch et al. 2017:
0.70 LB, 0.66 FE, 0.51 AR; Mannen et al. 2018: 0.61, 0.61, 0.63), the whole thoracic spine's
ratio (T1 against T12, as both studies measured) between the two studies' in each plane, and
the three-point push on the lateral point of rib 8 (50 N, counter-forces on T4 and L1) must
lower the Cobb angle by at least 1 degree. Fixed from
sources: the costovertebral translation stiffness (J Biomech 163:111923, 2024) and the
intercostal translation stiffness (derived from the muscle layer, docs/calibration.md). Fixed
by choice: the false ribs' costosternal stiffness along x (lateral, below the true ribs').
Free (log-scale, Nelder-Mead, from the values of pipelines/default.yaml): costovertebral
stiffness about the two axes normal to the neck and about the neck (at least the measured
small-load 0.9 N m/rad), intercostal rotation, costosternal translation and rotation of the
true ribs, and of the false ribs in the sagittal plane (y, z) and in rotation. Prints the best
parameters as `--set` overrides and the ratios they give.
Takes about 5 min (about 2 s per evaluation).
"""
import argparse
import copy
import time
from pathlib import Path

import numpy as np
from scipy.optimize import minimize

from brace_cli.anatomy.subject import load_subject
from brace_cli.io.config import load_pipeline
from brace_cli.validation import flexibility as fx

ROOT = Path(__file__).resolve().parent.parent
AXES = ("lateral_bending", "flexion_extension", "axial_rotation")
TARGET = 0.675
LO, HI = 0.61, 0.74  # inside 0.6-0.75 with a margin
# the whole thoracic spine's ratio (T1 against T12), between the two studies' (Liebsch 2017, Mannen 2018)
TOTAL = {"lateral_bending": (1 / 1.635, 1 / 1.420), "flexion_extension": (1 / 1.630, 1 / 1.522),
         "axial_rotation": (1 / 1.944, 1 / 1.588)}
# free parameters: (key of anatomy.joints, how the scalar fills the 3 axes), start value
FREE = [("costovertebral_k_rot_Nm_per_rad", "normal"),
        ("costovertebral_k_rot_Nm_per_rad", 2),
        ("intercostal_k_rot_Nm_per_rad", "all"),
        ("costosternal_true_k_trans_N_per_m", "all"),
        ("costosternal_true_k_rot_Nm_per_rad", "all"),
        ("costosternal_false_k_trans_N_per_m", "sagittal"),
        ("costosternal_false_k_rot_Nm_per_rad", "all")]
NECK_MIN = 0.9  # N m/rad: the measured small-load torsion stiffness, a lower bound


def joints_of(x, base):
    """anatomy.joints overrides for log-parameters x."""
    j = {}
    for (key, fill), v in zip(FREE, np.exp(x)):
        if fill == "normal":  # the two axes normal to the rib neck; the neck axis keeps its value
            j[key] = [float(v), float(v), float(j.get(key, base[key])[2])]
        elif fill == "all":
            j[key] = [float(v)] * 3
        elif fill == "sagittal":  # y and z; x (lateral) keeps its value
            j[key] = [float(j.get(key, base[key])[0]), float(v), float(v)]
        else:                 # one axis
            j.setdefault(key, list(base[key]))[fill] = float(v)
    neck = j["costovertebral_k_rot_Nm_per_rad"]
    neck[2] = max(neck[2], NECK_MIN)
    return j


def rib_push(trunk, force_N=50.0):
    """Cobb change (deg) for a lateral push on the lateral point of rib 8 on the curve's convex
    side, counter-forces on T4 and L1."""
    return fx.lateral_stiffness(trunk, [{"bone": "rib8_R", "force_N": [force_N, 0, 0]},
                                        {"bone": "T4", "force_N": [-force_N / 2, 0, 0]},
                                        {"bone": "L1", "force_N": [-force_N / 2, 0, 0]}],
                                move_origin={"rib8_R": "lateral"})["cobb_change_deg"]


def ratios(subject, cfg):
    """{(axis, group): rib cage / spine} (groups T1-T7, T7-T12 and T1 against T12, `thoracic`)
    and the rib-8 push Cobb change."""
    sp, rc = fx.build_scene(*subject, cfg, "spine"), fx.build_scene(*subject, cfg, "ribcage")
    out = {}
    for ax in AXES:
        r0, r1 = fx.specimen_rom(sp, ax), fx.specimen_rom(rc, ax)
        g0, g1 = fx.group_rom(r0), fx.group_rom(r1)
        out.update({(ax, g): g1[g] / g0[g] for g in g0})
        out[(ax, "thoracic")] = r1["thoracic"] / r0["thoracic"]
    return out, rib_push(rc)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--subject", default=str(ROOT / "subjects" / "S1.yaml"))
    ap.add_argument("--max-evaluations", type=int, default=150)
    args = ap.parse_args()
    subject = load_subject(args.subject)
    base = load_pipeline(ROOT / "pipelines" / "flexibility.yaml")
    t0 = time.perf_counter()

    def cost(x):
        cfg = copy.deepcopy(base)
        cfg["anatomy"]["joints"].update(joints_of(x, base["anatomy"]["joints"]))
        r, push = ratios(subject, cfg)
        j = cfg["anatomy"]["joints"]  # true-rib cartilage laterally at least as stiff as the false ribs'
        soft = max(0.0, np.log(j["costosternal_false_k_trans_N_per_m"][0] / j["costosternal_true_k_trans_N_per_m"][0]))
        groups = [v for (ax, g), v in r.items() if g != "thoracic"]
        c = sum(max(0.0, LO - v, v - HI) ** 2 + 0.01 * (v - TARGET) ** 2 for v in groups) \
            + sum(max(0.0, TOTAL[ax][0] + 0.005 - r[(ax, "thoracic")], r[(ax, "thoracic")] - TOTAL[ax][1] + 0.005)
                  ** 2 for ax in AXES) + 0.1 * max(0.0, push + 1.0) ** 2 + soft ** 2
        print(f"{c:.5f}  " + " ".join(f"{v:.3f}" for v in r.values()) + f"  push {push:+.2f}  x "
              + " ".join(f"{v:.3g}" for v in np.exp(x)), flush=True)
        return c

    j0 = base["anatomy"]["joints"]  # start: the pipeline's values
    x0 = np.log([j0[key][{"normal": 0, "all": 0, "sagittal": 1}.get(fill, fill)] for key, fill in FREE])
    res = minimize(cost, x0, method="Nelder-Mead",
                   options={"maxfev": args.max_evaluations, "xatol": 0.02, "fatol": 1e-5})
    best = joints_of(res.x, base["anatomy"]["joints"])
    cfg = copy.deepcopy(base)
    cfg["anatomy"]["joints"].update(best)
    r, push = ratios(subject, cfg)
    for k, v in best.items():
        print(f"--set anatomy.joints.{k}=[{', '.join(f'{a:.4g}' for a in v)}]")
    for (ax, g), v in r.items():
        print(f"{ax} {g}: {v:.3f}")
    print(f"rib-8 push: {push:+.2f} deg; {res.nfev} evaluations, {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
