# Target tower-kink2-0 of the suite (benchmarks/target_suite.py, docs/synthesis.md section 12).
points:
- - 0.0
  - 0.0
- - -1.35313
  - -1.073283
- - -2.094135
  - -0.419561
- - -2.209052
  - 1.058159
note: 'Suite target on tower (held_out half): 4.20 mm starting at 218 deg; kinks -80
  deg at 41 %, -44 deg at 65 %.'
