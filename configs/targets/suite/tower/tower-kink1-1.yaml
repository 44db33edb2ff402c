# Target tower-kink1-1 of the suite (benchmarks/target_suite.py, docs/synthesis.md section 12).
points:
- - 0.0
  - 0.0
- - 0.605545
  - 2.191615
- - 3.239473
  - 2.023109
note: 'Suite target on tower (held_out half): 4.91 mm starting at 75 deg; kinks -78
  deg at 46 %.'
