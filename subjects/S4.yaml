# Synthetic subject mirroring Table 1 of Kardash et al. 2022 (subject #4).
# The curve location is chosen (the paper does not give it); see docs/subjects.md.
id: S4
sex: female
age_years: 11
height_cm: 150
curve:
  cobb_deg: 22.8
  apex: T8
  upper_end: T5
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
  cobb_deg: 12.3
  side: right
  source: "mean side-bending flexibility 0.46 (Chulalongkorn cohort, 82 braced AIS patients)"
