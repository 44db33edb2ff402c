# A fast campaign for tests, CI and trying the service out: the small scene,
# two targets, two replicas each (4 chains), and the synthetic evaluator, so a
# run takes seconds. Switch `evaluator: solver` to run real FE + contact analyses.
version: 1
name: test-small
seed: 7
output: results/test-small.h5
evaluator: synthetic
chains:
  scenes: [scenes/small.yaml]
  targets: [targets/kink1_mid_45.yaml, targets/kink2_hook.yaml]
  replicas: 2
stopping: {steps: 40}
synthetic: {cost_s: 0.002, jitter: 0.5, work: spin}
store: {checkpoint_interval_s: 2.0}
progress: {mode: auto, log_interval_s: 5.0}
