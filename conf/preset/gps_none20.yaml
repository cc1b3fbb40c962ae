# @package _global_
# "Ours (no prior, 20 samples)" of Figure 2, the paper's guided policy search.
defaults:
  - gps_dual
  - override /algo: gps
  - override /prior: none
samples: 20
algo:
  alpha: 10.0   # the paper's dual step (Figure 2 reproduces the paper's GPS); gps_dual's is 0.01, the algo=gps default 0
  policy: {clock: 0}   # the paper's stationary network
