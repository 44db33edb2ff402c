# Target path turn90_drawn: output-port displacement (mm), origin = the polyline's first vertex =
# undeformed port, read from a DXF drawing (LWPOLYLINE, $INSUNITS = mm).
drawing:
  file: turn90_drawn.dxf   # relative to this file
  layer: TARGET            # the drawing also holds a reference outline on layer OUTLINE
  spacing: 0.05            # mm between samples along the arc
note: >-
  2 mm along +x, then a quarter circle of radius 1 mm turning 90 deg counter-clockwise (a
  polyline bulge arc, tan(22.5 deg)), ending at (3, 1) heading +y: a smooth turn instead of a
  kink, as a port guided along a curved stop would trace. Length 3.57 mm. Drawn in CAD to
  show the DXF round trip: the arc is sampled every 0.05 mm of arc length, the vertices exactly.
