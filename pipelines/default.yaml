# Default scene and solver configuration: the full trunk, pressed by a two-half Boston brace.
# Every key a pipeline may use is here (unknown keys are errors). Units are in the key names;
# sources for every number are in docs/parameters.md.
scene:
  # which model components exist: vertebrae, ribs, sternum, pelvis, tissue, brace
  components: [vertebrae, ribs, sternum, pelvis, tissue, brace]
  # applied loads: list of {bone: NAME, force_N: [fx, fy, fz], moment_Nm: [mx, my, mz]}
  loads: []

# Synthetic skeleton, skin and joint stiffnesses (brace_cli/anatomy/, which has no defaults of its own;
# sources: docs/anatomy.md).
anatomy:
  spine: {length_T1_L5_over_height: 0.27, segment_weight_T1: 1.0, segment_weight_L5: 1.75, disc_fraction_of_segment: 0.22,
    body_half_width_T1_over_height: 0.008, body_half_width_L5_over_height: 0.0135, body_depth_over_width: 0.8,
    back_skin_to_body_centre_T1_over_height: 0.025, back_skin_to_body_centre_L5_over_height: 0.036, kyphosis_T4_T12_default_deg: 35.0,
    lordosis_L1_L5_default_deg: 45.0, axial_rotation_apex_deg_per_cobb_deg: 0.3, cobb_tolerance_deg: 0.05}
  ribs:
    skin_margin_over_height: 0.013
    head_gap_over_height: 0.005
    tubercle_offset_over_height: 0.013
    sternal_end_x_over_height: 0.0135
    false_rib_end_x_over_height: [0.024, 0.033, 0.042]
    false_rib_drop_levels: [2.4, 2.6, 2.8]
    floating_rib_drop_levels: [1.5, 1.0]
    floating_rib_end_angle_deg: [115.0, 95.0]
    descent_exponent: 1.5
    sample_spacing_over_height: 0.0115
  sternum: {top_level: T2, bottom_level: T9, half_width_over_height: 0.006, skin_margin_over_height: 0.0095,
    sample_spacing_over_height: 0.0115}
  pelvis:
    skin_margin_over_height: 0.013
    crest_height_over_height: 0.022
    wing_angles_deg: [30.0, 55.0, 80.0, 105.0, 125.0]
    sacrum_depth_over_height: [0.006, 0.018, 0.028]
  skin:
    bottom_below_S1_over_height: 0.035
    top_above_T1_over_height: 0.022
    breadth_over_height: [0.168, 0.143, 0.163, 0.16, 0.132, 0.078]
    depth_over_height: [0.112, 0.098, 0.108, 0.106, 0.094, 0.07]
    superellipse_exponent: 2.4
    lateral_shift_follow_fraction: 1.0
    n_around: 24
    n_levels: 12
    rib_hump_clearance_over_height: 0.013
    other_clearance_over_height: 0.0085
  samples: {vertebra_ring_points: 8, vertebra_ring_height_fraction: 0.3, lamina_offset_over_height: 0.0055,
    min_skin_distance_m: 0.01, min_other_bone_distance_m: 0.005}
  joints:
    thoracic_upper_lateral_bending_rom_deg: 5.5
    thoracic_lower_lateral_bending_rom_deg: 4.25
    thoracic_flexion_extension_rom_deg: 3.5
    thoracic_axial_rotation_rom_deg: 4.75
    test_moment_Nm: 7.5
    rib_cage_rom_reduction_fraction: 0.0
    lumbar_k_rot_Nm_per_rad: [80.0, 215.0, 86.0]
    intervertebral_k_trans_N_per_m: [100000.0, 1000000.0, 100000.0]
    costovertebral_frame: rib_neck   # rib_neck: row 2 along the rib neck | vertebra: the vertebra's axes
    costovertebral_k_rot_Nm_per_rad: [5.5, 5.5, 1.7]     # rib-neck frame: two normal axes, the neck
    costovertebral_k_trans_N_per_m: [20000.0, 20000.0, 20000.0]
    costosternal_true_k_rot_Nm_per_rad: [0.8, 0.8, 0.8]
    costosternal_true_k_trans_N_per_m: [570.0, 570.0, 570.0]
    costosternal_false_k_rot_Nm_per_rad: [0.78, 0.78, 0.78]
    costosternal_false_k_trans_N_per_m: [300.0, 300000.0, 300000.0]  # world x, y, z: stiff in the sagittal plane
    intercostal_k_rot_Nm_per_rad: [0.35, 0.35, 0.35]
    intercostal_k_trans_N_per_m: [10.0, 2800.0, 940.0]  # world x (normal to the chest wall), y (across the gap), z (along the ribs)
    scale_with_age: true         # x age_factor (docs/calibration.md); off: the adult in-vitro values
    age_factor_ages_years: [10.0, 14.0, 18.0]
    age_factor: [0.714, 0.905, 1.0]

# Skin pads of the clinical validation scene (brace_cli/validation/pads.py, pipelines/validation_pads.yaml):
# apex pad on the convex side, counter-pads at the end vertebrae; net force and moment zero.
pads:
  sweep_force_N: [0.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0, 80.0, 90.0, 100.0]  # apex pad force
  radius_m: 0.06               # patch radius on the skin (a thoracic pad is ~10 x 15 cm)
  counter_upper: end           # upper counter-pad level: `end` (the curve's end vertebra) or a vertebra
  counter_lower: end           # lower counter-pad level: `end` or a vertebra (e.g. T2 and L4: a wide span)

mesh:
  max_volume_m3: 3.0e-6        # TetGen -a: largest tetrahedron volume
  radius_edge_ratio: 1.8       # TetGen -q: worst radius-edge ratio
  min_dihedral_deg: 12.0       # TetGen -q: smallest dihedral angle

# Soft tissue: one material per region, labelled per tetrahedron at `mesh` (brace_cli/anatomy/regions.py);
# values and sources: docs/calibration.md.
tissue:
  model: neohookean-logJ       # psi = mu/2 (I1-3) - mu ln J + lambda/2 (ln J)^2
  # region `trunk`: every tetrahedron no listed region claims (the whole mesh when `regions` is []);
  # with the regions: the spinal column and the deep back and psoas muscles
  young_Pa: 30000.0
  poisson: 0.45
  # the regions with their own material: any of outer_layer, thoracic_cavity, abdominal_cavity
  regions: [outer_layer, thoracic_cavity, abdominal_cavity]
  outer_layer: {thickness_m: 0.015, young_Pa: 30000.0, poisson: 0.45}   # skin, fat, trunk-wall muscles
  thoracic_cavity: {top_level: T1, bottom_level: T10, inside_ribs_m: 0.01, young_Pa: 1914.0, poisson: 0.34}  # lungs
  abdominal_cavity: {young_Pa: 6100.0, poisson: 0.45}                   # viscera

design:
  n_heights: 3                 # K design heights -> 2K parameters (s_k, e_k)
  axes: [x]                    # [x]: lateral scale and eccentricity per height (the paper's); [x, z]: also the
                               # anterior-posterior scale t_k and eccentricity f_k (4K parameters; docs/brace.md)
  brace_bottom: L4             # vertebra level of the brace's lower rim (the waist)
  brace_top: T5                # vertebra level of the upper rim (just under the armpits)
  interpolation: rounded       # s(y), e(y) between the heights: rounded (the paper's piecewise-linear form,
                               # creases rounded C3) | linear (the paper's) | smoothstep (C3, flat at every
                               # height) | spline (degree 5, rings); docs/contact.md

# Reference brace surface, straps, regularisation, bounds (brace_cli/brace/geometry.py; sources:
# docs/brace.md, docs/parameters.md). These are the brace defaults: the code keeps no copy.
brace:
  offset_m: 0.004              # outward offset of the surface from the skin (padding + shell clearance)
  gap_m: 0.06                  # width of the front opening at q = 0 (closing it pre-loads the straps)
  n_heights: 28                # grid levels in y; 2*2*(n_heights-1)(n_around-1) ~ 2,900 triangles
  n_around: 28                 # grid columns per half, from the back seam to the front edge
  bottom_margin_m: 0.02        # brace bottom at least this far above the skin bottom
  top_margin_m: 0.02           # brace top at least this far below the skin top
  height_margin_m: 0.01        # design heights kept this far inside the brace
  n_straps: 2
  k_strap_N_per_m: 500.0       # initial braced force ~100-200 N on the shipped subjects (docs/parameters.md)
  k_reg_translation_N_per_m: 5000.0  # stands in for friction and pelvic seating: 1 cm drift costs 50 N
  k_reg_rotation_Nm_per_rad: 50.0    # 0.1 rad costs 5 N*m
  k_reg_hinge_Nm_per_rad: 0.1  # << strap moment about the hinge (~20 N*m): must not resist closing
  scale_bounds: [0.85, 1.1]    # s_k, dimensionless
  eccentricity_bounds_m: [-0.03, 0.03]  # e_k, metres
  scale_z_bounds: [0.85, 1.1]  # t_k (design.axes [x, z]), dimensionless
  eccentricity_z_bounds_m: [-0.03, 0.03]  # f_k (design.axes [x, z]), metres, + anterior

contact:
  k_contact_N_per_m3: 1.0e+7   # penalty: pressure per metre of penetration
  smoothing_m: 5.0e-4          # C2 blend of the penalty over the first 0.5 mm (energies/gap_contact.py)
  quadrature_points: 12        # per rest skin triangle: 1, 3, 6, 12 (Gauss rules) or a square m^2 (docs/contact.md)
  rim_fade_m: 0.01             # contact fades to zero over this height at the brace's bottom and top rims
  front_fade_m: 0.01           # ... over this arc before each half's front edge
  seam_blend_m: 0.01           # the halves share the back seam over this arc on either side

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
  reference_area_m2: 0.02
  # L = sum of the terms of weight > 0 (docs/objective.md, "Objective terms"); the paper's L is cobb + contact
  terms:
    cobb: {weight: 1.0}                           # w (Psi/Psi0)^2
    contact: {weight: 1.0}                        # w lambda 2 k_c W_contact
    apical_rotation: {weight: 0.0, target_fraction: 0.0}  # w ((psi - t psi_rest)/max(|psi_rest|, 1 deg))^2
    kyphosis: {weight: 0.0, band_deg: 5.0}        # w (max(0, |K - K_rest| - b)/b)^2, T4-T12
    lordosis: {weight: 0.0, band_deg: 5.0}        # the same, L1-L5
    peak_pressure: {weight: 0.0, limit_kPa: 60.0} # w (max(0, P_q - limit)/limit)^2, P_q the p-norm below
  # smooth peak pressure P_q = 1 kPa (sum_k a_k (p_k/1 kPa)^q / area)^(1/q) over the skin's contact points
  pressure_norm: {exponent: 8.0, area_m2: 1.0e-4}

optimizer:
  max_iterations: 30           # L-BFGS-B iterations (epigraph: SLSQP's, all its rounds together)
  max_evaluations: 60
  gtol: 1.0e-3                 # projected gradient, in the scaled variables (optimization.py; docs/objective.md)
  ftol: 1.0e-9                 # relative decrease of L (L is smooth: the projected gradient ends the run)
  predict: true                # adjoint: start each design from x + (dx/dp)(p - p_x) (docs/solver.md)
  cobb: auto                   # how L's Cobb angle (a maximum over end-vertebra pairs) is optimised (docs/objective.md):
                               # fixed_ends: L-BFGS-B on L, the end vertebrae re-chosen per evaluation (the paper's);
                               # epigraph: the maximum as constraints, SLSQP; auto: epigraph with adjoint gradients,
                               # fixed_ends with finite differences (their truncation stalls SLSQP)
  epigraph_margin: 0.5         # epigraph: constrain the pairs within this fraction of the largest Cobb angle
  epigraph_ftol: 1.0e-9        # epigraph: SLSQP's tolerance on the change of the objective
  epigraph_rtol: 0.0           # epigraph: also end when L fell by less than this (relative) in each of 2 iterations
  epigraph_rounds: 3           # epigraph: at most this many SLSQP runs (A grows when a new pair is the largest)
  epigraph_scale: 0.5          # epigraph: SLSQP's variables u = (p - p0)/(scale x bound width) (docs/objective.md)
  tolerance_N: 1.0e-8          # Newton residual of the optimiser's solves with finite differences: L's round-off
                               # (~4e-3 x residual/N, relative) must stay far below ftol
  adjoint_tolerance_N: 1.0e-4  # ... with the adjoint, which corrects L for the residual (error ~1e-12 relative
                               # at 1e-4 N; docs/objective.md, "The optimisation loop")

# the Cobb-force front of `brace pareto` (docs/objective.md, "The Pareto front")
pareto:
  points: 9                    # lambda values, geometric between the two factors (default lambda at the middle)
  lambda_factors: [3.0, 0.3333333333333333]  # first and last lambda / the objective's lambda (decreasing: the force rises)
  gtol: 5.0e-3                 # L-BFGS-B's projected-gradient tolerance of the points beside lambda0's (null: optimizer.gtol)
  epigraph_rtol: 1.0e-3        # epigraph: those points also end when L fell by less than this (relative) in 2 iterations
  penalty_rho: 20.0            # augmented Lagrangian of the epsilon-constraint forms: penalty parameter
  outer_iterations: 6          # ... at most this many multiplier updates
  constraint_tolerance: 1.0e-3 # ... until the relative violation is below this and the multiplier settled

gradient:
  fd_eps: 1.0e-4               # finite-difference step in design units (scale, m)
  fd_scheme: forward           # forward|central
  fd_solve: fresh              # fresh: each perturbed design solved like any design (Eq. 11, the
                               # paper's baseline); warm: from the base equilibrium, reusing its
                               # factorisation (the cheapest FD; docs/objective.md)

# Per-patient stiffness from a flexibility radiograph (`brace calibrate`; docs/personalisation.md).
calibration:
  supine:                      # the standing gravity removed: each segment's weight applied upward
    body_mass_index_kg_per_m2: 18.0    # the subject file has no weight: median BMI of 12-year-old girls (WHO 2007)
    above_T1_mass_fraction: 0.181      # head and neck 0.081 + two arms 2 x 0.050 (Dempster, Winter 2009 Table 4.1)
    trunk_T1_L5_mass_fraction: 0.355   # thorax 0.216 + abdomen 0.139 (same table), spread over T1..L5
    gravity_m_per_s2: 9.81
  side_bending:                # a pure lateral moment on T1 toward the convex side, pelvis fixed
    lateral_moment_Nm: 7.5             # the in-vitro moment that reproduces in-vivo ranges of motion (Wilke 1998)
  scales: [tissue, joints_intervertebral, joints_costal]  # fitted as one common factor (the identifiable combination)
  bounds: [0.05, 20.0]                 # of that factor
  tolerance_deg: 0.01                  # |calibrated - measured| accepted
  max_iterations: 30                   # test-scene solves of the least-squares fit

# Sensitivity and uncertainty of a design (`brace uq`; docs/uncertainty.md): scale ranges of the
# uncertain parameters, each sampled log-uniformly in [low, high] by a Latin hypercube.
uq:
  ranges:
    tissue: [0.6, 1.6]                 # abdominal wall CV 12-21 %, muscle 17 %, fat 73 % (Song 2006, Isogai 2022)
    joints_intervertebral: [0.5, 2.0]  # specimen spread (Gould 2024), in-vivo 0.02-11.8 N/deg (Wong 2024)
    joints_costal: [0.5, 2.0]          # costovertebral rotation 0.55-1.8 N*m/rad around 0.9 (J Biomech 2024)
    contact: [0.3, 3.0]                # numerical penalty: no measured foam stiffness (a numerical sensitivity)
    strap: [0.63, 1.42]                # strap tension 26.8-60.4 N around 42.5 N (Luo 2024)
  relative_width: null                 # a number w: every range [1 - w, 1 + w] instead (the first-order check)
