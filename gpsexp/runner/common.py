"""What every part of a launch shares: the gpsexp logger, a seed's result, run constants and one-line errors."""
from __future__ import annotations

import logging
import logging.handlers
import os
import sys
from dataclasses import dataclass, field


QUIET_LOGGERS = ("OpenGL", "absl")  # third-party INFO lines (OpenGL_accelerate, MUJOCO_GL) at import


def quiet_third_party() -> None:
    """The third-party loggers of ``QUIET_LOGGERS`` at WARNING (at import, before gpsexp.tasks loads
    them, and again after Hydra configures logging)."""
    for name in QUIET_LOGGERS:
        logging.getLogger(name).setLevel(logging.WARNING)


quiet_third_party()


log = logging.getLogger("gpsexp")
STATE_SLOTS = ("checkpoints/state_a.ckpt", "checkpoints/state_b.ckpt")  # odd / even iterations
RESULT_FILE = "gpsexp_result.json"  # one-line JSON result in a Hydra job directory
SWEEP_FILE = "gpsexp_sweep.json"    # the swept keys of a multirun, in its sweep directory
STATE_FORMAT = "gpsexp-run-state"
HASH_EXCLUDE = ("resume", "n_jobs", "iterations", "max_samples", "tags", "render_every", "checkpoint_every",
                "checkpoint_keep_every",
                 "objective", "stall_iterations", "video_every", "video_stride")
RUN_CONTROL = HASH_EXCLUDE + ("output_root", "tracking_uri", "experiment")
TERMINAL = ("FINISHED", "FAILED", "KILLED")


@dataclass
class SeedResult:
    seed: int
    run_id: str
    status: str
    rows: list = field(default_factory=list)  # rows[i]: the metrics of iteration i + 1
    error: str | None = None
    metric: str = ""  # the task's metric name and its better direction ("min" / "max"), set by run()
    goal: str = "min"


class ResumeError(RuntimeError):
    """A seed run cannot be continued from its checkpoints (one-line message)."""


def limit_threads() -> None:
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = "1"
    try:
        from threadpoolctl import threadpool_limits

        threadpool_limits(1)
    except ImportError:  # pragma: no cover
        pass
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(1)


from gpsexp.checks import one_line  # noqa: E402  (one definition: gpsexp.checks)
