# Target paper2016-kink1-2 of the suite (benchmarks/target_suite.py, docs/synthesis.md section 12).
points:
- - 0.0
  - 0.0
- - 2.033989
  - -0.643385
- - 1.249876
  - -4.81529
note: 'Suite target on paper2016 (tuning half): 6.38 mm starting at 342 deg; kinks
  -83 deg at 33 %.'
