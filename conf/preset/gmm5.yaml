# @package _global_
# "Ours (5 samples, GMM)" of Figure 1: the GMM dynamics prior with 5 rollouts per iteration.
defaults:
  - override /prior: gmm
samples: 5
