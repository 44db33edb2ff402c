# Target bracket-kink1-1 of the suite (benchmarks/target_suite.py, docs/synthesis.md section 12).
points:
- - 0.0
  - 0.0
- - -0.368921
  - -1.343419
- - 2.069081
  - -2.68483
note: 'Suite target on bracket (tuning half): 4.18 mm starting at 255 deg; kinks +77
  deg at 33 %.'
