# Target bracket-kink2-0 of the suite (benchmarks/target_suite.py, docs/synthesis.md section 12).
points:
- - 0.0
  - 0.0
- - -1.530075
  - -0.39699
- - -2.723134
  - -2.704519
- - -1.384679
  - -3.739754
note: 'Suite target on bracket (tuning half): 5.87 mm starting at 195 deg; kinks +48
  deg at 27 %, +80 deg at 71 %.'
