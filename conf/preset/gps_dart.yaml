# @package _global_
# algo=gps with DART: 5 extra rollouts per condition and iteration, their noise widened by the
# network's measured error (scale 1), labelled by K_t x + k_t; GMM prior, 5 samples per condition.
defaults:
  - gps_dual
  - override /algo: gps
  - override /prior: gmm
samples: 5
algo:
  dart: {scale: 1.0, samples: 5}
  policy: {clock: 0}   # stationary, as measured (algo.policy.clock=4 adds the clock)
