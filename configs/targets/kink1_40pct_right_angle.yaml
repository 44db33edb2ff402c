# Target path kink1_40pct_right_angle: output-port displacement (mm), origin = undeformed port.
points:
  - [0, 0]
  - [0.849, -0.849]
  - [2.121, 0.424]
note: >-
  One kink at 40 % of the length, turning 90 deg counter-clockwise, starting diagonally
  downwards. The sharpest single kink of the set: after contact the port swings about the
  touching point at right angles, as when a link hits a stop and rotates about it. Shortest
  path of the set. Size: 3.0 mm is 7 % of the 43.3 mm design region. A ligament 15 mm long and
  3 mm wide (5 mm thick, E = 2100 MPa) has a tip stiffness 3EI/L^3 of about 20 N/mm, so about
  100 N (the load of the paper's two examples) moves a port by a few mm; the load variable
  (+-2000 N) scales the length.
