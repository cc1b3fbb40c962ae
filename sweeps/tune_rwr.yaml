# Tune RWR's temperature (algo.beta, in standard deviations of the return) on one task with Optuna (Issue 11, "fair baselines"):
#   pip install -e ".[tune]"
#   gpsexp -m --config-dir sweeps --config-name tune_rwr task=peg2d
# Every tune_*.yaml spends the same budget per trial: 2 seeds, 300 samples per seed
# (max_samples), with the preset's samples per iteration; the objective is the mean final task
# metric over the seeds (negated for the swimmer's distance: the sweeper minimizes;
# gpsexp.runner.objective). TPE with a fixed seed, 8 trials, one after the other (each trial's
# seeds run in parallel). The best value and parameters: <sweep dir>/optimization_results.yaml;
# every trial is an MLflow launch tagged sweep=tune (kept out of the figures: figure=none).
defaults:
  - config
  - /preset: rwr20
  - override hydra/sweeper: optuna
  - _self_

seeds: 2
iterations: 100
max_samples: 300
render_every: 0
tags: {figure: none, sweep: tune}

hydra:
  sweep:
    dir: ${output_root}/multirun/tune/${task.name}-${algo.name}
  sweeper:
    direction: minimize
    study_name: tune-${task.name}-${algo.name}
    n_trials: 8
    n_jobs: 1
    sampler:
      _target_: optuna.samplers.TPESampler
      seed: 0
    params:
      algo.beta: tag(log, interval(0.1, 10.0))
