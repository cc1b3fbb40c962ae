# @package _global_
# "REPS, 100 samples" of Figure 1 (model-free: the prior group is unused).
defaults:
  - override /algo: reps
  - override /prior: none
samples: 100
