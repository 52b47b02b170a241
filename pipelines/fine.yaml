# Fine trunk (~50k tetrahedra on S1): the default anatomy with a TetGen volume bound 7.5x smaller.
base: default.yaml
mesh:
  max_volume_m3: 4.0e-7
