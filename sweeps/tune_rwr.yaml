# Tune RWR's temperature (algo.beta, in standard deviations of the return) on one task with Optuna (Issue 11, "fair baselines"):
#   pip install -e ".[tune]"
#   gpsexp -m --config-dir sweeps --config-name tune_rwr task=peg2d
# The budget, objective, sampler and outputs are shared by every tune_*.yaml: sweeps/tune/common.yaml.
defaults:
  - config
  - /preset: rwr20
  - tune/common
  - override hydra/sweeper: optuna
  - _self_

hydra:
  sweeper:
    params:
      algo.beta: tag(log, interval(0.1, 10.0))
