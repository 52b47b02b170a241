# Clinical validation scene (brace_cli/validation/pads.py, benchmarks/pad_validation.py): the full
# trunk without a brace, pads pressed on the skin at the apex (convex side) and at the end vertebrae
# (concave side), the apex force swept over pads.sweep_force_N; reports Cobb reduction and N per degree.
base: default.yaml
scene:
  components: [vertebrae, ribs, sternum, pelvis, tissue]
