"""In-vitro flexibility table (docs/design.md 4.2, 8) and whole-spine lateral stiffness.

    .venv/bin/python benchmarks/flexibility_table.py [--subject subjects/S1.yaml] [--out docs/validation_flexibility.md]

Spine-only scenes (no tissue mesh, adult joint stiffnesses: pipelines/flexibility.yaml): about
20 s on one core. Prints Markdown and writes it to docs/validation_flexibility.md. Two joint
configurations are reported: the defaults of pipelines/default.yaml and, for comparison,
brace_cli.validation.flexibility.ISOTROPIC_JOINTS (the costovertebral joint without its
rib-neck anisotropy).
"""
import argparse
import copy
import time
from pathlib import Path

from brace_cli.anatomy.subject import load_subject
from brace_cli.io.config import load_pipeline
from brace_cli.validation import flexibility as fx

ROOT = Path(__file__).resolve().parent.parent
AXES = [("lateral_bending", "LB"), ("flexion_extension", "FE"), ("axial_rotation", "AR")]
# ROM with / without the rib cage of whole T1-T12 specimens: Liebsch et al. 2017 (±2 N·m, without
# the anterior rib cage: +52.2 % FE, +42.0 % LB, +94.4 % AR), Mannen et al. 2018 (±5 N·m, +63.0 %,
# +63.5 %, +58.8 %)
RIB_CAGE_RATIO = {"lateral_bending": (1 / 1.420, 1 / 1.635), "flexion_extension": (1 / 1.522, 1 / 1.630),
                  "axial_rotation": (1 / 1.944, 1 / 1.588)}
SEGS = [f"{u}-{l}" for u, l in fx.THORACIC_SEGMENTS]


def target(ax, seg):
    g = "T1-T7" if seg in fx.GROUPS["T1-T7"] or seg == "T1-T7" else "T7-T12"
    lo, hi = fx.IN_VITRO[(ax, g)]
    return f"{lo:g}–{hi:g}"


def run(subject, joints):
    cfg = load_pipeline(ROOT / "pipelines" / "flexibility.yaml")
    if joints:
        cfg["anatomy"]["joints"].update(copy.deepcopy(joints))
    res = fx.flexibility_study(*subject, cfg, segment_scenes=("spine",))
    lat = {}
    for sc in fx.SCENES:
        trunk = fx.build_scene(*subject, cfg, sc)
        r = fx.lateral_stiffness(trunk, fx.three_point_loads(force_N=50.0))
        one = fx.lateral_stiffness(trunk, [{"bone": "T8", "force_N": [50.0, 0.0, 0.0]}])
        rib = fx.lateral_stiffness(trunk, fx.rib_push_loads(force_N=50.0), move_origin={"rib8_R": "lateral"}) \
            if "rib8_R" in trunk.bone_names else None
        lat[sc] = (r, one, rib)
    return res, lat


def tables(res, lat):
    out = []
    for ax, short in AXES:
        out.append(f"\n**{short}** ({ax.replace('_', ' ')}), full ROM ±7.5 N·m [deg]\n")
        out.append("| segment | in vitro | spine, single segment | spine, T1–L1 specimen | + ribs (costovertebral) "
                   "| + rib cage (sternum) | rib cage / spine |")
        out.append("|---|---|---|---|---|---|---|")
        seg = res.segment["spine"][ax]
        sp = {k: res.specimen[k][ax] for k in fx.SCENES}
        rows = [(s, seg[s], sp["spine"][s], sp["costovertebral"][s], sp["ribcage"][s]) for s in SEGS]
        for g in fx.GROUPS:
            rows.append((f"**{g} mean**", fx.group_rom(seg)[g], fx.group_rom(sp["spine"])[g],
                         fx.group_rom(sp["costovertebral"])[g], fx.group_rom(sp["ribcage"])[g]))
        for name, a, b, c, d in rows:
            tname = name.strip("*").replace(" mean", "")
            out.append(f"| {name} | {target(ax, tname)} | {a:.2f} | {b:.2f} | {c:.2f} | {d:.2f} | {d / b:.2f} |")
        t = {k: sp[k]["thoracic"] for k in fx.SCENES}
        lo, hi = sorted(RIB_CAGE_RATIO[ax])
        out.append(f"| **T1 against T12** | ratio {lo:.2f}–{hi:.2f} | – | {t['spine']:.2f} | "
                   f"{t['costovertebral']:.2f} | {t['ribcage']:.2f} | {t['ribcage'] / t['spine']:.3f} |")
    out.append("\nIn vitro: Wilke et al. 2017 (segments with costovertebral joints and rib stumps: the spine "
               "columns). Rib cage / spine, target 0.6–0.75 in every plane for the T1–T7 and T7–T12 means, and "
               "T1 against T12 (the whole thoracic spine; the specimen's rotation of T1 relative to T12 about the "
               "loaded world axis) between Liebsch et al. 2017 (±2 N·m, intact vs. without the anterior rib cage: "
               "0.70 LB, 0.66 FE, 0.51 AR) and Mannen et al. 2018 (±5 N·m, 400 N follower load: 0.61, 0.61, "
               "0.63).\n")
    out.append("**Lateral loads, pelvis fixed, everything else free** (S1, rest Cobb 28.9° T5–T12)\n")
    out.append("| scene | 3-point 50 N (T8 +x, T4 and L1 −25 N): Cobb [deg] | ΔCobb | T8 Δx [mm] "
               "| single 50 N at T8: T8 Δx [mm] | joint energy share (3-point) "
               "| rib push (50 N on the lateral point of rib 8 R, T4 and L1 −25 N): ΔCobb |")
    out.append("|---|---|---|---|---|---|---|")
    for sc, (r, one, rib) in lat.items():
        E = {k: v["translation_J"] + v["rotation_J"] for k, v in r["joint_energy"].items()}
        tot = sum(E.values())
        share = ", ".join(f"{k} {100 * v / tot:.0f}%" for k, v in E.items())
        push = "–" if rib is None else f"{rib['cobb_change_deg']:+.2f}"
        out.append(f"| {sc} | {r['cobb'][0]:.2f} ({r['cobb'][1]}–{r['cobb'][2]}) | {r['cobb_change_deg']:+.2f} | "
                   f"{1000 * r['displacement_m']['T8'][0]:.1f} | {1000 * one['displacement_m']['T8'][0]:.1f} | "
                   f"{share} | {push} |")
    return "\n".join(out)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--subject", default=str(ROOT / "subjects" / "S1.yaml"))
    ap.add_argument("--out", default=str(ROOT / "docs" / "validation_flexibility.md"))
    args = ap.parse_args()
    subject = load_subject(args.subject)
    t0 = time.perf_counter()
    parts = ["# Flexibility validation (generated by `benchmarks/flexibility_table.py`)\n",
             f"Subject `{Path(args.subject).name}`. Single segment: the lower vertebra and every other bone "
             "fixed, only the two vertebrae's joints kept, the upper vertebra (and its rib pair) free, a pure "
             "moment about the segment's anatomical axis. Specimen: T1–L1, L1 and below fixed, everything "
             "above free (ribs, sternum), a pure moment about the world axis on T1; each segment's rotation "
             "about its own anatomical axis. Full ROM = θ(+M) − θ(−M).\n"]
    for title, joints in (("Defaults (`pipelines/default.yaml`, adult: `pipelines/flexibility.yaml`)", None),
                          ("Isotropic costovertebral joints (`brace_cli.validation.flexibility.ISOTROPIC_JOINTS`)",
                           fx.ISOTROPIC_JOINTS)):
        res, lat = run(subject, joints)
        parts.append(f"\n## {title}\n")
        if joints:
            rows = "".join(f"    {k}: {v}\n" for k, v in joints.items())
            parts.append("```yaml\nanatomy:\n  joints:\n" + rows + "```\n")
        parts.append(tables(res, lat))
    parts.append(f"\n_{time.perf_counter() - t0:.1f} s._\n")
    text = "\n".join(parts)
    print(text)
    Path(args.out).write_text(text)


if __name__ == "__main__":
    main()
