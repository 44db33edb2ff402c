# A wide, low design region held along its left edge (a bracket): 30 x 14 cells (52 x 21.5 mm),
# a vertical input load at the bottom edge two thirds of the way across and the output port at
# the middle of the right edge. Another region shape and size, other ports and supports and
# another load direction than the paper's scene; part of the target suite's scenes
# (configs/targets/suite/, docs/synthesis.md section 12).
name: bracket
domain:    {cells_x: 30, cells_y: 14, cell_radius: 1.0}
material:  {E: 2100.0, nu: 0.3, thickness: 5.0}
supports:
  - {box: [-0.1, -0.3, 2.0, 4.0], fix: xy}      # bottom of the left edge
  - {box: [-0.1, 17.5, 2.0, 21.3], fix: xy}     # top of the left edge
input:     {point: [34.64, -0.25], direction: [0.0, 1.0]}
output:    {point: [51.96, 10.5]}
obstacles: []
smoothing: {passes: 10, remove_unaffected_cells: true}
effects:   {geometric_nonlinearity: true, contact: auto, friction: 0.0}
fidelity:  {preset: standard}
design_space:
  grid: [12, 6]
  radius: [0.1, 5.0]
  factor: [0.0, 0.5]
  load: [-2000.0, 2000.0]
