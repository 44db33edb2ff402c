# Target tower-kink1-0 of the suite (benchmarks/target_suite.py, docs/synthesis.md section 12).
points:
- - 0.0
  - 0.0
- - 4.058888
  - 0.393898
- - 4.460267
  - 1.753167
note: 'Suite target on tower (tuning half): 5.50 mm starting at 6 deg; kinks +68 deg
  at 74 %.'
