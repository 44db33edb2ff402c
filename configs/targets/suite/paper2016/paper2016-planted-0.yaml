# Target paper2016-planted-0 of the suite (benchmarks/target_suite.py, docs/synthesis.md section 12).
points:
- - 0.0
  - 0.0
- - -2.315477
  - 0.478481
- - -3.117965
  - 0.598405
- - -3.120053
  - 0.616068
- - -3.127226
  - 0.64331
- - -3.134788
  - 0.664097
- - -3.142384
  - 0.683465
- - -3.157149
  - 0.721491
- - -3.185078
  - 0.794861
- - -3.23531
  - 0.931876
- - -3.25539
  - 0.988581
note: 'Planted on paper2016 (tuning half): the traced path of the design tests/hard/designs/mainjob-chain5.yaml
  up to 0.40 of its load, which turns -60 deg at a contact.'
