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

Progress lines go through the ``gpsexp`` logger (Hydra: console and ``gpsexp.log``); worker
processes send theirs to the launcher through a queue. Ctrl-C marks the parent and every
unfinished seed run KILLED and prints the command that resumes the launch.
"""
from gpsexp.runner.common import (  # noqa: F401
    RESULT_FILE, ResumeError, STATE_SLOTS, SWEEP_FILE, SeedResult, _HASH_EXCLUDE, _QUIET_LOGGERS,
    _RUN_CONTROL, _STATE_FORMAT, _TERMINAL, _limit_threads, _one_line, log,
)
from gpsexp.runner.context import (  # noqa: F401
    _hydra_cfg, _in_multirun, _in_parallel_multirun, _job_label, _override_key, _prog,
)
from gpsexp.runner.resume import (  # noqa: F401
    _HASH_DERIVED, _HASH_NEUTRAL, _children, _find_resumable, _read_state, _restore, _resume_hint,
    _state_bytes, _sync_history, _without, config_hash, config_hashes, resume_command,
)
from gpsexp.runner.seed import (  # noqa: F401
    _iterations, _log_models, _record_failure, _render, _uses_network, _warm_up, run_seed, warm_up,
)
from gpsexp.runner.signals import (  # noqa: F401
    Terminated, _ignore_interrupts, _interrupted, _on_sigterm, _raise_terminated, _stop_workers,
)
from gpsexp.runner.summary import (  # noqa: F401
    MULTIRUN_FAILED, MultirunSummary, _Callback, _ToLogger, _aggregate_parent, _curve,
    _ensure_console, _final_stats, _print_summary, _quiet_third_party, _worker_logging,
    _write_job_result, _write_result, aggregate, mean_std, progress_line, summary_lines,
    summary_table, write_job_error,
)
from gpsexp.runner.launch import (  # noqa: F401
    _Launch, _build_check, _finish, _finished_earlier, _label_metric, _launch, _open, _open_runs,
    _status, objective, objective_metric, run, seed_workers,
)

from gpsexp.tasks import make_task  # noqa: E402, F401  (the task builder the launch uses)

__all__ = ["run", "run_seed", "SeedResult", "config_hash", "aggregate", "progress_line", "resume_command",
           "MultirunSummary", "STATE_SLOTS", "RESULT_FILE"]
