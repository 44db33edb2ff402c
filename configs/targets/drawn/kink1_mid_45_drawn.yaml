# Target path kink1_mid_45, drawn: the path of ../kink1_mid_45.yaml read from an SVG drawing
# (output-port displacement in mm, origin = the path's first point = undeformed port).
drawing:
  file: kink1_mid_45_drawn.svg   # relative to this file
  id: target                     # the drawing also holds a port marker
note: >-
  The same path as kink1_mid_45 (2 mm along +y, then 2 mm at 135 deg: one kink at 50 % of the
  length turning 45 deg counter-clockwise), drawn in an SVG editor instead of typed as points.
  It shows the CAD round trip: straight segments keep their vertices, so the kink stays a kink,
  and y is flipped so that the target looks as drawn.
