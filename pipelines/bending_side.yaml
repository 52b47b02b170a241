# The side-bending test scene of `brace calibrate` (docs/personalisation.md) as a pipeline, to look
# at it with `brace simulate MESH.h5 -o bend.h5 --pipeline pipelines/bending_side.yaml`: the trunk
# without the brace, the pelvis fixed, a pure lateral moment of calibration.side_bending.lateral_moment_Nm
# on T1 toward the convex side. +M_z bends the top toward -x (the patient's right): this file is for
# right-convex curves (S1-S4); use -7.5 for a left-convex one (S5). `brace calibrate` signs the
# moment itself from the measured curve and needs no pipeline.
base: default.yaml
scene:
  components: [vertebrae, ribs, sternum, pelvis, tissue]
  loads:
    - bone: T1
      moment_Nm: [0.0, 0.0, 7.5]
