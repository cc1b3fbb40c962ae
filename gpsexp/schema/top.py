"""The top level of the ``gpsexp`` config: the experiment's size, where it is logged, how it runs."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Dict, Optional

from gpsexp.schema.fields import MISSING

from gpsexp import checks as c
from gpsexp.schema.fields import opt
from gpsexp.schema.tasks import TaskConfig

__all__ = ["Config", "OBJECTIVES", "objective_key"]

OBJECTIVES = ("task", "policy")  # ``objective``: what a tuning sweep minimizes


def objective_key(metric: str, which: str, has_test: bool) -> str:
    """The logged key a tuning sweep's ``objective`` reads for a task metric ``metric``: "task",
    the samples' ``metric``; "policy", the noise-free policy's on the held-out conditions
    (``test_<metric>``) when there are some (``has_test``), else on the training ones
    (``policy_<metric>``)."""
    if which not in OBJECTIVES:
        raise ValueError(f"objective={which!r} is not allowed; allowed: {', '.join(OBJECTIVES)}")
    if which == "task":
        return metric
    return f"{'test' if has_test else 'policy'}_{metric}"


def _resume(v):
    return None if isinstance(v, bool) or (isinstance(v, str) and v.strip()) else "true, false or a parent run id"


_resume.allowed = "true, false or a parent run id"


def _uri(v):
    return None if v is None or (isinstance(v, str) and v.strip()) else "null or a URI"


_uri.allowed = "null or a URI"


@dataclass
class Config:
    """One experiment: one task x one algorithm x one prior, several seeds."""

    samples: int = opt(5, "real rollouts per iteration and condition", c.positive_int)
    seeds: int = opt(3, "independent runs, launched in parallel (joblib processes)", c.positive_int)
    seed: int = opt(0, "first seed; the seeds are seed, seed + 1, ...", c.nonnegative_int)
    iterations: int = opt(20, "algorithm iterations per seed", c.positive_int)
    max_samples: Optional[int] = opt(None, "also stop a seed once its cumulative samples reach this (null: "
                                           "never)", c.optional(c.positive_int))
    experiment: str = opt("gpsexp", "MLflow experiment name")
    tracking_uri: Optional[str] = opt(None, "MLflow store (null: $MLFLOW_TRACKING_URI, else "
                                            "sqlite:///<output_root>/mlflow.db)", _uri)
    output_root: str = opt("outputs", "folder of the runs' outputs and the default store")
    n_jobs: Optional[int] = opt(None, "parallel seed workers (null: min(seeds, CPUs))", c.optional(c.positive_int))
    resume: Any = opt(False, "true: continue the latest unfinished run of this config; or a parent run id",
                      _resume)
    render_every: int = opt(5, "PNG of the last time step every k iterations (and at the last); 0: never",
                            c.nonnegative_int)
    video_every: int = opt(0, "GIF of the noise-free rollouts every k iterations (and at the last); 0: never",
                           c.nonnegative_int)
    video_stride: Optional[int] = opt(None, "a frame every k control steps (null: about 100 frames)",
                                      c.optional(c.positive_int))
    stall_iterations: int = opt(10, "a policy run warns when its policy's metric has not improved by the "
                                    "task's metric.stall_margin in this many iterations; 0: never",
                                c.nonnegative_int)
    checkpoint_every: int = opt(1, "controller checkpoint artifact every k iterations (resume state: every "
                                   "iteration)", c.nonnegative_int)
    checkpoint_keep_every: int = opt(10, "of the older checkpoints keep those of every k-th iteration (the latest "
                                         "is always kept); 0: keep all", c.nonnegative_int)
    tags: Dict[str, Any] = opt({}, "extra MLflow tags")
    objective: str = opt("task", "what a tuning sweep minimizes: task (the samples' metric) or policy (the "
                                 "noise-free policy, held-out conditions first)", c.one_of(*OBJECTIVES))
    task: TaskConfig = opt(MISSING, "the task (conf/task/)")
    algo: Any = opt(MISSING, "the algorithm (algo=)")
    prior: Any = opt(MISSING, "the dynamics prior (prior=)")
