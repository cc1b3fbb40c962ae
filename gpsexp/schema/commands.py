"""The keys of the other commands: ``gpsexp-eval``, ``gpsexp-report`` and ``gpsexp-demo`` take
``key=value`` as ``gpsexp`` does (``gpsexp.commandline``); their defaults, meanings and checks live
here, and each command's ``--help`` prints them."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Dict, List, Optional

from gpsexp import checks as c
from gpsexp.schema.fields import MISSING, opt

__all__ = ["EvalConfig", "ReportConfig", "DemoConfig", "FIGURE_CHOICES", "YSCALES"]

FIGURE_CHOICES = ("1", "2", "tasks", "tuning", "all")
YSCALES = ("auto", "log", "linear")


def _text(what: str):
    fn = lambda v: None if isinstance(v, str) and v.strip() else what  # noqa: E731
    fn.allowed = what
    return fn


def _threshold(v):
    ok = isinstance(v, str) and "=" in v and v.split("=", 1)[0] and _is_float(v.split("=", 1)[1])
    return None if ok else "[task:]metric=value, e.g. target_distance=0.05"


_threshold.allowed = "[task:]metric=value, e.g. target_distance=0.05"


def _is_float(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


@dataclass
class EvalConfig:
    """gpsexp-eval: a trained policy (or a run's controllers) on any conditions, logged to MLflow."""

    run: str = opt(MISSING, "the run: a seed run id, runs:/<id>/policy or models:/<name>/<version>",
                   _text("a run id or a model URI"))
    iteration: Optional[int] = opt(None, "the checkpoint of this iteration (null: the last; a run keeps its "
                                         "latest and every checkpoint_keep_every-th)", c.optional(c.positive_int))
    rollouts: int = opt(0, "noisy rollouts per condition (besides the noise-free one)", c.nonnegative_int)
    seed: int = opt(0, "seed of the rollouts' noise", c.nonnegative_int)
    target: Any = opt(None, "[x,y,z] or [[x,y,z],...]: test conditions with the target moved (on the hole "
                            "tasks: holes in no config)")
    video: bool = opt(True, "an animated GIF per condition", c.boolean)
    video_stride: Optional[int] = opt(None, "a frame every k control steps (null: about 100 frames)",
                                      c.optional(c.positive_int))
    tracking_uri: Optional[str] = opt(None, "the MLflow store (null: $MLFLOW_TRACKING_URI, else "
                                            "sqlite:///<output_root>/mlflow.db)")
    output_root: str = opt("outputs", "folder of the default store")


@dataclass
class ReportConfig:
    """gpsexp-report: Figures 1 and 2 of the paper, per-task curves and tables from the MLflow runs."""

    figure: List[str] = opt(["all"], "what to draw: 1, 2 (the paper's figures and tables), tasks (a figure per "
                                     "task and summary.csv), tuning (the tuning studies' table), all (1, 2, tasks)",
                            c.each(c.one_of(*FIGURE_CHOICES), 1))
    experiment: str = opt("gpsexp", "the MLflow experiment")
    task: List[str] = opt([], "only these tasks ([] : all)")
    run: List[str] = opt([], "draw these launches (parent run ids) for their configurations")
    out: str = opt("outputs/figures", "folder of the figures and tables")
    output_root: Optional[str] = opt(None, "read the SQLite store <output_root>/mlflow.db (null: "
                                           "$MLFLOW_TRACKING_URI, else outputs)")
    tracking_uri: Optional[str] = opt(None, "the store's URI (wins over output_root)")
    yscale: str = opt("auto", "auto: log when a minimized metric spans many decades", c.one_of(*YSCALES))
    threshold: List[str] = opt([], "success thresholds, [task:]metric=value each", c.each(_threshold))
    log: bool = opt(True, "log the report as a run (tag gpsexp.role=report) in the experiment", c.boolean)


@dataclass
class DemoConfig:
    """gpsexp-demo: a demonstration made with the known model (the walker's), saved as a .npz."""

    task: str = opt("walker", "the task (its config's demo: section gives its defaults)")
    out: Optional[str] = opt(None, "the file (null: gpsexp/data/<task>_demo.npz)")
    horizon: int = opt(50, "planning horizon, control steps", c.positive_int)
    replan: int = opt(2, "replan every this many control steps", c.positive_int)
    iters: int = opt(1, "iLQG iterations per replan", c.positive_int)
    init_iters: int = opt(10, "iLQG iterations of the first plan", c.positive_int)
    mu: float = opt(1e-3, "the planner's Levenberg-Marquardt regularization", c.nonnegative)
    w_pitch: float = opt(0.0, "pitch penalty 1/2 w x[pitch_index]^2 in the planner's cost", c.nonnegative)
    pitch_index: int = opt(2, "state index of the pitch", c.nonnegative_int)
    plan_substeps: int = opt(0, "physics steps per control step in the planner (0: the plant's)",
                             c.nonnegative_int)
    refine: int = opt(0, "full-horizon iLQG iterations after planning", c.nonnegative_int)
    var: float = opt(1e-4, "covariance var * I of the saved controller", c.positive)
    nominal: Optional[str] = opt(None, "restabilize the nominal of this saved demonstration (needs track=1)")
    track: int = opt(0, "1: ship a full-horizon TVLQR tracking controller; 0: the planner's executed law",
                     c.one_of(0, 1))
    lin_eps: float = opt(1e-6, "finite-difference step of the tracking linearization", c.positive)
    q_pos: float = opt(1.0, "tracking weight on the joint angles", c.nonnegative)
    q_vel: float = opt(0.1, "tracking weight on the velocities", c.nonnegative)
    q_height: float = opt(1.0, "tracking weight on the torso height", c.nonnegative)
    q_pitch: float = opt(1.0, "tracking weight on the pitch", c.nonnegative)
    q_x: float = opt(0.0, "tracking weight on the forward position", c.nonnegative)
    r: float = opt(1.0, "tracking weight on the action", c.positive)
    height_index: int = opt(0, "state index of the torso height", c.nonnegative_int)
    x_index: int = opt(1, "state index of the forward position", c.nonnegative_int)
    check_n: int = opt(0, "noisy rollouts per covariance of the robustness check (0: none)", c.nonnegative_int)
    check_seed: int = opt(0, "seed of the robustness check", c.nonnegative_int)
    tune: int = opt(0, "random settings of the tracking weights to search (0: none; needs track=1)",
                    c.nonnegative_int)
    tune_seed: int = opt(1, "seed of the search's rollouts", c.nonnegative_int)
    tune_n: int = opt(60, "noisy rollouts that score each setting", c.positive_int)
    plan: Dict[str, float] = opt({}, "edits of the planner's cost: plan.<path>=value (e.g. plan.cost.1.target=1.0)")
    init: Optional[Dict[str, Any]] = opt(None, "the controller the planner starts from (the task's demo.init)")

    def cross_checks(self):
        if self.replan >= self.horizon:
            yield "replan", f"{self.replan} must be below horizon={self.horizon}"
