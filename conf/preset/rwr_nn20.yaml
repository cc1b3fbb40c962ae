# @package _global_
# "RWR, 20 samples" of Figure 2: the neural-network policy refit by weighted maximum likelihood.
defaults:
  - override /algo: rwr_nn
  - override /prior: none
samples: 20
