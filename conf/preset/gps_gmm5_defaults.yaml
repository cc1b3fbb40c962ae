# @package _global_
# algo=gps with its defaults (the dual step alpha = 0.01, the clock as input), the GMM prior and 5 samples per
# condition (gps_gmm5 is the paper's alpha = 10).
defaults:
  - override /algo: gps
  - override /prior: gmm
samples: 5
