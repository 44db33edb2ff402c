# Target paper2016-planted-1 of the suite (benchmarks/target_suite.py, docs/synthesis.md section 12).
points:
- - 0.0
  - 0.0
- - -2.665805
  - 0.513357
- - -2.933399
  - 0.551762
- - -2.984887
  - 0.559987
- - -3.045841
  - 0.730473
- - -3.054773
  - 0.749208
- - -3.072211
  - 0.785879
- - -3.105507
  - 0.856208
- - -3.166547
  - 0.986048
- - -3.201477
  - 1.060739
note: 'Planted on paper2016 (held_out half): the traced path of the design tests/hard/designs/mainjob-chain3.yaml
  up to 0.40 of its load, which turns -62 deg at a contact.'
