# @package _global_
# "Ours (GMM, 5 samples)" of Figure 2, the paper's guided policy search (Algorithm 1, dual step alpha = 10).
defaults:
  - override /algo: gps
  - override /prior: gmm
samples: 5
