# Target bracket-kink2-1 of the suite (benchmarks/target_suite.py, docs/synthesis.md section 12).
points:
- - 0.0
  - 0.0
- - -0.571285
  - -2.439564
- - 1.144587
  - -3.816275
- - 2.764615
  - -2.340021
note: 'Suite target on bracket (held_out half): 6.90 mm starting at 257 deg; kinks
  +64 deg at 36 %, +81 deg at 68 %.'
