"""The ``task=`` group's schema: a MuJoCo task (``gpsexp.tasks.MujocoTask``) from its model and
its settings. A task's YAML (``conf/task/*.yaml``) gives what the task is: its model, horizon,
costs, metric, conditions and initial controller; the defaults of everything else are here.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Dict, List, Optional

from gpsexp.schema.fields import MISSING

from gpsexp import checks as c
from gpsexp.schema.fields import opt

__all__ = ["TaskConfig", "ACTIONS", "METRIC_TYPES", "MAXIMIZED_METRIC_TYPES"]

ACTIONS = ("commanded", "applied")
METRIC_TYPES = ("min_distance", "final_distance", "displacement", "upright_displacement")
# metric types whose value is maximized (distances travelled); the others are distances to a target,
# minimized (Task.metric_goal; the report reads the logged task.metric.type)
MAXIMIZED_METRIC_TYPES = ("displacement", "upright_displacement")


@dataclass
class TaskConfig:
    """A MuJoCo task (Appendix B): the model, T steps of dt seconds, cost terms, metric, conditions."""

    _target_: str = "gpsexp.tasks.MujocoTask"
    name: str = opt(MISSING, "the task's name (MLflow tag task)")
    model: Any = opt(MISSING, "MJCF file in gpsexp/tasks/assets (or a path), or {_target_: builder, ...} "
                              "returning MJCF (the octopus arm)")
    T: int = opt(MISSING, "time steps per rollout", c.integer_at_least(2))
    dt: float = opt(MISSING, "control period in seconds (a multiple of the model timestep)", c.positive)
    cost: List[Any] = opt(MISSING, "cost terms: {type: action, wu}, {type: point_l12, wp, alpha}, "
                                   "{type: state_target, index, target, weight}", c.nonempty())
    metric: Dict[str, Any] = opt(MISSING, "{type: min_distance | final_distance | displacement | "
                                          "upright_displacement, name, index, success, stall_margin, fall}")
    point: Optional[Dict[str, Any]] = opt(None, "{sites: [...]}: the end effector, the mean of these sites")
    target_site: Optional[str] = opt(None, "site whose world position (per condition) is the target p*")
    conditions: List[Any] = opt(MISSING, "training conditions: {qpos, qvel, body_pos, site_pos, geom_pos}",
                                c.nonempty("a non-empty list of conditions"))
    test_conditions: List[Any] = opt([], "held-out conditions of the same form")
    init: Dict[str, Any] = opt({}, "initial controller: {kp, kd, var, u0, gravity_comp} (a PD hold) or "
                                   "{from: file, var}")
    obs_indices: Optional[List[int]] = opt(None, "state indices a policy observes (null: the whole state)",
                                           c.optional(c.each(c.nonnegative_int, min_len=1)))
    render: Dict[str, Any] = opt({}, "{width, height, camera, path_width} of the renders")
    actions: str = opt("applied", "actions the dynamics fit and the cost see: commanded or applied (clamped "
                                  "to the actuator range)", c.one_of(*ACTIONS))
    demo: Dict[str, Any] = opt({}, "settings of gpsexp-demo for this task")
    algo_defaults: Dict[str, Any] = opt({}, "{algo: {key: value}}: this task's defaults of an algorithm's keys "
                                            "that read them (algo.init_noise of ilqg)")
    prior_defaults: Dict[str, Any] = opt({}, "{prior: {key: value}}: the same for a prior (prior.stride of gmm)")
    samples_defaults: Dict[str, Any] = opt({}, "{prior: samples}: the paper's sample count of this task for "
                                               "presets that read it (the walker's 40 without a prior)")
