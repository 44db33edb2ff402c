# Target path kink1_mid_45: output-port displacement (mm), origin = undeformed port.
points:
  - [0, 0]
  - [0, 2]
  - [-1.414, 3.414]
note: >-
  One kink at mid-length, turning 45 deg counter-clockwise, starting vertically. A horizontal
  input converted to vertical output motion is the classic inverter/crunch layout; contact at
  half the load then makes the structure pivot about the disc and tilts the motion towards -x.
  Size: 4.0 mm is 9 % of the 43.3 mm design region. A ligament 15 mm long and 3 mm wide (5 mm
  thick, E = 2100 MPa) has a tip stiffness 3EI/L^3 of about 20 N/mm, so about 100 N (the load
  of the paper's two examples) moves a port by a few mm; the load variable (+-2000 N) scales
  the length.
