# Target tower-kink1-2 of the suite (benchmarks/target_suite.py, docs/synthesis.md section 12).
points:
- - 0.0
  - 0.0
- - 1.863214
  - -4.31775
- - 4.971033
  - -3.893079
note: 'Suite target on tower (tuning half): 7.84 mm starting at 293 deg; kinks +74
  deg at 60 %.'
