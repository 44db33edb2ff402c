# The design region and parameters of Kumar, Sauer & Saxena (2016), Table 1.
# The paper's Fig. 8 (port and support locations) is not available: this layout
# puts the four fixed-node sets at the four corners, the horizontal input load at
# the middle of the bottom edge and the output port at the middle of the top edge,
# so the input motion must travel through the mechanism to reach the output and a
# disc in the way of a member can turn the output path (docs/scene.md).
name: paper2016
domain:    {cells_x: 25, cells_y: 25, cell_radius: 1.0}
material:  {E: 2100.0, nu: 0.3, thickness: 5.0}
supports:
  - {box: [-0.1, -0.3, 3.5, 3.0], fix: xy}      # bottom-left corner
  - {box: [39.8, -0.3, 43.4, 3.0], fix: xy}     # bottom-right corner
  - {box: [-0.1, 34.5, 3.5, 37.8], fix: xy}     # top-left corner
  - {box: [39.8, 34.5, 43.4, 37.8], fix: xy}    # top-right corner
input:     {point: [21.65, -0.25], direction: [1.0, 0.0]}
output:    {point: [21.65, 37.75]}
obstacles: []
smoothing: {passes: 10, remove_unaffected_cells: true}
effects:   {geometric_nonlinearity: true, contact: auto, friction: 0.0}
fidelity:  {preset: standard}                            # 12 points a sub-triangle, 5 load steps, turn 5 deg (docs/accuracy.md)
design_space:
  grid: [10, 8]
  radius: [0.1, 6.0]
  factor: [0.0, 0.5]
  load: [-2000.0, 2000.0]
