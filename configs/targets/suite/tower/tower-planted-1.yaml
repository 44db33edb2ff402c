# Target tower-planted-1 of the suite (benchmarks/target_suite.py, docs/synthesis.md section 12).
points:
- - 0.0
  - 0.0
- - 1.211229
  - 0.0604
- - 1.508835
  - 0.072401
- - 1.527954
  - 0.096382
- - 1.542277
  - 0.113911
- - 1.549465
  - 0.122592
- - 1.553069
  - 0.126913
- - 1.555792
  - 0.130163
- - 1.55668
  - 0.131221
- - 1.56214
  - 0.137696
- - 1.573099
  - 0.150564
- - 1.595168
  - 0.176
- - 1.611832
  - 0.194842
- - 1.668039
  - 0.256494
- - 1.724868
  - 0.31695
- - 1.781859
  - 0.376942
note: 'Planted on tower (tuning half): the traced path of the design random mutation/2027/77
  up to 1.00 of its load, which turns +49 deg at a contact.'
