# Tune our step size (algo.kl_step, epsilon per time step, Section 3.1) on one task with Optuna (Issue 11, "fair baselines"):
#   pip install -e ".[tune]"
#   gpsexp -m --config-dir sweeps --config-name tune_lqr task=peg2d
# The budget, objective, sampler and outputs are shared by every tune_*.yaml: sweeps/tune/common.yaml.
defaults:
  - config
  - /preset: gmm5
  - tune/common
  - override hydra/sweeper: optuna
  - _self_

hydra:
  sweeper:
    params:
      algo.kl_step: tag(log, interval(0.02, 2.0))
