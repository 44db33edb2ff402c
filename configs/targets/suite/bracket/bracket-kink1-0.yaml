# Target bracket-kink1-0 of the suite (benchmarks/target_suite.py, docs/synthesis.md section 12).
points:
- - 0.0
  - 0.0
- - 2.006431
  - 0.108893
- - 3.435329
  - -5.178472
note: 'Suite target on bracket (tuning half): 7.49 mm starting at 3 deg; kinks -78
  deg at 27 %.'
