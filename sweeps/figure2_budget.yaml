# Figure 2 (budget): the grid of figure2.yaml cut to about an hour on 2 cores: 2 seeds, at most
# 8 iterations and 2000 rollouts per seed, our method with the GMM prior only (algo=gps and
# algo=mdgps). The report's title says "budget" (tag sweep=figure2_budget).
#   gpsexp -m --config-dir sweeps --config-name figure2_budget
#   gpsexp-report --figure 2
defaults:
  - config
  - _self_

seeds: 2
iterations: 8
max_samples: 2000
render_every: 5
tags: {figure: "2", sweep: figure2_budget}

hydra:
  sweep:
    dir: ${output_root}/multirun/figure2_budget
  sweeper:
    params:
      task: peg2d_holes,peg3d_holes,swimmer,walker
      +preset: mdgps_gmm5,gps_gmm5,rwr_nn20,rwr_nn100,cem_nn20,cem_nn100
