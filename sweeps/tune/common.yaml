# @package _global_
# What every sweeps/tune_*.yaml shares (Issue 11, "fair baselines"): the same budget per trial,
# 2 seeds and 300 samples per seed (max_samples), with the preset's samples per iteration; the
# objective is the mean final task metric over the seeds (negated for the swimmer's distance: the
# sweeper minimizes; gpsexp.runner.objective). 8 trials, one after the other (each trial's seeds
# run in parallel). The sampler is TPE with a fixed seed, but 8 trials are fewer than its
# n_startup_trials (10, Optuna's default, kept explicit below), so every trial is a seeded random
# draw from the search space: the same 8 values on every task, a random grid. More trials
# (hydra.sweeper.n_trials=20) let TPE's model choose the later ones. The best value and parameters:
# <sweep dir>/optimization_results.yaml; every trial is an MLflow launch tagged sweep=tune (kept out
# of the figures: figure=none).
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
      n_startup_trials: 10
