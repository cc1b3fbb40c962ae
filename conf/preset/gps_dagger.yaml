# @package _global_
# algo=gps with DAgger: 5 rollouts of the network per condition and iteration, their states kept
# for 3 iterations and labelled by the controllers' law at the clock; GMM prior, 5 samples per condition.
defaults:
  - gps_dual
  - override /algo: gps
  - override /prior: gmm
samples: 5
algo:
  dagger: {samples: 5}
  policy: {clock: 0}   # stationary, as measured (algo.policy.clock=4 adds the clock)
