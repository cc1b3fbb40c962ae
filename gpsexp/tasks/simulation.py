"""The MuJoCo half of a task: the model and its stepping (as dm_control's Physics).

``MujocoSimulation`` loads the MJCF model, owns one ``Physics`` per condition (its own copy of the
MjModel with the condition's edits applied once: body/site/geom positions such as a hole or a
target, plus MjData for rollouts and a scratch MjData for kinematics, linearization and
rendering), and steps it: ``reset``, ``set_state``, ``step``, ``rollout`` / ``rollout_linear``
(the sampler's tight loops), ``applied_actions`` (MuJoCo's clamp), ``linearize`` (known-model
Jacobians for iLQG), ``kinematics`` (the end-effector point and its Jacobian) and ``render``.
Nothing edits a shared model, so computing the kinematics, cost or render of one condition in the
middle of another's rollout cannot move its hole. ``task.model`` is the unedited model.

State = (qpos, qvel) for models with hinge and slide joints only (nq = nv, no activation
states). For these joints MuJoCo's tangent space of qpos is qpos itself, so the Jacobians of
``mjd_transitionFD`` (layout (dqpos, dqvel)) are in the task's state layout.
"""
from __future__ import annotations

import copy
import os
import warnings
from dataclasses import dataclass
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering; must precede the mujoco import

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from gpsexp.tasks.protocol import Condition, SimulationError, Task  # noqa: E402

__all__ = ["MujocoSimulation", "Physics", "ASSETS", "EDIT_FIELDS", "set_mj_state"]

ASSETS = Path(__file__).resolve().parent / "assets"
EDIT_FIELDS = {"body_pos": ("body", "body_pos"), "site_pos": ("site", "site_pos"),
               "geom_pos": ("geom", "geom_pos")}
_EDIT_FIELDS = EDIT_FIELDS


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


class MujocoSimulation(Task):
    """The model, its per-condition simulators and their stepping (module docstring)."""

    def _init_simulation(self, name: str, model, T: int, dt: float, render: dict) -> None:
        """The model (never edited: each condition simulates on its own copy), its dimensions,
        the control period, the actuator limits and the render settings."""
        self.name = name
        if int(T) < 2:
            raise ValueError(f"task {name}: T must be an integer >= 2, got {T}")
        self.T = int(T)
        self.model = _load_model(model)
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
        limited = m.actuator_ctrllimited.astype(bool)
        if m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CLAMPCTRL:
            limited[:] = False
        self.action_low = np.where(limited, m.actuator_ctrlrange[:, 0], -np.inf)
        self.action_high = np.where(limited, m.actuator_ctrlrange[:, 1], np.inf)
        self.render_cfg = {"width": 480, "height": 360, "camera": -1, "path_width": 0.004, **(render or {})}
        self._physics: dict[Condition, Physics] = {}
        self._current: Physics | None = None

    def _id(self, kind: str, name: str) -> int:
        obj = {"body": mujoco.mjtObj.mjOBJ_BODY, "site": mujoco.mjtObj.mjOBJ_SITE,
               "geom": mujoco.mjtObj.mjOBJ_GEOM}[kind]
        i = mujoco.mj_name2id(self.model, obj, name)
        if i < 0:
            raise ValueError(f"task {self.name}: no {kind} named {name!r} in the model")
        return i

    def _edit_ids(self, edits: dict) -> dict:
        return {(k, n): self._id(_EDIT_FIELDS[k][0], n) for k, named in edits.items() for n in named}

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

set_mj_state = _set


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
