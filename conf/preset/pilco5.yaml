# @package _global_
# "PILCO, 5 samples" of Figure 1 (its own GP model: the prior group is unused; refuses the octopus).
defaults:
  - override /algo: pilco
  - override /prior: none
samples: 5
iterations: 8   # 12-24 min per iteration on 2 cores (the paper: about 50 min)
