# @package _global_
# "Ours (20 samples)" of Figure 1: no prior, 20 rollouts per iteration.
defaults:
  - override /prior: none
samples: 20
