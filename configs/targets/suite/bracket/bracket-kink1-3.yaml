# Target bracket-kink1-3 of the suite (benchmarks/target_suite.py, docs/synthesis.md section 12).
points:
- - 0.0
  - 0.0
- - 1.341666
  - -1.166323
- - 2.107285
  - -3.878205
note: 'Suite target on bracket (held_out half): 4.60 mm starting at 319 deg; kinks
  -33 deg at 39 %.'
