"""Seeds in parallel (joblib), checkpoints, resume, progress and summaries (design.md 5, 7, 8).

``run(cfg)`` validates the config, builds the task once (bad task configs fail before any work),
opens the MLflow parent run and one child run per seed in this process, launches the seeds in
joblib worker processes (serially inside a parallel Hydra multirun job: one level of
parallelism), aggregates the finished seeds on the parent and prints a summary.

Iterations are numbered 1..K everywhere (MLflow step, ``curves.csv``, artifact names). Each
iteration a seed first writes its resume state (algorithm state + the curve so far, a
``gpsexp.checkpoint`` file: data, no pickle) into one of two alternating slots
(``checkpoints/state_a.ckpt`` after odd iterations, ``state_b.ckpt`` after even ones), then logs the
metrics. A kill at any point (even halfway through writing a slot) leaves the other slot intact,
and every logged step is covered by a readable checkpoint; ``resume=true`` continues in the same
MLflow runs, with no iteration lost or duplicated, and never silently restarts a run that has
logged steps: without a readable checkpoint for them that seed stops with one line.

The package's face is the names below; the modules' own (``runner.launch``, ``runner.seed``,
``runner.resume``, ``runner.summary``, ``runner.signals``, ``runner.context``, ``runner.common``)
are imported from them.

Progress lines go through the ``gpsexp`` logger (Hydra: console and ``gpsexp.log``); worker
processes send theirs to the launcher through a queue. Ctrl-C marks the parent and every
unfinished seed run KILLED and prints the command that resumes the launch.
"""
from gpsexp.runner.common import RESULT_FILE, STATE_SLOTS, SeedResult
from gpsexp.runner.launch import objective, run
from gpsexp.runner.resume import config_hash, resume_command
from gpsexp.runner.seed import run_seed
from gpsexp.runner.summary import MultirunSummary, aggregate, progress_line, summary_lines

__all__ = ["run", "run_seed", "SeedResult", "objective", "config_hash", "resume_command", "aggregate",
           "progress_line", "summary_lines", "MultirunSummary", "STATE_SLOTS", "RESULT_FILE"]
