# A narrow, tall design region standing on two feet (a tower): 14 x 30 cells (24 x 45.5 mm),
# an input load pointing up and to the right at a third of the height of the left edge and
# the output port at the top edge, off centre. Another region shape and size, other ports and
# supports and a diagonal load; part of the target suite's scenes (configs/targets/suite/,
# docs/synthesis.md section 12).
name: tower
domain:    {cells_x: 14, cells_y: 30, cell_radius: 1.0}
material:  {E: 2100.0, nu: 0.3, thickness: 5.0}
supports:
  - {box: [-0.1, -0.3, 4.0, 2.0], fix: xy}      # left foot
  - {box: [20.2, -0.3, 24.4, 2.0], fix: xy}     # right foot
input:     {point: [0.0, 15.0], direction: [0.8, 0.6]}
output:    {point: [18.19, 45.25]}
obstacles: []
smoothing: {passes: 10, remove_unaffected_cells: true}
effects:   {geometric_nonlinearity: true, contact: auto, friction: 0.0}
fidelity:  {preset: standard}
design_space:
  grid: [6, 12]
  radius: [0.1, 5.0]
  factor: [0.0, 0.5]
  load: [-2000.0, 2000.0]
