"""A Hydra launcher that runs each multirun job as a Ray task (``hydra/launcher=ray``); see
ray_launcher.py and docs/cluster.md."""
