# @package _global_
# "Ours, MDGPS (GMM, 5 samples)": mirror descent GPS (beyond the paper; see README).
defaults:
  - override /algo: mdgps
  - override /prior: gmm
samples: 5
