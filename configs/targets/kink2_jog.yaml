# Target path kink2_jog: output-port displacement (mm), origin = undeformed port.
points:
  - [0, 0]
  - [1.5, 0]
  - [2.561, 1.061]
  - [4.561, 1.061]
note: >-
  Two kinks (30 % and 60 % of the length), +45 deg then -45 deg: a jog that ends parallel to
  the start. Two discs engaging at different load levels, the second cancelling the first's
  deflection; multi-kink paths from several contacts are reported for this method in later
  work (JMD 2018, MK 2024 abstracts). Size: 5.0 mm is 12 % of the 43.3 mm design region. A
  ligament 15 mm long and 3 mm wide (5 mm thick, E = 2100 MPa) has a tip stiffness 3EI/L^3 of
  about 20 N/mm, so about 100 N (the load of the paper's two examples) moves a port by a few
  mm; the load variable (+-2000 N) scales the length.
