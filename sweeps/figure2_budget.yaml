# Figure 2 (budget): the grid of figure2.yaml cut down for 2 cores: 2 seeds, at most 30 iterations
# and 600 rollouts (all conditions) per seed, our method with the GMM prior only (algo=gps and
# algo=mdgps). On the 4-hole tasks that is 30 iterations of ours (20 rollouts each), 8 of the
# 20-sample and 2 of the 100-sample baselines (80 / 400 rollouts each). The report's title names
# the sweep (tag sweep=figure2_budget).
#   gpsexp -m --config-dir sweeps --config-name figure2_budget
#   gpsexp-report --figure 2
defaults:
  - config
  - _self_

seeds: 2
iterations: 30
max_samples: 600
render_every: 5
tags: {figure: "2", sweep: figure2_budget}

hydra:
  sweep:
    dir: ${output_root}/multirun/figure2_budget
  sweeper:
    params:
      task: peg2d_holes,peg3d_holes,swimmer,walker
      +preset: mdgps_gmm5,gps_gmm5,rwr_nn20,rwr_nn100,cem_nn20,cem_nn100
