# The main job: a small but real campaign on the paper's scene.
#
#   mpirun -n 2 ccm-campaign configs/sweep.yaml
#
# 2 targets x 3 replicas = 6 hill-climber chains on the paper2016 scene at its
# standard fidelity (preset standard: 12-point quadrature, 5 load steps refined to a 5 deg turn), each run to
# its own step budget (600 steps: the chains still improve at 300, docs/synthesis.md
# section 10.3), with the user-facing defaults of docs/synthesis.md:
# the designer objective (the paper's terms plus the path's position, a calibrated
# orientation weight and shape terms that count in full only once the port travels half
# the target's length), a mutation that moves about 12 of the 401 variables a step
# (probability 0.03 instead of the paper's 0.08), a disc that meets the material at rest dropped from that
# analysis instead of voiding the design, and a portfolio that moves the worst chain
# of each target to that target's best design every 100 steps. Candidates are analysed with one
# element per cell (the paper's); every chain's best design is then verified with 24 quadratic
# triangles a cell (evaluation.verify_subcell 2: within 2 % of the continuum, where one element
# per cell is 12-15 % too stiff; docs/accuracy.md "Against the continuum"). Searching with 6
# triangles a cell instead (evaluation.subcell 1, screen_margin 0.3) was measured: 3.8x the time
# and worse verified paths (docs/synthesis.md section 10.5). The paper's own settings are
# configs/paper2016-example*.yaml. Nearly every step is a full analysis: 15-40 minutes with `-n 2`
# on a 2-core machine (docs/synthesis.md section 10); the run ends by printing how to inspect the store:
#
#   ccm-campaign report results/sweep.h5
#
# Every key is documented in docs/campaign.md.
version: 1
name: sweep
seed: 2016
output: results/sweep.h5
evaluator: solver
chains:
  scenes: [scenes/paper2016.yaml]
  targets: [targets/kink1_mid_45.yaml, targets/kink1_late_60.yaml]
  replicas: 3
stopping: {steps: 600}
mutation: {mode: scaled, probability: 0.03}   # docs/synthesis.md section 3
objective: {preset: designer}   # paper weights + lambda_position 30, lambda_orientation 1.0, shape_coverage 0.5
portfolio: {every: 100, replace: 1}
evaluation: {deadline_s: 120.0, rest_overlap: drop}
store: {checkpoint_interval_s: 20.0}
progress: {mode: auto, log_interval_s: 15.0}
