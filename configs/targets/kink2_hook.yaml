# Target path kink2_hook: output-port displacement (mm), origin = undeformed port.
points:
  - [0, 0]
  - [0, -3]
  - [2.349, -3.855]
  - [3.881, -2.569]
note: >-
  Two kinks (40 % and 73 % of the length), +70 deg then +60 deg, both counter-clockwise: a
  hook that starts downwards and curls back up, as when a member rolls over two successive
  discs. Longest path of the set; still below 20 % of the region size. Size: 7.5 mm is 17 % of
  the 43.3 mm design region. A ligament 15 mm long and 3 mm wide (5 mm thick, E = 2100 MPa)
  has a tip stiffness 3EI/L^3 of about 20 N/mm, so about 100 N (the load of the paper's two
  examples) moves a port by a few mm; the load variable (+-2000 N) scales the length.
