# Tune CEM's elite fraction (algo.elite_fraction) on one task with Optuna (Issue 11, "fair baselines"):
#   pip install -e ".[tune]"
#   gpsexp -m --config-dir sweeps --config-name tune_cem task=peg2d
# The budget, objective, sampler and outputs are shared by every tune_*.yaml: sweeps/tune/common.yaml.
defaults:
  - config
  - /preset: cem20
  - tune/common
  - override hydra/sweeper: optuna
  - _self_

hydra:
  sweeper:
    params:
      algo.elite_fraction: interval(0.1, 0.5)
