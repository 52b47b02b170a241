# Refined trunk (~25k tetrahedra on S1): the default anatomy with a TetGen volume bound 3x smaller.
base: default.yaml
mesh:
  max_volume_m3: 1.0e-6
