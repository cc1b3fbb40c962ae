# @package _global_
# "CEM, 20 samples" of Figure 2: the neural-network policy refit to the elite samples.
defaults:
  - override /algo: cem_nn
  - override /prior: none
samples: 20
