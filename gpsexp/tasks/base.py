"""The Task protocol and a generic MuJoCo task configured entirely from YAML.

A task (design.md section 4) exposes ``dX, dU, dO, T, dt``, ``metric_name``, ``metric_goal``,
``conditions`` (train) and ``test_conditions``, and:

* simulation: ``reset(cond) -> x0``, ``set_state(cond, x) -> x``, ``step(u) -> x`` (the condition
  of the last reset/set_state), ``linearize(cond, x, u) -> (fx, fu)`` (known-model Jacobians of
  one control step, for iLQG on the true model), ``applied_actions(U)`` (MuJoCo's clamp);
* cost and metric: ``cost(X, U, cond) -> (N, T)``, ``cost_expansion(X, U, cond, kin=None) ->
  QuadraticCost`` (analytic derivatives), ``metric(X, cond) -> (N,)``, ``evaluate(X, U, cond,
  kin=None) -> (cost, metric)`` (one kinematics pass), ``kinematics(X, cond, jacobian) -> dict``
  and ``batch_kinematics(X, cond) -> dict | None`` (the kinematics with Jacobians that the cost
  needs, or None: the sampler keeps them in the batch so that ``evaluate`` and
  ``cost_expansion`` share one pass; optional, like ``kin``);
* ``observe(X) -> obs``, ``init_controller(cond) -> LinearGaussianController`` and
  ``render(x, cond, path) -> RGB array or None``.

Design change against design.md section 4: cost, expansion and metric take the condition, because
the target (hole position) differs between conditions (Figure 2 uses 4 train and 4 test holes).

Physics per condition (task/physics separation, as in dm_control): every condition owns a
``Physics``, its own copy of the MjModel with the condition's edits applied once (body/site/geom
positions: the hole, the target), plus MjData for rollouts and a scratch MjData for kinematics,
linearization and rendering. Nothing edits a shared model, so computing the kinematics, cost or
render of one condition in the middle of another's rollout cannot move its hole. ``task.model``
is the unedited model (names, sizes, actuator ranges); simulations use ``task.physics(cond)``.

State = (qpos, qvel) for models with hinge and slide joints only (nq = nv, no activation
states). For these joints MuJoCo's tangent space of qpos is qpos itself, so the Jacobians of
``mjd_transitionFD`` (layout (dqpos, dqvel)) are in the task's state layout.
"""
from __future__ import annotations

import copy
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol, runtime_checkable

os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering; must precede the mujoco import

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from gpsexp.config import MAXIMIZED_METRIC_TYPES  # noqa: E402
from gpsexp.lingauss import LinearGaussianController, QuadraticCost, expansion_sums  # noqa: E402
from gpsexp.tasks.costs import CostTerms, build_term  # noqa: E402

ASSETS = Path(__file__).resolve().parent / "assets"

__all__ = ["Task", "Condition", "Physics", "MujocoTask", "SimulationError", "ASSETS", "ACTIONS", "DATA",
           "load_controller_file", "resolve_data_file"]


class SimulationError(RuntimeError):
    """The physics became unstable (MuJoCo reset the data after a bad acceleration)."""


@dataclass(frozen=True, eq=False)
class Condition:
    """One training or test condition: an initial state and model edits (e.g. a hole position).

    x0 (dX,) initial state; target (3,) world position of the target site under this condition
    (None when the task has no target); edits: {"body_pos"|"site_pos"|"geom_pos": {name: xyz}}.
    Conditions compare by identity (each one owns its simulator in the task).
    """

    index: int
    test: bool
    x0: np.ndarray
    target: np.ndarray | None
    edits: dict = field(default_factory=dict)

    @property
    def label(self) -> str:
        return f"{'test' if self.test else 'train'}{self.index}"


@runtime_checkable
class Task(Protocol):
    """What algorithms, samplers and the runner use of a task (see the module docstring)."""

    name: str
    dX: int
    dU: int
    dO: int
    T: int
    dt: float
    metric_name: str
    metric_goal: str  # "min" (distances) or "max" (distance travelled): the better direction
    conditions: list
    test_conditions: list

    def reset(self, cond: Condition) -> np.ndarray: ...
    def set_state(self, cond: Condition, x: np.ndarray) -> np.ndarray: ...
    def step(self, u: np.ndarray) -> np.ndarray: ...
    def linearize(self, cond: Condition, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...
    def applied_actions(self, U: np.ndarray) -> np.ndarray: ...
    def kinematics(self, X: np.ndarray, cond: Condition, jacobian: bool = True) -> dict: ...
    def cost(self, X: np.ndarray, U: np.ndarray, cond: Condition) -> np.ndarray: ...
    def cost_expansion(self, X: np.ndarray, U: np.ndarray, cond: Condition,
                       kin: dict | None = None) -> QuadraticCost: ...
    def metric(self, X: np.ndarray, cond: Condition) -> np.ndarray: ...
    def evaluate(self, X: np.ndarray, U: np.ndarray, cond: Condition,
                 kin: dict | None = None) -> tuple[np.ndarray, np.ndarray]: ...
    def observe(self, X: np.ndarray) -> np.ndarray: ...
    def init_controller(self, cond: Condition) -> LinearGaussianController: ...
    def render(self, x: np.ndarray, cond: Condition, path: np.ndarray | None = None) -> np.ndarray | None: ...


@dataclass(eq=False)
class Physics:
    """The simulator of one condition: its model (the condition's edits applied), ``data`` for
    rollouts, ``scratch`` for kinematics, linearization and rendering, and a lazy renderer."""

    model: mujoco.MjModel
    data: mujoco.MjData
    scratch: mujoco.MjData
    renderer: object | None = None

    @classmethod
    def build(cls, base: mujoco.MjModel, edits: dict, ids: dict) -> "Physics":
        """A copy of ``base`` with edits {kind: {name: xyz}} applied; ids[(kind, name)] -> id."""
        model = copy.deepcopy(base)
        for kind, named in edits.items():
            arr = getattr(model, _EDIT_FIELDS[kind][1])
            for n, v in named.items():
                arr[ids[(kind, n)]] = v
        return cls(model, mujoco.MjData(model), mujoco.MjData(model))

    def close(self) -> None:
        if self.renderer is not None:
            self.renderer.close()
            self.renderer = None


_EDIT_FIELDS = {"body_pos": ("body", "body_pos"), "site_pos": ("site", "site_pos"),
                "geom_pos": ("geom", "geom_pos")}
_METRICS = ("min_distance", "final_distance", "displacement", "upright_displacement")
DATA = Path(__file__).resolve().parents[1] / "data"  # shipped demonstrations (init: {from: ...})
_FALL_DEFAULTS = {"height_index": None, "height_offset": 0.0, "min_height": None, "tilt_index": None,
                  "max_tilt": None, "fallen_value": 0.0}
ACTIONS = ("commanded", "applied")


class MujocoTask:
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
            read by that algorithm's config through an interpolation (e.g. ``conf/algo/ilqg.yaml``
            ``init_noise: ${oc.select:task.algo_defaults.ilqg.init_noise,0.0}``); unused here.
        prior_defaults: {prior name: {key: value}}: the same for a prior's keys (e.g.
            ``conf/prior/gmm.yaml`` ``stride: ${oc.select:task.prior_defaults.gmm.stride,1}``);
            unused here.
        samples_defaults: {prior name: samples per iteration}: the paper's sample count of this
            task for presets that take it (``conf/preset/gps_none.yaml`` ``samples:
            ${oc.select:task.samples_defaults.none,20}``: the walker's 40); unused here.
        actions: which actions samples report for the dynamics fit and the cost: "commanded"
            (what the controller output) or "applied" (clamped to the actuators' ctrlrange by
            MuJoCo); see ``gpsexp.sampling``.
    """

    def __init__(self, name: str, model: str, T: int, dt: float, cost: list, metric: dict,
                 point: dict | None = None, target_site: str | None = None,
                 conditions: list | None = None, test_conditions: list | None = None,
                 init: dict | None = None, obs_indices: list | None = None,
                 render: dict | None = None, actions: str = "applied", demo: dict | None = None,
                 algo_defaults: dict | None = None, prior_defaults: dict | None = None,
                 samples_defaults: dict | None = None, **unused):
        if unused:
            raise ValueError(f"task {name}: unknown task parameters {sorted(unused)}")
        self.name = name
        self.demo_cfg = dict(demo or {})
        if int(T) < 2:
            raise ValueError(f"task {name}: T must be an integer >= 2, got {T}")
        self.T = int(T)
        self.model = _load_model(model)  # never edited: conditions simulate on their own copies
        m = self.model
        if m.nq != m.nv:
            raise ValueError(f"task {name}: only hinge/slide joints are supported (nq={m.nq}, nv={m.nv})")
        if m.na:
            raise ValueError(f"task {name}: actuators with activation states (na={m.na}) are not supported: "
                             "the state is (qpos, qvel)")
        self.nq = m.nq
        self.dX = 2 * m.nq
        self.dU = m.nu
        ts = float(m.opt.timestep)
        self.frame_skip = int(round(float(dt) / ts))
        if self.frame_skip < 1 or abs(self.frame_skip * ts - float(dt)) > 1e-9:
            raise ValueError(f"task {name}: dt={dt} is not a positive multiple of the model timestep {ts}")
        self.dt = self.frame_skip * ts
        self.cost_terms = [build_term(dict(c)) for c in cost]
        self._metric = dict(metric)
        if self._metric.get("type") not in _METRICS:
            raise ValueError(f"task {name}: unknown metric type {self._metric.get('type')!r}; allowed: {list(_METRICS)}")
        self.metric_name = self._metric.get("name", "target_distance")
        displacement = self._metric["type"] in MAXIMIZED_METRIC_TYPES
        # displacements are to be maximized, distances minimized (used for "best" in summaries)
        self.metric_goal = "max" if displacement else "min"
        # the console's reading of a policy's curve (gpsexp.watch): success: the value that counts
        # as solved; stall_margin: the least improvement that counts as learning
        for key in ("success", "stall_margin"):
            v = self._metric.get(key)
            if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v)
                                  or (key == "stall_margin" and v <= 0)):
                raise ValueError(f"task.metric.{key}={v!r} is not allowed: use a finite number"
                                 f"{' > 0' if key == 'stall_margin' else ''} or null")
        self.metric_success = self._metric.get("success")
        self.metric_stall_margin = self._metric.get("stall_margin")
        self._fall = _check_fall(name, self._metric) if self._metric["type"] == "upright_displacement" else None
        self.point_sites = [self._id("site", s) for s in (point or {}).get("sites", [])]
        self.target_site = None if target_site is None else self._id("site", target_site)
        needs_kin = any(t.needs_kinematics for t in self.cost_terms) or not displacement
        if needs_kin and (not self.point_sites or self.target_site is None):
            raise ValueError(f"task {name}: a point cost or distance metric needs point.sites and target_site")
        self.obs_indices = None if obs_indices is None else np.asarray(obs_indices, dtype=int)
        self.dO = self.dX if self.obs_indices is None else len(self.obs_indices)
        init = dict(init or {})
        if "from" in init:
            bad = set(init) - {"from", "var"}
            if bad:
                raise ValueError(f"task {name}: init.from takes only 'var' besides, got {sorted(bad)}")
            self.init_cfg = init
        else:
            self.init_cfg = {"kp": 0.0, "kd": 0.0, "var": 1.0, "u0": 0.0, "gravity_comp": False, **init}
        if actions not in ACTIONS:
            raise ValueError(f"task {name}: actions must be one of {list(ACTIONS)}, got {actions!r}")
        self.actions = actions
        limited = m.actuator_ctrllimited.astype(bool)
        if m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CLAMPCTRL:
            limited[:] = False
        self.action_low = np.where(limited, m.actuator_ctrlrange[:, 0], -np.inf)
        self.action_high = np.where(limited, m.actuator_ctrlrange[:, 1], np.inf)
        self.render_cfg = {"width": 480, "height": 360, "camera": -1, "path_width": 0.004, **(render or {})}
        self._physics: dict[Condition, Physics] = {}
        self._current: Physics | None = None
        self.conditions = [self._make_condition(i, c, False) for i, c in enumerate(conditions or [{}])]
        self.test_conditions = [self._make_condition(i, c, True) for i, c in enumerate(test_conditions or [])]

    # -- model helpers -------------------------------------------------------------------
    def _id(self, kind: str, name: str) -> int:
        obj = {"body": mujoco.mjtObj.mjOBJ_BODY, "site": mujoco.mjtObj.mjOBJ_SITE,
               "geom": mujoco.mjtObj.mjOBJ_GEOM}[kind]
        i = mujoco.mj_name2id(self.model, obj, name)
        if i < 0:
            raise ValueError(f"task {self.name}: no {kind} named {name!r} in the model")
        return i

    def _edit_ids(self, edits: dict) -> dict:
        return {(k, n): self._id(_EDIT_FIELDS[k][0], n) for k, named in edits.items() for n in named}

    def _make_condition(self, index: int, spec: dict, test: bool) -> Condition:
        spec = dict(spec or {})
        bad = set(spec) - {"qpos", "qvel", *_EDIT_FIELDS}
        if bad:
            raise ValueError(f"task {self.name}: condition {index}: unknown keys {sorted(bad)}; "
                             f"allowed: qpos, qvel, {', '.join(_EDIT_FIELDS)}")
        qpos = np.asarray(spec.get("qpos", self.model.qpos0), dtype=np.float64)
        qvel = np.asarray(spec.get("qvel", np.zeros(self.nq)), dtype=np.float64)
        if qpos.shape != (self.nq,) or qvel.shape != (self.nq,):
            raise ValueError(f"task {self.name}: condition {index}: qpos/qvel must have {self.nq} entries")
        edits = {k: {n: np.asarray(v, dtype=np.float64) for n, v in spec[k].items()}
                 for k in _EDIT_FIELDS if k in spec}
        ids = self._edit_ids(edits)
        for k, named in edits.items():
            for n, v in named.items():
                if v.shape != (3,):
                    raise ValueError(f"task {self.name}: condition {index}: {k}.{n} needs 3 numbers")
        phys = Physics.build(self.model, edits, ids)
        target = None
        if self.target_site is not None:
            d = phys.scratch
            d.qpos[:] = qpos
            mujoco.mj_kinematics(phys.model, d)
            target = d.site_xpos[self.target_site].copy()
        cond = Condition(index, test, np.concatenate([qpos, qvel]), target, edits)
        self._physics[cond] = phys
        return cond

    def physics(self, cond: Condition) -> Physics:
        """The simulator of ``cond`` (built once; built on first use for a foreign Condition)."""
        phys = self._physics.get(cond)
        if phys is None:
            if not isinstance(cond, Condition):
                raise ValueError(f"task {self.name}: expected a Condition, got {type(cond).__name__}")
            phys = self._physics[cond] = Physics.build(self.model, cond.edits, self._edit_ids(cond.edits))
        return phys

    @property
    def data(self) -> mujoco.MjData:
        """The rollout data of the condition of the last ``reset``/``set_state``."""
        if self._current is None:
            raise RuntimeError(f"task {self.name}: no current simulation; call reset(cond) first")
        return self._current.data

    # -- simulation ----------------------------------------------------------------------
    def reset(self, cond: Condition) -> np.ndarray:
        """Start a rollout of ``cond`` at its initial state; returns x0 (dX,)."""
        return self.set_state(cond, cond.x0)

    def set_state(self, cond: Condition, x: np.ndarray) -> np.ndarray:
        """Start a rollout of ``cond`` at state x (dX,) = (qpos, qvel); returns it.

        The whole simulator state is reset first (time 0, controls 0, no solver warmstart), so
        what follows depends on x only; ``step`` then advances this condition.
        """
        x = np.asarray(x, dtype=np.float64)
        if x.shape != (self.dX,):
            raise ValueError(f"task {self.name}: state must have shape ({self.dX},), got {x.shape}")
        phys = self.physics(cond)
        _set(phys.model, phys.data, x, self.nq)
        self._current = phys
        return self.state()

    def state(self) -> np.ndarray:
        """The current state (dX,) of the condition being simulated."""
        d = self.data
        return np.concatenate([d.qpos, d.qvel])

    def step(self, u: np.ndarray) -> np.ndarray:
        """Hold commanded action u (dU,) for one control period (frame_skip physics steps) on the
        condition of the last reset/set_state; MuJoCo clamps it to ctrlrange. Returns x' (dX,)."""
        phys = self._current
        if phys is None:
            raise RuntimeError(f"task {self.name}: no current simulation; call reset(cond) first")
        d = phys.data
        d.ctrl[:] = u
        mujoco.mj_step(phys.model, d, nstep=self.frame_skip)
        self._check_stable(d)
        return self.state()

    def rollout(self, cond: Condition, act) -> tuple[np.ndarray, np.ndarray]:
        """One rollout of ``cond`` from its initial state with act(t, x) -> u: X (T, dX), U (T, dU)
        (commanded; the last action is recorded, not simulated).  The same as ``reset`` then
        ``step`` T - 1 times (``gpsexp.sampling.rollout``'s generic loop, bit for bit), without
        the per-step attribute lookups, state concatenation and warning-table indexing: the
        loop costs about 1.4x the simulation instead of 3x (peg: 50 -> ~25 us per step with
        2 substeps of 7.5 us).  act gets a read-only view of X[t]; it must not keep it."""
        return self._rollout(cond, act, None, None)

    def rollout_linear(self, cond: Condition, K: np.ndarray, ff: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``rollout`` with the linear law u_t = K_t x_t + ff_t (K (T, dU, dX), ff (T, dU): a
        controller's gains and its open-loop part k_t + chol(C_t) xi_t), bit for bit the same
        as ``rollout(cond, lambda t, x: K[t] @ x + ff[t])``: the action is formed in place in
        U[t] (no per-step closure, temporaries or read-only flags), 2.6 ms of a 12.6 ms peg3d
        rollout."""
        return self._rollout(cond, None, np.ascontiguousarray(K, dtype=np.float64), np.asarray(ff, dtype=np.float64))

    def _rollout(self, cond: Condition, act, K, ff) -> tuple[np.ndarray, np.ndarray]:
        """The loop of ``rollout`` (act given) and ``rollout_linear`` (act None: K, ff)."""
        T, nq = self.T, self.nq
        X = np.empty((T, self.dX))
        U = np.empty((T, self.dU))
        self.reset(cond)
        phys = self._current
        m, d = phys.model, phys.data
        qpos, qvel, ctrl = d.qpos, d.qvel, d.ctrl
        badqacc = d.warning[mujoco.mjtWarning.mjWARN_BADQACC]
        step, fs, dot = mujoco.mj_step, self.frame_skip, np.dot
        for t in range(T):
            x = X[t]
            x[:nq] = qpos
            x[nq:] = qvel
            u = U[t]
            if act is None:
                dot(K[t], x, out=u)
                u += ff[t]
            else:
                x.flags.writeable = False
                u[:] = act(t, x)
                x.flags.writeable = True
            if t < T - 1:
                ctrl[:] = u
                step(m, d, nstep=fs)
                if badqacc.number > 0:
                    self._check_stable(d)
        return X, U

    def _check_stable(self, d: mujoco.MjData) -> None:
        w = d.warning[mujoco.mjtWarning.mjWARN_BADQACC]
        if w.number > 0:
            w.number = 0
            raise SimulationError(f"task {self.name}: unstable simulation (bad acceleration) at time {d.time:.3f}s")

    def applied_actions(self, U: np.ndarray) -> np.ndarray:
        """The actions the plant applies for commanded actions U (..., dU): clipped to the
        actuators' ctrlrange (unlimited actuators pass through)."""
        return np.clip(U, self.action_low, self.action_high)

    def linearize(self, cond: Condition, x: np.ndarray, u: np.ndarray, eps: float = 1e-6,
                  centered: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """Jacobians fx (dX, dX), fu (dX, dU) of one control step x' = f(x, u) of ``cond``.

        The step starts as ``set_state(cond, x); step(u)`` does (fresh simulator state). Each of
        the frame_skip physics steps is linearized with ``mujoco.mjd_transitionFD`` (centered
        differences, step eps) around the nominal substep trajectory, and the substeps are
        chained: A = A_n ... A_1, B = sum_i A_n ... A_{i+1} B_i. Why chaining rather than
        differencing the whole control step: it costs the same number of physics steps
        (2 (dX + dU) per substep either way), it reuses MuJoCo's own differencing (which saves
        and restores the full state including the solver warmstart, and respects the control
        limits) instead of re-implementing it for multi-step rollouts, and each difference spans
        one physics step, so the result stays a local derivative when the control step is long
        (10 substeps on the octopus). tests/test_task_linearize.py checks it against a
        finite difference of the whole step and against perturbed rollouts.
        ``centered=False``: forward differences (half the cost; the demonstration planner uses it).
        u is the commanded action: MuJoCo differences the control inside its ctrlrange only, so
        an action beyond its limit has a zero column (one-sided at the limit). The rollout data
        of ``cond`` is not touched (the scratch data is used).
        """
        x = np.asarray(x, dtype=np.float64)
        u = np.asarray(u, dtype=np.float64)
        if x.shape != (self.dX,) or u.shape != (self.dU,):
            raise ValueError(f"task {self.name}: linearize needs x ({self.dX},) and u ({self.dU},), "
                             f"got {x.shape} and {u.shape}")
        phys = self.physics(cond)
        m, d = phys.model, phys.scratch
        _set(m, d, x, self.nq)
        d.ctrl[:] = u
        A = np.eye(self.dX)
        B = np.zeros((self.dX, self.dU))
        Ai = np.zeros((self.dX, self.dX))
        Bi = np.zeros((self.dX, self.dU))
        for _ in range(self.frame_skip):
            mujoco.mjd_transitionFD(m, d, eps, bool(centered), Ai, Bi, None, None)
            A = Ai @ A
            B = Ai @ B + Bi
            mujoco.mj_step(m, d)
            self._check_stable(d)
        return A, B

    # -- kinematics, costs, metrics ------------------------------------------------------
    def kinematics(self, X: np.ndarray, cond: Condition, jacobian: bool = True) -> dict:
        """End-effector point (N, T, 3) and its Jacobian wrt qpos (N, T, 3, nq) for states X
        (N, T, dX), on the model of ``cond``: {"point", "point_jac" (None unless jacobian),
        "target" (3,), "nq"}."""
        X = np.asarray(X, dtype=np.float64)
        if X.ndim != 3 or X.shape[2] != self.dX:
            raise ValueError(f"task {self.name}: kinematics needs X (N, T, {self.dX}), got {X.shape}")
        N, T, _ = X.shape
        phys = self.physics(cond)
        m, d = phys.model, phys.scratch
        sites = self.point_sites
        Q = X.reshape(N * T, -1)[:, : self.nq]
        P = np.empty((N * T, len(sites), 3))
        J = np.empty((N * T, len(sites), 3, m.nv)) if jacobian else None
        # the loop runs 4000 times per batch of 5 peg rollouts: bind everything once (the
        # MjData arrays are views of its buffers) and index sites one by one, not with a list
        qpos, site_xpos = d.qpos, d.site_xpos
        kin, com, jac = mujoco.mj_kinematics, mujoco.mj_comPos, mujoco.mj_jacSite
        sj = list(enumerate(sites))
        for i in range(N * T):
            qpos[:] = Q[i]
            kin(m, d)
            Pi = P[i]
            for j, s in sj:
                Pi[j] = site_xpos[s]
            if jacobian:
                com(m, d)
                Ji = J[i]
                for j, s in sj:
                    jac(m, d, Ji[j], None, s)
        P = P.mean(axis=1).reshape(N, T, 3)
        if jacobian:
            J = J.mean(axis=1).reshape(N, T, 3, self.nq)
        return {"point": P, "point_jac": J, "target": cond.target, "nq": self.nq}

    def _needs_point(self) -> bool:
        return bool(self.point_sites) and self.target_site is not None

    def batch_kinematics(self, X: np.ndarray, cond: Condition) -> dict | None:
        """``kinematics(X, cond, jacobian=True)`` when the cost or the metric uses the point, else
        None: what a training batch keeps so that its ``evaluate`` and ``cost_expansion`` share
        one pass (the positions are those of ``jacobian=False``, bit for bit)."""
        if self._needs_point() or any(t.needs_kinematics for t in self.cost_terms):
            return self.kinematics(X, cond, jacobian=True)
        return None

    def _terms(self, X, U, cond, derivatives: bool, kin: dict | None = None) -> CostTerms:
        X = np.asarray(X, dtype=np.float64)
        U = np.asarray(U, dtype=np.float64)
        if X.ndim != 3 or U.ndim != 3 or X.shape[:2] != U.shape[:2] or X.shape[2] != self.dX or U.shape[2] != self.dU:
            raise ValueError(f"task {self.name}: expected X (N, T, {self.dX}) and U (N, T, {self.dU}), "
                             f"got {np.shape(X)} and {np.shape(U)}")
        if kin is None and any(t.needs_kinematics for t in self.cost_terms):
            kin = self.kinematics(X, cond, jacobian=derivatives)
        total = CostTerms.zeros(X.shape[0], X.shape[1], self.dX, self.dU, derivatives)
        for term in self.cost_terms:
            term(X, U, kin, total)
        return total

    def cost(self, X: np.ndarray, U: np.ndarray, cond: Condition) -> np.ndarray:
        """Per-step cost (N, T) of Appendix B."""
        return self._terms(X, U, cond, derivatives=False).l

    def evaluate(self, X: np.ndarray, U: np.ndarray, cond: Condition,
                 kin: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(cost (N, T), metric (N,)) from one kinematics pass over the rollouts (``kin``: that
        pass already made, e.g. ``batch_kinematics(X, cond)``)."""
        if kin is None and self._needs_point():
            kin = self.kinematics(X, cond, jacobian=False)
        return self._terms(X, U, cond, derivatives=False, kin=kin).l, self._metric_from(X, cond, kin)

    def cost_terms_at(self, X, U, cond) -> CostTerms:
        """Per-sample values and analytic derivatives (for tests and expansions)."""
        return self._terms(X, U, cond, derivatives=True)

    def cost_expansion(self, X: np.ndarray, U: np.ndarray, cond: Condition,
                       kin: dict | None = None) -> QuadraticCost:
        """Quadratic expansion around each sample, averaged, in absolute coordinates.

        Samples are processed in chunks of about 32 MB of Hessians, so memory stays bounded
        whatever N is. ``kin``: the samples' kinematics with Jacobians (``batch_kinematics``),
        computed here when not given.
        """
        if kin is not None and kin.get("point_jac") is None:
            raise ValueError(f"task {self.name}: cost_expansion needs kinematics with Jacobians (jacobian=True)")
        N, T = np.shape(X)[:2]
        n = self.dX + self.dU
        chunk = max(1, int(32e6 // (8 * T * n * n)))
        sums = None
        for s in range(0, N, chunk):
            Xc, Uc = X[s : s + chunk], U[s : s + chunk]
            kc = None if kin is None else {**kin, "point": kin["point"][s : s + chunk],
                                           "point_jac": kin["point_jac"][s : s + chunk]}
            terms = self._terms(Xc, Uc, cond, derivatives=True, kin=kc)
            part = expansion_sums(np.concatenate([Xc, Uc], axis=-1), terms.l, terms.gradient(), terms.hessian())
            sums = part if sums is None else tuple(a + b for a, b in zip(sums, part))
        return QuadraticCost(*(a / N for a in sums))

    def metric(self, X: np.ndarray, cond: Condition) -> np.ndarray:
        """The figure's y-axis per sample (N,): min/final tip-target distance or displacement."""
        return self._metric_from(X, cond, None)

    def fallen(self, X: np.ndarray) -> np.ndarray:
        """(N,) bool: the rollouts X (N, T, dX) that fell (metric ``fall`` thresholds; all False
        for tasks without them)."""
        X = np.asarray(X, dtype=np.float64)
        out = np.zeros(X.shape[0], dtype=bool)
        f = self._fall
        if f is None:
            return out
        if f["min_height"] is not None:
            out |= np.any(X[:, :, f["height_index"]] + f["height_offset"] < f["min_height"], axis=1)
        if f["max_tilt"] is not None:
            out |= np.any(np.abs(X[:, :, f["tilt_index"]]) > f["max_tilt"], axis=1)
        return out

    def metric_extras(self, X: np.ndarray, cond: Condition) -> dict:
        """Summaries beside the per-sample metric, for logging: with fall thresholds
        {"fall_fraction": fraction of rollouts that fell, "<metric>_upright": mean displacement
        of those that did not (nan if all fell)}; {} otherwise."""
        if self._fall is None:
            return {}
        X = np.asarray(X, dtype=np.float64)
        fell = self.fallen(X)
        i = int(self._metric["index"])
        d = X[:, -1, i] - X[:, 0, i]
        return {"fall_fraction": float(fell.mean()),
                f"{self.metric_name}_upright": float(d[~fell].mean()) if (~fell).any() else float("nan")}

    def _metric_from(self, X: np.ndarray, cond: Condition, kin: dict | None) -> np.ndarray:
        kind = self._metric["type"]
        if kind in ("displacement", "upright_displacement"):
            i = int(self._metric["index"])
            d = X[:, -1, i] - X[:, 0, i]
            if kind == "upright_displacement":
                d = np.where(self.fallen(X), self._fall["fallen_value"], d)
            return d
        P = (kin or self.kinematics(X, cond, jacobian=False))["point"]
        dist = np.linalg.norm(P - cond.target, axis=-1)
        return dist.min(axis=1) if kind == "min_distance" else dist[:, -1]

    def observe(self, X: np.ndarray) -> np.ndarray:
        """What the policy may see: X[..., obs_indices] (the whole state by default)."""
        return X if self.obs_indices is None else X[..., self.obs_indices]

    # -- initial controller --------------------------------------------------------------
    def init_controller(self, cond: Condition) -> LinearGaussianController:
        """A PD controller holding the initial pose of ``cond`` with covariance var * I.

        u_a = (u0_a + g_a - kp (q_j - q0_j) - kd qd_j) / gear_a for joint actuators (g_a: gravity
        compensation at x0 when enabled); actuators on tendons get u0 only.
        """
        if "from" in self.init_cfg:
            return self.load_controller(self.init_cfg["from"], cond, self.init_cfg.get("var"))
        phys = self.physics(cond)
        m, nq, dU = phys.model, self.nq, self.dU
        kp, kd = float(self.init_cfg["kp"]), float(self.init_cfg["kd"])
        var = float(self.init_cfg["var"])
        if var <= 0:
            raise ValueError(f"task {self.name}: init.var must be > 0, got {var}")
        u0 = np.broadcast_to(np.asarray(self.init_cfg["u0"], dtype=np.float64), (dU,)).copy()
        K = np.zeros((dU, self.dX))
        bias = np.zeros(nq)
        if self.init_cfg["gravity_comp"]:
            d = phys.scratch
            _set(m, d, np.concatenate([cond.x0[:nq], np.zeros(nq)]), nq)
            bias = d.qfrc_bias.copy()
        for a in range(dU):
            if m.actuator_trntype[a] != mujoco.mjtTrn.mjTRN_JOINT:
                continue
            j = m.actuator_trnid[a, 0]
            qi, vi = m.jnt_qposadr[j], m.jnt_dofadr[j]
            gear = m.actuator_gear[a, 0]
            K[a, qi] = -kp / gear
            K[a, nq + vi] = -kd / gear
            u0[a] += bias[vi] / gear
        k = u0 - K @ cond.x0
        T = self.T
        return LinearGaussianController(np.repeat(K[None], T, 0), np.repeat(k[None], T, 0),
                                        np.repeat(var * np.eye(dU)[None], T, 0))

    def load_controller(self, path, cond: Condition, var: float | None = None) -> LinearGaussianController:
        """The controller of ``cond`` saved in ``path`` (see ``init`` in the class docstring).

        A demonstration .npz holds K (T, dU, dX), k (T, dU), cov (T, dU, dU); a gpsexp checkpoint
        (``gpsexp.checkpoint``) holds {"ctrl": [controller state dicts, one per condition]}.
        ValueError (one line, naming the file) when it is missing, unreadable or of the wrong shape.
        """
        ctrl = load_controller_file(path, cond.index, (self.T, self.dU, self.dX))
        if var is not None:
            var = float(var)
            if not var > 0:
                raise ValueError(f"task {self.name}: init.var must be > 0, got {var}")
            ctrl = LinearGaussianController(ctrl.K, ctrl.k, np.repeat(var * np.eye(self.dU)[None], self.T, 0))
        return ctrl

    # -- rendering -----------------------------------------------------------------------
    def render(self, x: np.ndarray, cond: Condition, path: np.ndarray | None = None) -> np.ndarray | None:
        """RGB image (H, W, 3) of state x under ``cond`` with the end-effector path (P, 3) drawn
        as a red line (RGB 1, 0.1, 0.1; capsules of radius render.path_width).

        Returns None (with a warning) where offscreen rendering is unavailable.
        """
        phys = self.physics(cond)
        try:
            if phys.renderer is None:
                phys.renderer = mujoco.Renderer(phys.model, int(self.render_cfg["height"]),
                                                int(self.render_cfg["width"]))
            d = phys.scratch
            _set(phys.model, d, np.asarray(x, dtype=np.float64), self.nq)
            r = phys.renderer
            r.update_scene(d, camera=self.render_cfg["camera"])
            if path is not None:
                _add_path(r.scene, np.asarray(path, dtype=np.float64), float(self.render_cfg["path_width"]))
            return r.render().copy()
        except Exception as exc:  # no GL context, missing libraries, ...
            warnings.warn(f"task {self.name}: rendering unavailable, image skipped ({exc})", RuntimeWarning)
            phys.close()
            return None

    def close(self) -> None:
        """Release the renderers (GL contexts)."""
        for phys in self._physics.values():
            phys.close()


PATH_RGBA = np.array([1.0, 0.1, 0.1, 1.0], dtype=np.float32)


def _set(m: mujoco.MjModel, d: mujoco.MjData, x: np.ndarray, nq: int) -> None:
    """Reset d, set (qpos, qvel) = x and recompute the derived quantities (mj_forward)."""
    mujoco.mj_resetData(m, d)
    d.qpos[:] = x[:nq]
    d.qvel[:] = x[nq:]
    mujoco.mj_forward(m, d)  # derived quantities must not be stale after set_state


def _add_path(scene, path: np.ndarray, width: float = 0.004, max_segments: int = 300) -> None:
    step = max(1, len(path) // max_segments)
    pts = path[::step]
    if step > 1 and not np.array_equal(pts[-1], path[-1]):
        pts = np.concatenate([pts, path[-1:]])
    for a, b in zip(pts[:-1], pts[1:]):
        if scene.ngeom >= scene.maxgeom:
            break
        g = scene.geoms[scene.ngeom]
        mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_CAPSULE, np.zeros(3), np.zeros(3), np.zeros(9), PATH_RGBA)
        mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_CAPSULE, width, a, b)
        scene.ngeom += 1


def _check_fall(name: str, metric: dict) -> dict:
    fall = {**_FALL_DEFAULTS, **dict(metric.get("fall") or {})}
    bad = set(fall) - set(_FALL_DEFAULTS)
    if bad:
        raise ValueError(f"task {name}: metric.fall: unknown keys {sorted(bad)}; allowed: {', '.join(_FALL_DEFAULTS)}")
    for lim, idx in (("min_height", "height_index"), ("max_tilt", "tilt_index")):
        if (fall[lim] is None) != (fall[idx] is None):
            raise ValueError(f"task {name}: metric.fall: {lim} and {idx} go together")
    if fall["max_tilt"] is not None and not float(fall["max_tilt"]) > 0:
        raise ValueError(f"task {name}: metric.fall.max_tilt must be > 0, got {fall['max_tilt']}")
    for k in ("height_offset", "min_height", "max_tilt", "fallen_value"):
        if fall[k] is not None:
            fall[k] = float(fall[k])
    for k in ("height_index", "tilt_index"):
        if fall[k] is not None:
            fall[k] = int(fall[k])
    if "index" not in metric:
        raise ValueError(f"task {name}: metric upright_displacement needs the state index of the position")
    return fall


def resolve_data_file(path) -> Path:
    """``path`` as given (absolute or relative to the working directory), else in ``gpsexp/data``."""
    p = Path(str(path))
    if p.is_file():
        return p
    q = DATA / p
    if not p.is_absolute() and q.is_file():
        return q
    raise ValueError(f"controller file {str(path)!r} not found (looked in the working directory and {DATA})")


def load_controller_file(path, index: int = 0, shape: tuple | None = None) -> LinearGaussianController:
    """A linear-Gaussian controller from a demonstration .npz (K, k, cov) or from a gpsexp
    checkpoint {"ctrl": [...]} (entry ``index``); ``shape`` = (T, dU, dX) is checked.
    ValueError with one line naming the file on any problem."""
    from gpsexp import checkpoint  # local: the checkpoint format is not needed by plain tasks

    p = resolve_data_file(path)
    try:
        blob = p.read_bytes()
        try:
            tree = checkpoint.loads(blob)
        except checkpoint.CheckpointError:
            tree = None
        if isinstance(tree, dict) and "ctrl" in tree:
            ctrls = tree["ctrl"]
            if not isinstance(ctrls, list) or index >= len(ctrls):
                raise ValueError(f"it holds {len(ctrls) if isinstance(ctrls, list) else 0} controllers, "
                                 f"condition {index} needs one")
            d = ctrls[index]
        else:
            import io

            if not blob.startswith(b"PK"):
                raise ValueError("not a controller (.npz or checkpoint): not a zip archive")
            with np.load(io.BytesIO(blob), allow_pickle=False) as z:
                missing = [k for k in ("K", "k", "cov") if k not in z.files]
                if missing:
                    raise ValueError(f"missing arrays {missing} (a demonstration needs K, k, cov)")
                d = {k: z[k] for k in ("K", "k", "cov")}
        ctrl = LinearGaussianController.from_state_dict(d)
    except ValueError as exc:
        msg = " ".join(str(exc).split())
        raise ValueError(f"controller file {str(p)!r}: {msg}") from None
    except Exception as exc:  # zip/npy errors of a corrupted file
        raise ValueError(f"controller file {str(p)!r} is not a controller (.npz or checkpoint): "
                         f"{type(exc).__name__}: {' '.join(str(exc).split())}") from None
    if shape is not None and (ctrl.T, ctrl.dU, ctrl.dX) != tuple(shape):
        raise ValueError(f"controller file {str(p)!r}: (T, dU, dX) = {(ctrl.T, ctrl.dU, ctrl.dX)}, "
                         f"the task needs {tuple(shape)}")
    return ctrl


def _load_model(model: str) -> mujoco.MjModel:
    if not isinstance(model, str) or not model:
        raise ValueError(f"task model must be an MJCF file name or string, got {model!r}")
    try:
        if model.lstrip().startswith("<"):
            return mujoco.MjModel.from_xml_string(model)
        path = Path(model)
        if not path.is_absolute():
            path = ASSETS / model
        if not path.is_file():
            raise ValueError(f"task model file {model!r} not found (looked in {ASSETS})")
        return mujoco.MjModel.from_xml_path(str(path))
    except ValueError as exc:
        if "not found" in str(exc):
            raise
        raise ValueError(f"task model {model!r} failed to compile: {exc}") from None
