# Target tower-kink2-1 of the suite (benchmarks/target_suite.py, docs/synthesis.md section 12).
points:
- - 0.0
  - 0.0
- - 0.548044
  - 0.598833
- - 1.466765
  - 0.474224
- - 1.58301
  - -0.828343
note: 'Suite target on tower (tuning half): 3.05 mm starting at 48 deg; kinks -55
  deg at 27 %, -77 deg at 57 %.'
