# Target tower-planted-0 of the suite (benchmarks/target_suite.py, docs/synthesis.md section 12).
points:
- - 0.0
  - 0.0
- - 0.846666
  - 0.025704
- - 1.04285
  - 0.030429
- - 0.69251
  - 0.566128
- - 0.671421
  - 0.596945
- - 0.669276
  - 0.600921
- - 0.661181
  - 0.614834
- - 0.651577
  - 0.629783
- - 0.640346
  - 0.645861
- - 0.627301
  - 0.663226
note: 'Planted on tower (held_out half): the traced path of the design random mutation/2027/28
  up to 1.00 of its load, which turns +122 deg at a contact.'
