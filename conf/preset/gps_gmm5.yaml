# @package _global_
# "Ours (GMM, 5 samples)" of Figure 2, the paper's guided policy search (Algorithm 1, dual step alpha = 10).
defaults:
  - gps_dual
  - override /algo: gps
  - override /prior: gmm
samples: 5
algo:
  alpha: 10.0   # the paper's dual step (Figure 2 reproduces the paper's GPS); gps_dual's is 0.01, the algo=gps default 0
  policy: {clock: 0}   # the paper's stationary network
