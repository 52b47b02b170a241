# Coarse trunk (~1.7k tetrahedra on S1): fewer bone samples and skin rings, loose TetGen quality.
# For quick looks and the low end of `brace sweep`; not for results (docs/accuracy.md).
base: default.yaml
anatomy:
  ribs: {sample_spacing_over_height: 0.06}
  sternum: {sample_spacing_over_height: 0.06}
  skin: {n_around: 12, n_levels: 8}
  samples: {vertebra_ring_points: 3}
mesh:
  max_volume_m3: 1.0e-3
  radius_edge_ratio: 6.0
  min_dihedral_deg: 0.0
