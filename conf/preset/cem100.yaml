# @package _global_
# "CEM, 100 samples" of Figure 1 (model-free: the prior group is unused).
defaults:
  - override /algo: cem
  - override /prior: none
samples: 100
