# A small, fast scene for tests and demos: 10 x 8 cells (76 cells), the paper's
# layout scaled down: fixed corners, horizontal input at the bottom middle, output
# at the top middle.
name: small
domain:    {cells_x: 10, cells_y: 8, cell_radius: 1.0}
material:  {E: 2100.0, nu: 0.3, thickness: 5.0}
supports:
  - {box: [-0.1, -0.3, 2.0, 1.5], fix: xy}
  - {box: [15.3, -0.3, 17.4, 1.5], fix: xy}
  - {box: [-0.1, 10.0, 2.0, 11.8], fix: xy}
  - {box: [15.3, 10.0, 17.4, 11.8], fix: xy}
input:     {point: [8.66, -0.25], direction: [1.0, 0.0]}
output:    {point: [8.66, 11.75]}
smoothing: {passes: 10, remove_unaffected_cells: true}
effects:   {geometric_nonlinearity: true, contact: auto, friction: 0.0}
fidelity:  {quadrature: 3, gradient_correction: true, load_steps: 10}
design_space:
  grid: [4, 3]
  radius: [0.1, 3.0]
  factor: [0.0, 0.5]
  load: [-500.0, 500.0]
