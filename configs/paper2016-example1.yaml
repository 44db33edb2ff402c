# Kumar, Sauer & Saxena (2016), Example 1, with the full Table 1 parameters:
# 10 x 8 masks (the scene's design_space), r in [0.1, 6] mm, f_max = 0.5,
# F in [-2000, 2000] N, p = 0.08, m_max = 6 (mutation: paper, the literal Table 1
# step for every variable), V* = 0.30, lambda_a = lambda_b = 30, lambda_L = 1,
# lambda_theta = 0.1, lambda_v = 15, and 40,000 hill-climber iterations.
#
# The paper's target paths (its Figs. 9-10, 12-13) are not recoverable; this file
# uses configs/targets/kink1_mid_45.yaml, a one-kink path of the same kind (see its note).
# The paper ran one search; here 4 replicas (independent random streams) run in
# parallel and the report ranks them. Set replicas: 1 for the paper's single run.
#
# Hours of work on a workstation; meant for a cluster (see jobs/):
#   mpirun -n 8 ccm-campaign configs/paper2016-example1.yaml
version: 1
name: paper2016-example1
seed: 2017
output: results/paper2016-example1.h5
evaluator: solver
chains:
  scenes: [scenes/paper2016.yaml]
  targets: [targets/kink1_mid_45.yaml]
  replicas: 4
stopping: {steps: 40000}
mutation: {mode: paper, probability: 0.08, m_max: 6.0}
objective:
  lambda_a: 30.0
  lambda_b: 30.0
  lambda_length: 1.0
  lambda_orientation: 0.1
  lambda_volume: 15.0
  volume_target: 0.30
evaluation: {deadline_s: 60.0}
store: {checkpoint_interval_s: 120.0}
progress: {mode: auto, log_interval_s: 60.0}
