# @package _global_
# "PILCO, 5 samples" of Figure 1 (its own GP model: the prior group is unused; refuses the octopus).
defaults:
  - override /algo: pilco
  - override /prior: none
samples: 5
iterations: 8   # 12 (peg2d, swimmer) or 32 (peg3d) CPU min per iteration at the default gp_points=100
                # (benchmarks/bench_pilco.py; the paper: about 50 min)
