"""The generic MuJoCo task, configured entirely from YAML (``conf/task/*.yaml``).

``MujocoTask`` combines the simulation (``tasks.simulation.MujocoSimulation``: the model and its
stepping) and the objective (``tasks.objective.MujocoObjective``: cost, metric, conditions,
observation, initial controller) behind the Task protocol (``tasks.protocol``). Its settings and
their defaults are the schema's (``gpsexp.schema.TaskConfig``); ``make_task`` builds it.
"""
from __future__ import annotations

from gpsexp.tasks.objective import DATA, MujocoObjective, load_controller_file, resolve_data_file
from gpsexp.tasks.protocol import Condition, SimulationError, Task
from gpsexp.tasks.simulation import ASSETS, MujocoSimulation, Physics

__all__ = ["Task", "Condition", "Physics", "MujocoTask", "SimulationError", "ASSETS", "DATA",
           "load_controller_file", "resolve_data_file"]


class MujocoTask(MujocoObjective, MujocoSimulation):
    """A MuJoCo task built from an MJCF model and the task config (``conf/task/*.yaml``).

    Args:
        name: task name (for logs).
        model: MJCF file name in ``gpsexp/tasks/assets`` or an absolute path, or an MJCF string
            (starting with '<').
        T: time steps per rollout; dt: control period in seconds (a multiple of the model timestep).
        cost: list of cost term specs (``tasks.costs.build_term``).
        metric: {"type": min_distance|final_distance|displacement|upright_displacement,
            "index": state index (displacements), "name": the logged metric name}; for
            upright_displacement also "fall": {"height_index", "height_offset", "min_height",
            "tilt_index", "max_tilt", "fallen_value"}: a rollout has fallen when at some step
            x[height_index] + height_offset < min_height or |x[tilt_index]| > max_tilt (either
            check may be left out); its metric is then fallen_value instead of its displacement
            (see ``fallen`` and ``metric_extras``).
        point: {"sites": [site names]}: the end effector, the mean of these sites.
        target_site: site whose world position (per condition) is the cost target p*.
        conditions, test_conditions: lists of {"qpos": [...], "qvel": [...], "body_pos": {...},
            "site_pos": {...}, "geom_pos": {...}} (all keys optional).
        init: initial controller {"kp", "kd", "var", "u0", "gravity_comp"}: a PD controller that
            holds the initial pose, with covariance var * I; or {"from": file, "var": optional}:
            a saved linear-Gaussian controller (a demonstration .npz with K, k, cov, or a gpsexp
            checkpoint whose "ctrl" lists one per condition, e.g. an algo=ilqg artifact), the
            file looked up as given, then in ``gpsexp/data``; var, if given, replaces its
            covariance by var * I (see ``load_controller``).
        obs_indices: state indices the policy may observe (None: the whole state).
        render: {"width", "height", "camera", "path_width"} for ``render``.
        demo: settings of ``gpsexp-demo`` for this task (read by :mod:`gpsexp.demo`, unused here).
        algo_defaults: {algo name: {key: value}}: this task's defaults for an algorithm's keys,
            read by that algorithm's config through an interpolation (e.g. ``schema.algos.ILQGConfig``
            ``init_noise: ${oc.select:task.algo_defaults.ilqg.init_noise,0.0}``); unused here.
        prior_defaults: {prior name: {key: value}}: the same for a prior's keys (e.g.
            ``schema.priors.GMMPriorConfig`` ``stride: ${oc.select:task.prior_defaults.gmm.stride,1}``);
            unused here.
        samples_defaults: {prior name: samples per iteration}: the paper's sample count of this
            task for presets that take it (``conf/preset/gps_none.yaml`` ``samples:
            ${oc.select:task.samples_defaults.none,20}``: the walker's 40); unused here.
        actions: which actions samples report for the dynamics fit and the cost: "commanded"
            (what the controller output) or "applied" (clamped to the actuators' ctrlrange by
            MuJoCo); see ``gpsexp.sampling``.
    """

    def __init__(self, name: str, model, T: int, dt: float, cost: list, metric: dict, point: dict | None,
                 target_site: str | None, conditions: list, test_conditions: list, init: dict,
                 obs_indices: list | None, render: dict, actions: str, demo: dict, algo_defaults: dict,
                 prior_defaults: dict, samples_defaults: dict):
        self.demo_cfg = dict(demo or {})
        self._init_simulation(name, model, T, dt, render)
        self._init_objective(cost, metric, point, target_site, obs_indices, init, conditions, test_conditions,
                             actions)
