# @package _global_
# algo=gps with the paper's dual step alpha = 10 (Section 4: "alpha = 10 works well"); the algo=gps
# default is 0.01, with which the controllers keep moving (docs/experiments/gps_dual_rules.md).
# Use: gpsexp task=octopus algo=gps prior=gmm +preset=gps_paper
defaults:
  - gps_dual
  - override /algo: gps
algo:
  alpha: 10.0
  policy: {clock: 0}   # the paper's stationary network
