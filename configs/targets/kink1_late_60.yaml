# Target path kink1_late_60: output-port displacement (mm), origin = undeformed port.
points:
  - [0, 0]
  - [-3.5, 0]
  - [-4.25, 1.299]
note: >-
  One kink late, at 70 % of the length, turning 60 deg clockwise, starting along -x (opposite
  to a positive load, reachable with a negative load or an inverting topology). A larger gap
  between disc and hole wall delays the contact, which places the kink late. Size: 5.0 mm is
  12 % of the 43.3 mm design region. A ligament 15 mm long and 3 mm wide (5 mm thick, E = 2100
  MPa) has a tip stiffness 3EI/L^3 of about 20 N/mm, so about 100 N (the load of the paper's
  two examples) moves a port by a few mm; the load variable (+-2000 N) scales the length.
