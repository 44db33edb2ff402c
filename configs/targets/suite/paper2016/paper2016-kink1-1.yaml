# Target paper2016-kink1-1 of the suite (benchmarks/target_suite.py, docs/synthesis.md section 12).
points:
- - 0.0
  - 0.0
- - -0.380673
  - 2.44333
- - 1.727008
  - 6.800104
note: 'Suite target on paper2016 (held_out half): 7.31 mm starting at 99 deg; kinks
  -35 deg at 34 %.'
