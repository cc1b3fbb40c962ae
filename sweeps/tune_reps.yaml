# Tune REPS's KL bound (algo.epsilon) on one task with Optuna (Issue 11, "fair baselines"):
#   pip install -e ".[tune]"
#   gpsexp -m --config-dir sweeps --config-name tune_reps task=peg2d
# The budget, objective, sampler and outputs are shared by every tune_*.yaml: sweeps/tune/common.yaml.
defaults:
  - config
  - /preset: reps20
  - tune/common
  - override hydra/sweeper: optuna
  - _self_

hydra:
  sweeper:
    params:
      algo.epsilon: tag(log, interval(0.05, 5.0))
