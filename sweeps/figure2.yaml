# Figure 2 (full): the neural-network policy on 2D and 3D insertion with 4 training and 4 test
# holes, swimming and walking (from the demonstration); our method (algo=gps, the paper's
# Algorithm 1, and algo=mdgps, mirror descent GPS, beyond the paper; GMM prior + 5 samples and
# no prior + 20 per condition, the walker 40) against RWR and CEM refitting the same network (20 and 100
# samples per condition); 3 seeds.
#   gpsexp -m --config-dir sweeps --config-name figure2
#   gpsexp-report --figure 2
# Without a prior ours takes the paper's samples per iteration of each task (presets gps_none and
# mdgps_none: 20, the walker 40, from task.samples_defaults); with 20 the walker's dynamics fit
# diverges and every seed fails.
# A seed stops at `iterations` or when `max_samples` rollouts (all conditions) are reached.
defaults:
  - config
  - _self_

seeds: 3
iterations: 50
max_samples: 4000
render_every: 10
tags: {figure: "2", sweep: figure2}

hydra:
  sweep:
    dir: ${output_root}/multirun/figure2
  sweeper:
    params:
      task: peg2d_holes,peg3d_holes,swimmer,walker
      +preset: gps_gmm5,gps_none,mdgps_gmm5,mdgps_none,rwr_nn20,rwr_nn100,cem_nn20,cem_nn100
