# The S-step mechanisms (docs/experiments/one_hole.md), 3 seeds each, 40 iterations, GMM prior and
# 5 samples per condition: the reference's blind-peg MDGPS, the BADMM-like dual, DART and DAgger,
# beside algo=gps and algo=mdgps with their defaults (the best iterate is kept in every run, so
# each run also measures keeping it: policy_<metric> is the last iterate, best_policy_<metric>
# the kept one). On one hole by default; at a hole spread with
# hydra.sweeper.params.task=peg2d_holes_s05 (or peg2d_holes, the paper's).
#   gpsexp -m --config-dir sweeps --config-name mechanisms
#   python scripts/one_hole.py --tag mechanisms   # the table from the runs (--at 40)
defaults:
  - config
  - _self_

seeds: 3
iterations: 40
render_every: 0
tags: {study: mechanisms}

hydra:
  sweep:
    dir: ${output_root}/multirun/mechanisms
  sweeper:
    params:
      task: peg2d
      +preset: gps_gmm5_defaults,mdgps_gmm5,mdgps_blind_peg,gps_badmm,gps_dart,gps_dagger
