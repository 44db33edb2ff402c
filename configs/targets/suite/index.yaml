# The target suite: every target with its scene, family and half (benchmarks/target_suite.py).
seed: 2027
targets:
- name: bracket-arc_legs-0
  scene: bracket
  family: arc_legs
  half: tuning
  file: bracket/bracket-arc_legs-0.yaml
  params:
    length: 4.405776
    direction: 63.606913
    kinks:
    - - 0.641692
      - 32.550727
    arcs:
    - 18.61595
    - 20.002821
- name: bracket-arc_legs-1
  scene: bracket
  family: arc_legs
  half: held_out
  file: bracket/bracket-arc_legs-1.yaml
  params:
    length: 7.144756
    direction: 189.720776
    kinks:
    - - 0.343097
      - -62.000699
    arcs:
    - 23.708874
    - 15.483929
- name: bracket-kink1-0
  scene: bracket
  family: kink1
  half: tuning
  file: bracket/bracket-kink1-0.yaml
  params:
    length: 7.486425
    direction: 3.106514
    kinks:
    - - 0.268404
      - -77.983711
- name: bracket-kink1-1
  scene: bracket
  family: kink1
  half: tuning
  file: bracket/bracket-kink1-1.yaml
  params:
    length: 4.175821
    direction: 254.644353
    kinks:
    - - 0.333624
      - 76.535668
- name: bracket-kink1-2
  scene: bracket
  family: kink1
  half: held_out
  file: bracket/bracket-kink1-2.yaml
  params:
    length: 2.277873
    direction: 261.381192
    kinks:
    - - 0.514039
      - 71.570521
- name: bracket-kink1-3
  scene: bracket
  family: kink1
  half: held_out
  file: bracket/bracket-kink1-3.yaml
  params:
    length: 4.59563
    direction: 318.999248
    kinks:
    - - 0.386834
      - -33.233804
- name: bracket-kink2-0
  scene: bracket
  family: kink2
  half: tuning
  file: bracket/bracket-kink2-0.yaml
  params:
    length: 5.870534
    direction: 194.54512
    kinks:
    - - 0.269266
      - 48.11461
    - - 0.711765
      - 79.619906
- name: bracket-kink2-1
  scene: bracket
  family: kink2
  half: held_out
  file: bracket/bracket-kink2-1.yaml
  params:
    length: 6.897221
    direction: 256.820248
    kinks:
    - - 0.363271
      - 64.438312
    - - 0.682225
      - 81.082864
- name: bracket-planted-0
  scene: bracket
  family: planted
  half: tuning
  file: bracket/bracket-planted-0.yaml
  params:
    source: random mutation/2027/184
    length: 2.251074
    turn: 32.283576
    levels: 9
    load_fraction: 1.0
    direction: 86.213509
    kinks:
    - - 0.927967
      - 32.283576
- name: paper2016-arc_legs-0
  scene: paper2016
  family: arc_legs
  half: held_out
  file: paper2016/paper2016-arc_legs-0.yaml
  params:
    length: 2.938877
    direction: 166.594373
    kinks:
    - - 0.350293
      - -57.981993
    arcs:
    - 14.88454
    - 25.373426
- name: paper2016-arc_legs-1
  scene: paper2016
  family: arc_legs
  half: tuning
  file: paper2016/paper2016-arc_legs-1.yaml
  params:
    length: 4.012216
    direction: 147.937014
    kinks:
    - - 0.637771
      - -35.364057
    arcs:
    - -21.009813
    - -20.954666
- name: paper2016-kink1-0
  scene: paper2016
  family: kink1
  half: tuning
  file: paper2016/paper2016-kink1-0.yaml
  params:
    length: 2.048033
    direction: 138.917718
    kinks:
    - - 0.29126
      - -56.924738
- name: paper2016-kink1-1
  scene: paper2016
  family: kink1
  half: held_out
  file: paper2016/paper2016-kink1-1.yaml
  params:
    length: 7.312621
    direction: 98.855535
    kinks:
    - - 0.338156
      - -34.671883
- name: paper2016-kink1-2
  scene: paper2016
  family: kink1
  half: tuning
  file: paper2016/paper2016-kink1-2.yaml
  params:
    length: 6.378274
    direction: 342.446961
    kinks:
    - - 0.334467
      - -83.091572
- name: paper2016-kink1-3
  scene: paper2016
  family: kink1
  half: held_out
  file: paper2016/paper2016-kink1-3.yaml
  params:
    length: 3.231974
    direction: 327.712305
    kinks:
    - - 0.58002
      - 88.374809
- name: paper2016-kink2-0
  scene: paper2016
  family: kink2
  half: held_out
  file: paper2016/paper2016-kink2-0.yaml
  params:
    length: 3.880276
    direction: 174.179449
    kinks:
    - - 0.434159
      - 75.771515
    - - 0.564051
      - 68.735526
- name: paper2016-kink2-1
  scene: paper2016
  family: kink2
  half: tuning
  file: paper2016/paper2016-kink2-1.yaml
  params:
    length: 7.181151
    direction: 50.471213
    kinks:
    - - 0.406402
      - 67.391633
    - - 0.746374
      - 44.00391
- name: paper2016-planted-0
  scene: paper2016
  family: planted
  half: tuning
  file: paper2016/paper2016-planted-0.yaml
  params:
    source: tests/hard/designs/mainjob-chain5.yaml
    length: 3.590064
    turn: -60.279358
    levels: 11
    load_fraction: 0.4
    direction: 168.324483
    kinks:
    - - 0.886153
      - -60.279358
- name: paper2016-planted-1
  scene: paper2016
  family: planted
  half: held_out
  file: paper2016/paper2016-planted-1.yaml
  params:
    source: tests/hard/designs/mainjob-chain3.yaml
    length: 3.583417
    turn: -62.159129
    levels: 10
    load_fraction: 0.4
    direction: 169.099922
    kinks:
    - - 0.847375
      - -62.159129
- name: tower-arc_legs-0
  scene: tower
  family: arc_legs
  half: held_out
  file: tower/tower-arc_legs-0.yaml
  params:
    length: 7.50166
    direction: 36.918904
    kinks:
    - - 0.344113
      - -71.774083
    arcs:
    - -25.634592
    - 20.800717
- name: tower-arc_legs-1
  scene: tower
  family: arc_legs
  half: tuning
  file: tower/tower-arc_legs-1.yaml
  params:
    length: 5.046553
    direction: 98.763085
    kinks:
    - - 0.484346
      - -49.472531
    arcs:
    - 23.806511
    - -29.457678
- name: tower-kink1-0
  scene: tower
  family: kink1
  half: tuning
  file: tower/tower-kink1-0.yaml
  params:
    length: 5.495248
    direction: 5.54296
    kinks:
    - - 0.742088
      - 68.005644
- name: tower-kink1-1
  scene: tower
  family: kink1
  half: held_out
  file: tower/tower-kink1-1.yaml
  params:
    length: 4.913045
    direction: 74.554487
    kinks:
    - - 0.462795
      - -78.215009
- name: tower-kink1-2
  scene: tower
  family: kink1
  half: tuning
  file: tower/tower-kink1-2.yaml
  params:
    length: 7.839308
    direction: 293.341371
    kinks:
    - - 0.599875
      - 74.439667
- name: tower-kink1-3
  scene: tower
  family: kink1
  half: held_out
  file: tower/tower-kink1-3.yaml
  params:
    length: 4.035456
    direction: 292.928356
    kinks:
    - - 0.252901
      - -42.781273
- name: tower-kink2-0
  scene: tower
  family: kink2
  half: held_out
  file: tower/tower-kink2-0.yaml
  params:
    length: 4.197438
    direction: 218.420941
    kinks:
    - - 0.411467
      - -79.839988
    - - 0.646884
      - -44.134188
- name: tower-kink2-1
  scene: tower
  family: kink2
  half: tuning
  file: tower/tower-kink2-1.yaml
  params:
    length: 3.046636
    direction: 47.535666
    kinks:
    - - 0.266445
      - -55.259755
    - - 0.570758
      - -77.176177
- name: tower-planted-0
  scene: tower
  family: planted
  half: held_out
  file: tower/tower-planted-0.yaml
  params:
    source: random mutation/2027/28
    length: 1.800441
    turn: 121.80457
    levels: 10
    load_fraction: 1.0
    direction: 1.73892
    kinks:
    - - 0.579468
      - 121.80457
- name: tower-planted-1
  scene: tower
  family: planted
  half: tuning
  file: tower/tower-planted-1.yaml
  params:
    source: random mutation/2027/77
    length: 1.919755
    turn: 49.127646
    levels: 16
    load_fraction: 1.0
    direction: 2.854809
    kinks:
    - - 0.786861
      - 49.127646
