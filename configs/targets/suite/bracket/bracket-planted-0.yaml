# Target bracket-planted-0 of the suite (benchmarks/target_suite.py, docs/synthesis.md section 12).
points:
- - 0.0
  - 0.0
- - 0.050645
  - 0.765232
- - 0.09071
  - 1.563425
- - 0.108017
  - 2.044081
- - 0.109152
  - 2.084234
- - 0.097148
  - 2.10734
- - 0.062182
  - 2.167366
- - 0.041857
  - 2.197099
- - 0.021915
  - 2.222522
note: 'Planted on bracket (tuning half): the traced path of the design random mutation/2027/184
  up to 1.00 of its load, which turns +32 deg at a contact.'
