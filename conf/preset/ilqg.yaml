# @package _global_
# "iLQG, true model" of Figure 1: no rollouts are sampled (0 samples per iteration), the prior is unused.
defaults:
  - override /algo: ilqg
  - override /prior: none
samples: 1
seeds: 1        # deterministic up to init_noise: one seed is the line
iterations: 25  # it stops earlier when converged or when its regularization runs off
