# Synthetic subject mirroring Table 1 of Kardash et al. 2022 (subject #5).
# The curve location is chosen (the paper does not give it); see docs/subjects.md.
id: S5
sex: female
age_years: 13
height_cm: 164
curve:
  cobb_deg: 16.5
  apex: L2
  upper_end: T11
  lower_end: L4
  convex_side: left
secondary_curves: []
kyphosis_deg: 35
lordosis_deg: 45
seed: 0
# Side-bending radiograph: the cohort's mean flexibility 1 - 17.9/32.9 = 0.46 (82 braced patients,
# King Chulalongkorn Memorial Hospital; docs/personalisation.md).
flexibility:
  test: side_bending
  cobb_deg: 8.9
  side: left
  source: "mean side-bending flexibility 0.46 (Chulalongkorn cohort, 82 braced AIS patients)"
