# Target paper2016-kink2-1 of the suite (benchmarks/target_suite.py, docs/synthesis.md section 12).
points:
- - 0.0
  - 0.0
- - 1.857482
  - 2.251001
- - 0.716481
  - 4.409361
- - -1.014389
  - 4.976208
note: 'Suite target on paper2016 (tuning half): 7.18 mm starting at 50 deg; kinks
  +67 deg at 41 %, +44 deg at 75 %.'
