# The hole-spread study (docs/experiments/hole_spread.md): where does blind insertion work? GPS
# and MDGPS with their defaults, the GMM prior and 5 samples per condition, on 2D insertion with
# the 4 training and 4 test holes at +-0.012, +-0.05, +-0.1 and the paper's +-0.2 around the
# nominal slot; 3 seeds, 40 iterations (add mdgps_onpolicy to +preset for on-policy MDGPS).
#   gpsexp -m --config-dir sweeps --config-name hole_spread
#   python scripts/hole_spread.py            # the table and the figure from the runs
# One spread in 3D: the same sweep with hydra.sweeper.params.task=peg3d_holes_s05,peg3d_holes.
defaults:
  - config
  - _self_

seeds: 3
iterations: 40
render_every: 0
tags: {study: hole_spread}

hydra:
  sweep:
    dir: ${output_root}/multirun/hole_spread
  sweeper:
    params:
      task: peg2d_holes_s012,peg2d_holes_s05,peg2d_holes_s10,peg2d_holes
      +preset: gps_gmm5_defaults,mdgps_gmm5
