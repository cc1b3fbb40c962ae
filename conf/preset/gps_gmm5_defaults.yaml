# @package _global_
# algo=gps with its defaults (a fixed policy weight, the controllers' gains at perturbed states, a 2x256
# network with the clock as input), the GMM prior and 5 samples per condition (gps_gmm5 is the paper's GPS).
defaults:
  - override /algo: gps
  - override /prior: gmm
samples: 5
