# @package _global_
# "RWR, 100 samples" of Figure 1 (model-free: the prior group is unused).
defaults:
  - override /algo: rwr
  - override /prior: none
samples: 100
