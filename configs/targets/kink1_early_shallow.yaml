# Target path kink1_early_shallow: output-port displacement (mm), origin = undeformed port.
points:
  - [0, 0]
  - [0.6, 0]
  - [2.245, -0.95]
note: >-
  One kink at 24 % of the length, turning 30 deg clockwise, after a short horizontal start.
  The horizontal start is the direct response to the horizontal input load; an early contact
  with a disc close to the moving member (small gap (1 - f) r) deflects the port by a modest
  angle, the easiest kind of kink. Size: 2.5 mm is 6 % of the 43.3 mm design region. A
  ligament 15 mm long and 3 mm wide (5 mm thick, E = 2100 MPa) has a tip stiffness 3EI/L^3 of
  about 20 N/mm, so about 100 N (the load of the paper's two examples) moves a port by a few
  mm; the load variable (+-2000 N) scales the length.
