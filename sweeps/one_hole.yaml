# One hole and nothing to search (docs/experiments/one_hole.md): does the network insert the peg
# wherever its controllers do? algo=gps and algo=mdgps with their defaults, the GMM prior and 5
# samples per condition, on 2D and 3D insertion with the paper's single hole; 3 seeds, 60
# iterations (the 2D target is read at iteration 40).
#   gpsexp -m --config-dir sweeps --config-name one_hole
#   python scripts/one_hole.py          # the table from the runs
defaults:
  - config
  - _self_

seeds: 3
iterations: 60
render_every: 0
tags: {study: one_hole}

hydra:
  sweep:
    dir: ${output_root}/multirun/one_hole
  sweeper:
    params:
      task: peg2d,peg3d
      +preset: gps_gmm5_defaults,mdgps_gmm5
