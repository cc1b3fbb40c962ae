# gpsexp: one experiment = one task x one algorithm x one prior, several seeds.
# Override anything on the command line: gpsexp task=peg2d algo=lqr prior=gmm samples=5 seeds=3
defaults:
  - task: peg2d
  - algo: lqr
  - prior: gmm
  - _self_

samples: 5          # real rollouts per iteration and condition
seeds: 3            # independent runs, launched in parallel (joblib processes)
seed: 0             # first seed; seeds are seed, seed+1, ...
iterations: 20      # algorithm iterations per seed
max_samples: null   # also stop a seed once its cumulative samples (the `samples` metric) reach this; null: never
experiment: gpsexp  # MLflow experiment name
tracking_uri: null  # null: $MLFLOW_TRACKING_URI, else sqlite:///<output_root>/mlflow.db
output_root: outputs
n_jobs: null        # parallel seed workers; null: min(seeds, CPU count); an integer: that many (at most seeds)
resume: false       # true: continue the latest unfinished run of this config; or a parent run id
render_every: 5     # PNG of the last time step every k iterations (and at the last); 0: never
video_every: 0      # animated GIF of the noise-free rollouts every k iterations (and at the last): a policy
                    # run's policy on the train and test conditions, else the controllers; 0: never
video_stride: null  # a frame every k control steps; null: about 100 frames per rollout
stall_iterations: 10 # a policy run warns (once per seed, and in the summary) when its policy's metric has not
                     # improved by the task's metric.stall_margin in this many iterations; 0: never
checkpoint_every: 1 # controller checkpoint artifact every k iterations (resume state: every iteration)
tags: {}            # extra MLflow tags
objective: task     # what a tuning sweep (sweeps/tune_*.yaml) minimizes: task (the samples' task metric) or
                    # policy (the noise-free policy on the held-out conditions, else the training ones)

hydra:
  run:
    dir: ${output_root}/hydra/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: ${output_root}/multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}
  callbacks:
    mlflow_store:
      _target_: gpsexp.tracking.StoreInitCallback
    summary:  # one table over all jobs at the end of a multirun
      _target_: gpsexp.runner.MultirunSummary
  job_logging:  # progress lines plain on the console, time-stamped in <run dir>/gpsexp.log
    formatters:
      plain:
        format: '%(message)s'
      stamped:
        format: '[%(asctime)s][%(name)s][%(levelname)s] %(message)s'
    handlers:
      console:
        formatter: plain
      file:
        formatter: stamped
    loggers:
      OpenGL:
        level: WARNING
      absl:
        level: WARNING
  job:
    name: gpsexp
    chdir: false
  help:
    header: |-
      gpsexp: guided policy search under unknown dynamics (Levine & Abbeel, NIPS 2014).
        gpsexp task=peg2d algo=lqr prior=gmm samples=5 seeds=3 iterations=20
        gpsexp -m --config-dir sweeps --config-name figure1     # the Figure 1 grid
      Results go to MLflow (default sqlite:///outputs/mlflow.db; browse with mlflow ui).
