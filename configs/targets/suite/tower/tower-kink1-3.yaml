# Target tower-kink1-3 of the suite (benchmarks/target_suite.py, docs/synthesis.md section 12).
points:
- - 0.0
  - 0.0
- - 0.397594
  - -0.939939
- - -0.626281
  - -3.775641
note: 'Suite target on tower (held_out half): 4.04 mm starting at 293 deg; kinks -43
  deg at 25 %.'
