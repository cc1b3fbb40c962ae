# Figure 1 (full): time-varying linear-Gaussian controllers on the four tasks; our method
# (algo=lqr: GMM prior + 5 samples, no prior + 20) against REPS (20, 100), REPS (20 + 500),
# RWR (20, 100), CEM (20, 100), PILCO (5) and iLQG with the true model; 3 seeds.
#   gpsexp -m --config-dir sweeps --config-name figure1
#   gpsexp-report --figure 1
# Each +preset (conf/preset/*.yaml) sets algo, prior and samples (PILCO and iLQG also their own
# iterations and seeds). A seed stops at `iterations` or when `max_samples` rollouts are reached,
# whichever comes first. PILCO on the octopus is refused (listed as REFUSED in the summary).
# Started again with resume=true, the sweep skips the jobs that finished and resumes the others.
# Expect about half a day on 2 cores: PILCO alone is 8 iterations x 12 (peg2d, swimmer) or 32
# (peg3d) CPU min per seed, about 23 CPU hours (benchmarks/bench_pilco.py); the rest about 20 min (n_jobs=3).
defaults:
  - config
  - _self_

seeds: 3
iterations: 60
max_samples: 3000
render_every: 10
tags: {figure: "1", sweep: figure1}

hydra:
  sweep:
    dir: ${output_root}/multirun/figure1
  sweeper:
    params:
      task: peg2d,peg3d,octopus,swimmer
      +preset: gmm5,none20,reps20,reps100,reps_pseudo,rwr20,rwr100,cem20,cem100,pilco5,ilqg
