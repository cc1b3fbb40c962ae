# @package _global_
# algo=gps with a fixed policy weight lambda = lambda0 (no dual step, alpha = 0) and the paper's network
# (gps_dual's): the setting that learned in our measurements, where the paper's alpha = 10 stalls the
# trajectories (README, GPS results). Use: gpsexp algo=gps +preset=gps_fixed_lambda
defaults:
  - gps_dual
  - override /algo: gps
algo:
  alpha: 0.0
  lambda0: 0.01
  policy: {clock: 0}   # stationary, as measured (algo.policy.clock=4 adds the clock)
