# Tune our step size with the network (MDGPS, algo.kl_step) for Figure 2 on one task with Optuna (Issue 11, "fair baselines"):
#   pip install -e ".[tune]"
#   gpsexp -m --config-dir sweeps --config-name tune_mdgps task=peg2d_holes
# The sampler, trials and outputs are those of every tune_*.yaml (sweeps/tune/common.yaml); for
# Figure 2 the objective is the noise-free policy's final metric on the held-out conditions (on
# the training ones where a task has none: objective=policy), and the budget is figure2_budget's
# 600 rollouts per seed (all conditions) for every Figure 2 method, since 300 would leave the
# 20-sample baselines 3 iterations on the 4-hole tasks, and figure2_budget's 30 iterations (on the
# one-condition swimmer and walker ours then gets 150 rollouts, as in the figure).
defaults:
  - config
  - /preset: mdgps_gmm5
  - tune/common
  - override hydra/sweeper: optuna
  - _self_

objective: policy
max_samples: 600
iterations: 30

hydra:
  sweeper:
    params:
      algo.kl_step: tag(log, interval(0.1, 10.0))
