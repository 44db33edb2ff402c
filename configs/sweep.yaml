# The main job: a small but real campaign on the paper's scene.
#
#   mpirun -n 2 ccm-campaign configs/sweep.yaml
#
# 2 targets x 3 replicas = 6 independent hill-climber chains on the paper2016
# scene at its standard fidelity (preset standard: 12-point quadrature, 5 load steps), each run to
# its own step budget (300 steps). About 5 minutes with `-n 2` on a 2-core machine; the run
# ends by printing how to inspect the store:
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
stopping: {steps: 300}
mutation: scaled
objective: {}            # the paper's weights (30, 30, 1, 0.1, 15; V* = 0.30)
evaluation: {deadline_s: 30.0}
store: {checkpoint_interval_s: 20.0}
progress: {mode: auto, log_interval_s: 15.0}
