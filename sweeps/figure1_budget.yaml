# Figure 1 (budget): the grid of figure1.yaml cut to finish in under an hour on 2 cores:
# 2 seeds, at most 30 iterations and 600 samples per seed, no PILCO (one of its iterations takes
# 12-32 CPU min). The report's title says "budget" (tag sweep=figure1_budget).
#   gpsexp -m --config-dir sweeps --config-name figure1_budget
#   gpsexp-report --figure 1
defaults:
  - config
  - _self_

seeds: 2
iterations: 30
max_samples: 600
render_every: 10
tags: {figure: "1", sweep: figure1_budget}

hydra:
  sweep:
    dir: ${output_root}/multirun/figure1_budget
  sweeper:
    params:
      task: peg2d,peg3d,octopus,swimmer
      +preset: gmm5,none20,reps20,reps100,reps_pseudo,rwr20,rwr100,cem20,cem100,ilqg
