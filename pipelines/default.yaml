# Default scene and solver configuration: the full trunk, pressed by a two-half Boston brace.
# Every key a pipeline may use is here (unknown keys are errors). Units are in the key names;
# sources for every number are in docs/parameters.md.
scene:
  # which model components exist: vertebrae, ribs, sternum, pelvis, tissue, brace
  components: [vertebrae, ribs, sternum, pelvis, tissue, brace]
  # applied loads: list of {bone: NAME, force_N: [fx, fy, fz], moment_Nm: [mx, my, mz]}
  loads: []

# Overrides of brace_cli.anatomy.ANATOMY_DEFAULTS (synthetic skeleton, skin, joint stiffnesses).
anatomy: null

mesh:
  max_volume_m3: 3.0e-6        # TetGen -a: largest tetrahedron volume
  radius_edge_ratio: 1.8       # TetGen -q: worst radius-edge ratio
  min_dihedral_deg: 12.0       # TetGen -q: smallest dihedral angle

tissue:
  model: neohookean-logJ       # psi = mu/2 (I1-3) - mu ln J + lambda/2 (ln J)^2
  young_Pa: 20000.0            # soft tissue, Young's modulus
  poisson: 0.45                # Poisson's ratio

design:
  n_heights: 3                 # K design heights -> 2K parameters (s_k, e_k)
  brace_bottom: L4             # vertebra level of the brace's lower rim (the waist)
  brace_top: T5                # vertebra level of the upper rim (just under the armpits)

# Overrides of brace_cli.brace.BRACE_DEFAULTS (reference surface, straps, regularisation).
brace:
  k_strap_N_per_m: 500.0       # strap stiffness (zero rest length); see docs/brace.md

contact:
  k_contact_N_per_m3: 1.0e+7   # penalty: pressure per metre of penetration
  layer_depth_m: 0.04          # tets with a node within this depth of the skin may be touched

solver:
  tolerance_N: 1.0e-3          # residual max-norm (N, or N*m for rotations); paper: 1 mN
  max_iterations: 60
  line_search_max_halvings: 30
  exact_hessian_below_N: 100.0 # try the exact Hessian below this residual (PSD fallback)

objective:
  # lambda = cobb_fraction^2 * reference_area / reference_force^2 (see docs/objective.md)
  lambda_per_Pa2_m2: null      # null: derive from the rule below
  reference_cobb_fraction: 0.75
  reference_force_N: 250.0
  reference_area_m2: 0.04

optimizer:
  max_iterations: 40           # L-BFGS-B iterations
  max_evaluations: 80
  gtol: 1.0e-5
  ftol: 1.0e-7

gradient:
  fd_eps: 1.0e-4               # finite-difference step in design units (scale, m)
  fd_scheme: forward           # forward|central
