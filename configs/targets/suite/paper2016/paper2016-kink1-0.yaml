# Target paper2016-kink1-0 of the suite (benchmarks/target_suite.py, docs/synthesis.md section 12).
points:
- - 0.0
  - 0.0
- - -0.44963
  - 0.391992
- - -0.247441
  - 1.829364
note: 'Suite target on paper2016 (tuning half): 2.05 mm starting at 139 deg; kinks
  -57 deg at 29 %.'
