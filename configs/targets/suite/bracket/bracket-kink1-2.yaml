# Target bracket-kink1-2 of the suite (benchmarks/target_suite.py, docs/synthesis.md section 12).
points:
- - 0.0
  - 0.0
- - -0.175473
  - -1.157693
- - 0.81041
  - -1.661072
note: 'Suite target on bracket (held_out half): 2.28 mm starting at 261 deg; kinks
  +72 deg at 51 %.'
