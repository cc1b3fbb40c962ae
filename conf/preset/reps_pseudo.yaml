# @package _global_
# "REPS (20 + 500)" of Figure 1: 20 real rollouts + 500 pseudo-rollouts from dynamics fitted without a prior.
defaults:
  - override /algo: reps_pseudo
  - override /prior: none
samples: 20
