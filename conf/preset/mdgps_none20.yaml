# @package _global_
# "Ours, MDGPS (no prior, 20 samples)": mirror descent GPS (beyond the paper; see README).
defaults:
  - override /algo: mdgps
  - override /prior: none
samples: 20
