"""The stiff/flexible table of docs/personalisation.md: per subject (default pipeline) the
uncalibrated chain and side-bending radiographs at the cohort's mean flexibility f = 0.46 and
±1 std (0.39), each calibrated, then init-brace and optimize on the CAL.h5.

    python benchmarks/flexibility_variants.py OUT_DIR S1 S2 S3 S4 S5   (about 20 min)
    VARIANTS=stiff,flexible python benchmarks/flexibility_variants.py OUT_DIR S2   (a subset)

Writes OUT_DIR/flexibility_variants_<subjects>.csv and the stage files. Flexibility values: the
Chulalongkorn cohort (docs/personalisation.md): standing 32.9°, side bending 17.9 ± 12.7°."""
import csv
import os
import sys
import time
from pathlib import Path

import brace_cli as bc

ROOT = Path(__file__).resolve().parent.parent
MEAN, STD = 0.46, 0.39  # 1 - 17.9/32.9 and 12.7/32.9, rounded as in subjects/*.yaml
COLUMNS = ["subject", "variant", "flexibility", "bending_cobb_deg", "factor", "calibrated_cobb_deg",
           "cobb_rest_deg", "inbrace_cobb_deg", "force_N", "design", "optimize_wall_s"]


def variants(d, sid, w):
    mesh = bc.mesh(ROOT / f"subjects/{sid}.yaml").save(d / f"{sid}_mesh.h5")
    rest = mesh.metrics["cobb_rest_deg"]
    chosen = os.environ.get("VARIANTS", "uncalibrated,stiff,mean,flexible").split(",")
    for variant, f in (("uncalibrated", None), ("stiff", MEAN - STD), ("mean", MEAN), ("flexible", MEAN + STD)):
        if variant not in chosen:
            continue
        src, factor, fitted, bend = d / f"{sid}_mesh.h5", 1.0, "", ""
        if f is not None:
            bend = rest * (1 - f)
            cal = bc.calibrate(src, test="side_bending", cobb_deg=bend).save(d / f"{sid}_{variant}_cal.h5")
            a = cal.trunk.calibration["attrs"]
            src, factor, fitted = d / f"{sid}_{variant}_cal.h5", a["factor"], f"{a['calibrated_cobb_deg']:.3f}"
            bend = f"{bend:.2f}"
        t0 = time.perf_counter()
        opt = bc.optimize(bc.init_brace(src)).save(d / f"{sid}_{variant}_opt.h5")
        m = opt.metrics
        w.writerow([sid, variant, "" if f is None else f"{f:.2f}", bend, f"{factor:.4f}", fitted, f"{rest:.2f}",
                    f"{m['cobb_deg']:.2f}", f"{m['total_force_N']:.1f}", " ".join(f"{v:.4f}" for v in opt.design),
                    f"{time.perf_counter() - t0:.1f}"])


def main(out, subjects):
    d = Path(out)
    d.mkdir(parents=True, exist_ok=True)
    with open(d / f"flexibility_variants_{'_'.join(subjects)}.csv", "w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(COLUMNS)
        for sid in subjects:
            variants(d, sid, w)
            f.flush()


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2:])
