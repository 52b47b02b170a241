# Synthetic subject mirroring Table 1 of Kardash et al. 2022 (subject #2).
# The curve location is chosen (the paper does not give it); see docs/subjects.md.
id: S2
sex: female
age_years: 11
height_cm: 179
curve:
  cobb_deg: 5.5
  apex: T9
  upper_end: T6
  lower_end: T11
  convex_side: right
secondary_curves: []
kyphosis_deg: 35
lordosis_deg: 45
seed: 0
# Side-bending radiograph: the cohort's mean flexibility 1 - 17.9/32.9 = 0.46 (82 braced patients,
# King Chulalongkorn Memorial Hospital; docs/personalisation.md).
flexibility:
  test: side_bending
  cobb_deg: 3.0
  side: right
  source: "mean side-bending flexibility 0.46 (Chulalongkorn cohort, 82 braced AIS patients)"
