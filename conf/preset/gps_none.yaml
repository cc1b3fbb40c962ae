# @package _global_
# "Ours (no prior), the paper's guided policy search", with the paper's samples per iteration for the task
# (task.samples_defaults.none: 20 unless the task sets it; the walker's 40): Figure 2's grid
# (sweeps/figure2.yaml). gps_none20 is the same with 20 samples on every task.
defaults:
  - gps_dual
  - override /algo: gps
  - override /prior: none
samples: ${oc.select:task.samples_defaults.none,20}
algo:
  alpha: 10.0   # the paper's dual step (Figure 2 reproduces the paper's GPS); gps_dual's is 0.01, the algo=gps default 0
  policy: {clock: 0}   # the paper's stationary network
