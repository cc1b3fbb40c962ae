# @package _global_
# "Ours (no prior, 20 samples)" of Figure 2, the paper's guided policy search.
defaults:
  - override /algo: gps
  - override /prior: none
samples: 20
