# Figure 1, our method: trajectory optimization (algo=lqr) on the four tasks, with the GMM prior
# and 5 samples per iteration, and without a prior with 20 samples; 3 seeds each.
#   gpsexp -m --config-dir sweeps --config-name figure1
#   gpsexp-report                      # draws outputs/figures/<task>.png from the MLflow runs
# The baselines of Figure 1 (REPS, RWR, CEM, PILCO, iLQG) join this grid as their algo configs land.
defaults:
  - config
  - _self_

seeds: 3
iterations: 40
render_every: 10

hydra:
  sweeper:
    params:
      task: peg2d,peg3d,octopus,swimmer
      +preset: gmm5,none20
