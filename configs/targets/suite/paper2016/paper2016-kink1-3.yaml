# Target paper2016-kink1-3 of the suite (benchmarks/target_suite.py, docs/synthesis.md section 12).
points:
- - 0.0
  - 0.0
- - 1.584751
  - -1.001362
- - 2.342068
  - 0.125097
note: 'Suite target on paper2016 (held_out half): 3.23 mm starting at 328 deg; kinks
  +88 deg at 58 %.'
