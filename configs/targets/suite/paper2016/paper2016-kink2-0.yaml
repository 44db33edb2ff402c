# Target paper2016-kink2-0 of the suite (benchmarks/target_suite.py, docs/synthesis.md section 12).
points:
- - 0.0
  - 0.0
- - -1.675973
  - 0.170846
- - -1.848762
  - -0.302626
- - -0.578186
  - -1.419385
note: 'Suite target on paper2016 (held_out half): 3.88 mm starting at 174 deg; kinks
  +76 deg at 43 %, +69 deg at 56 %.'
