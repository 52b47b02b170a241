# Flexibility scene (docs/design.md 4.2): spine and fixed pelvis, no tissue, no brace; a pure moment
# on a chosen vertebra. `brace mesh` builds no tetrahedral mesh for it. Add `ribs` and
# `sternum` to the components to see the rib cage stiffen the thoracic spine.
base: default.yaml
scene:
  components: [vertebrae, pelvis]
  loads:
    - bone: T1
      moment_Nm: [0.0, 0.0, 7.5]    # about the anterior (z) axis: lateral bending
anatomy:
  joints:
    scale_with_age: false           # in-vitro specimens are adult: compare at the adult stiffnesses
