"""The Task protocol and a generic MuJoCo task configured entirely from YAML.

A task (design.md section 4) exposes ``dX, dU, dO, T, dt``, ``conditions`` (train) and
``test_conditions``, ``reset(cond) -> x0``, ``step(u) -> x``, ``cost(X, U, cond) -> (N, T)``,
``cost_expansion(X, U, cond) -> QuadraticCost`` (analytic derivatives), ``metric(X, cond) -> (N,)``,
``observe(X) -> obs`` and ``render(x, cond, path) -> RGB array or None``.

Design change against design.md section 4: cost, expansion and metric take the condition, because
the target (hole position) differs between conditions (Figure 2 uses 4 train and 4 test holes).

State = (qpos, qvel) for models with hinge and slide joints only (so nq = nv). A condition edits
the model by name (body/site/geom positions: the hole, the target) and sets the initial state.
Everything task specific lives in the MJCF model and in ``conf/task/<name>.yaml``.
"""
from __future__ import annotations

import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol, runtime_checkable

os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering; must precede the mujoco import

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from gpsexp.lingauss import LinearGaussianController, QuadraticCost, expansion_sums  # noqa: E402
from gpsexp.tasks.costs import CostTerms, build_term  # noqa: E402

ASSETS = Path(__file__).resolve().parent / "assets"

__all__ = ["Task", "Condition", "MujocoTask", "SimulationError", "ASSETS"]


class SimulationError(RuntimeError):
    """The physics became unstable (MuJoCo reset the data after a bad acceleration)."""


@dataclass(frozen=True, eq=False)
class Condition:
    """One training or test condition: an initial state and model edits (e.g. a hole position).

    x0 (dX,) initial state; target (3,) world position of the target site under this condition
    (None when the task has no target); edits: {"body_pos"|"site_pos"|"geom_pos": {name: xyz}}.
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
    name: str
    dX: int
    dU: int
    dO: int
    T: int
    dt: float
    metric_name: str
    conditions: list
    test_conditions: list

    def reset(self, cond: Condition) -> np.ndarray: ...
    def step(self, u: np.ndarray) -> np.ndarray: ...
    def cost(self, X: np.ndarray, U: np.ndarray, cond: Condition) -> np.ndarray: ...
    def cost_expansion(self, X: np.ndarray, U: np.ndarray, cond: Condition) -> QuadraticCost: ...
    def metric(self, X: np.ndarray, cond: Condition) -> np.ndarray: ...
    def observe(self, X: np.ndarray) -> np.ndarray: ...


_EDIT_FIELDS = {"body_pos": ("body", "body_pos"), "site_pos": ("site", "site_pos"),
                "geom_pos": ("geom", "geom_pos")}
_METRICS = ("min_distance", "final_distance", "displacement")


class MujocoTask:
    """A MuJoCo task built from an MJCF model and the task config (``conf/task/*.yaml``).

    Args:
        name: task name (for logs).
        model: MJCF file name in ``gpsexp/tasks/assets`` or an absolute path, or an MJCF string
            (starting with '<').
        T: time steps per rollout; dt: control period in seconds (a multiple of the model timestep).
        cost: list of cost term specs (``tasks.costs.build_term``).
        metric: {"type": min_distance|final_distance|displacement, "index": state index
            (displacement only), "name": the logged metric name}.
        point: {"sites": [site names]}: the end effector, the mean of these sites.
        target_site: site whose world position (per condition) is the cost target p*.
        conditions, test_conditions: lists of {"qpos": [...], "qvel": [...], "body_pos": {...},
            "site_pos": {...}, "geom_pos": {...}} (all keys optional).
        init: initial controller {"kp", "kd", "var", "u0", "gravity_comp"}: a PD controller that
            holds the initial pose, with covariance var * I.
        obs_indices: state indices the policy may observe (None: the whole state).
        render: {"width", "height", "camera", "path_width"} for ``render``.
    """

    def __init__(self, name: str, model: str, T: int, dt: float, cost: list, metric: dict,
                 point: dict | None = None, target_site: str | None = None,
                 conditions: list | None = None, test_conditions: list | None = None,
                 init: dict | None = None, obs_indices: list | None = None,
                 render: dict | None = None, **unused):
        if unused:
            raise ValueError(f"task {name}: unknown task parameters {sorted(unused)}")
        self.name = name
        if int(T) < 2:
            raise ValueError(f"task {name}: T must be an integer >= 2, got {T}")
        self.T = int(T)
        self.model = _load_model(model)
        self.data = mujoco.MjData(self.model)
        self._kin_data = mujoco.MjData(self.model)
        m = self.model
        if m.nq != m.nv:
            raise ValueError(f"task {name}: only hinge/slide joints are supported (nq={m.nq}, nv={m.nv})")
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
        # displacement is to be maximized, distances minimized (used for "best" in summaries)
        self.metric_goal = "max" if self._metric["type"] == "displacement" else "min"
        self.point_sites = [self._id("site", s) for s in (point or {}).get("sites", [])]
        self.target_site = None if target_site is None else self._id("site", target_site)
        needs_kin = any(t.needs_kinematics for t in self.cost_terms) or self._metric["type"] != "displacement"
        if needs_kin and (not self.point_sites or self.target_site is None):
            raise ValueError(f"task {name}: a point cost or distance metric needs point.sites and target_site")
        self._defaults = {f: getattr(m, f).copy() for _, f in _EDIT_FIELDS.values()}
        self.obs_indices = None if obs_indices is None else np.asarray(obs_indices, dtype=int)
        self.dO = self.dX if self.obs_indices is None else len(self.obs_indices)
        self.init_cfg = {"kp": 0.0, "kd": 0.0, "var": 1.0, "u0": 0.0, "gravity_comp": False, **(init or {})}
        self.render_cfg = {"width": 480, "height": 360, "camera": -1, "path_width": 0.004, **(render or {})}
        self.conditions = [self._make_condition(i, c, False) for i, c in enumerate(conditions or [{}])]
        self.test_conditions = [self._make_condition(i, c, True) for i, c in enumerate(test_conditions or [])]
        self._renderer = None

    # -- model helpers -------------------------------------------------------------------
    def _id(self, kind: str, name: str) -> int:
        obj = {"body": mujoco.mjtObj.mjOBJ_BODY, "site": mujoco.mjtObj.mjOBJ_SITE,
               "geom": mujoco.mjtObj.mjOBJ_GEOM}[kind]
        i = mujoco.mj_name2id(self.model, obj, name)
        if i < 0:
            raise ValueError(f"task {self.name}: no {kind} named {name!r} in the model")
        return i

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
        for k, named in edits.items():
            for n, v in named.items():
                self._id(_EDIT_FIELDS[k][0], n)
                if v.shape != (3,):
                    raise ValueError(f"task {self.name}: condition {index}: {k}.{n} needs 3 numbers")
        cond = Condition(index, test, np.concatenate([qpos, qvel]), None, edits)
        self._apply(cond)
        d = self._kin_data
        d.qpos[:] = qpos
        mujoco.mj_kinematics(self.model, d)
        target = None if self.target_site is None else d.site_xpos[self.target_site].copy()
        return Condition(index, test, cond.x0, target, edits)

    def _apply(self, cond: Condition) -> None:
        """Restore the model's default positions, then apply this condition's edits."""
        m = self.model
        for kind, (obj, fld) in _EDIT_FIELDS.items():
            arr = getattr(m, fld)
            arr[:] = self._defaults[fld]
            for n, v in cond.edits.get(kind, {}).items():
                arr[self._id(obj, n)] = v

    # -- simulation ----------------------------------------------------------------------
    def reset(self, cond: Condition) -> np.ndarray:
        """Apply the condition and set the initial state; returns x0 (dX,)."""
        self._apply(cond)
        d = self.data
        mujoco.mj_resetData(self.model, d)
        d.qpos[:] = cond.x0[: self.nq]
        d.qvel[:] = cond.x0[self.nq:]
        mujoco.mj_forward(self.model, d)  # derived quantities must not be stale after set_state
        return self.state()

    def state(self) -> np.ndarray:
        return np.concatenate([self.data.qpos, self.data.qvel])

    def step(self, u: np.ndarray) -> np.ndarray:
        """Hold action u (dU,) for one control period; returns the next state (dX,)."""
        d = self.data
        d.ctrl[:] = u
        mujoco.mj_step(self.model, d, nstep=self.frame_skip)
        w = d.warning[mujoco.mjtWarning.mjWARN_BADQACC]
        if w.number > 0:
            w.number = 0
            raise SimulationError(f"task {self.name}: unstable simulation (bad acceleration) at time {d.time:.3f}s")
        return self.state()

    # -- kinematics, costs, metrics ------------------------------------------------------
    def kinematics(self, X: np.ndarray, cond: Condition, jacobian: bool = True) -> dict:
        """End-effector point (N, T, 3) and its Jacobian wrt qpos (N, T, 3, nq) for states X."""
        N, T, _ = X.shape
        m, d = self.model, self._kin_data
        self._apply(cond)
        sites = self.point_sites
        Q = np.asarray(X, dtype=np.float64).reshape(N * T, -1)[:, : self.nq]
        P = np.empty((N * T, len(sites), 3))
        J = np.empty((N * T, len(sites), 3, m.nv)) if jacobian else None
        for i in range(N * T):
            d.qpos[:] = Q[i]
            mujoco.mj_kinematics(m, d)
            P[i] = d.site_xpos[sites]
            if jacobian:
                mujoco.mj_comPos(m, d)
                for j, s in enumerate(sites):
                    mujoco.mj_jacSite(m, d, J[i, j], None, s)
        P = P.mean(axis=1).reshape(N, T, 3)
        if jacobian:
            J = J.mean(axis=1).reshape(N, T, 3, self.nq)
        return {"point": P, "point_jac": J, "target": cond.target, "nq": self.nq}

    def _needs_point(self) -> bool:
        return bool(self.point_sites) and self.target_site is not None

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

    def evaluate(self, X: np.ndarray, U: np.ndarray, cond: Condition) -> tuple[np.ndarray, np.ndarray]:
        """(cost (N, T), metric (N,)) from one kinematics pass over the rollouts."""
        kin = self.kinematics(X, cond, jacobian=False) if self._needs_point() else None
        return self._terms(X, U, cond, derivatives=False, kin=kin).l, self._metric_from(X, cond, kin)

    def cost_terms_at(self, X, U, cond) -> CostTerms:
        """Per-sample values and analytic derivatives (for tests and expansions)."""
        return self._terms(X, U, cond, derivatives=True)

    def cost_expansion(self, X: np.ndarray, U: np.ndarray, cond: Condition) -> QuadraticCost:
        """Quadratic expansion around each sample, averaged, in absolute coordinates.

        Samples are processed in chunks of about 32 MB of Hessians, so memory stays bounded
        whatever N is.
        """
        N, T = np.shape(X)[:2]
        n = self.dX + self.dU
        chunk = max(1, int(32e6 // (8 * T * n * n)))
        sums = None
        for s in range(0, N, chunk):
            Xc, Uc = X[s : s + chunk], U[s : s + chunk]
            terms = self._terms(Xc, Uc, cond, derivatives=True)
            part = expansion_sums(np.concatenate([Xc, Uc], axis=-1), terms.l, terms.gradient(), terms.hessian())
            sums = part if sums is None else tuple(a + b for a, b in zip(sums, part))
        return QuadraticCost(*(a / N for a in sums))

    def metric(self, X: np.ndarray, cond: Condition) -> np.ndarray:
        """The figure's y-axis per sample (N,): min/final tip-target distance or displacement."""
        return self._metric_from(X, cond, None)

    def _metric_from(self, X: np.ndarray, cond: Condition, kin: dict | None) -> np.ndarray:
        kind = self._metric["type"]
        if kind == "displacement":
            i = int(self._metric["index"])
            return X[:, -1, i] - X[:, 0, i]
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
        m, nq, dU = self.model, self.nq, self.dU
        kp, kd = float(self.init_cfg["kp"]), float(self.init_cfg["kd"])
        var = float(self.init_cfg["var"])
        if var <= 0:
            raise ValueError(f"task {self.name}: init.var must be > 0, got {var}")
        u0 = np.broadcast_to(np.asarray(self.init_cfg["u0"], dtype=np.float64), (dU,)).copy()
        K = np.zeros((dU, self.dX))
        bias = np.zeros(nq)
        if self.init_cfg["gravity_comp"]:
            d = self._kin_data
            d.qpos[:], d.qvel[:] = cond.x0[:nq], 0.0
            mujoco.mj_forward(m, d)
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

    # -- rendering -----------------------------------------------------------------------
    def render(self, x: np.ndarray, cond: Condition, path: np.ndarray | None = None) -> np.ndarray | None:
        """RGB image (H, W, 3) of state x with the end-effector path (P, 3) drawn as a red line.

        Returns None (with a warning) where offscreen rendering is unavailable.
        """
        try:
            if self._renderer is None:
                self._renderer = mujoco.Renderer(self.model, int(self.render_cfg["height"]),
                                                 int(self.render_cfg["width"]))
            self._apply(cond)
            d = self._kin_data
            d.qpos[:] = x[: self.nq]
            d.qvel[:] = x[self.nq:]
            mujoco.mj_forward(self.model, d)
            r = self._renderer
            r.update_scene(d, camera=self.render_cfg["camera"])
            if path is not None:
                _add_path(r.scene, np.asarray(path, dtype=np.float64), float(self.render_cfg["path_width"]))
            return r.render().copy()
        except Exception as exc:  # no GL context, missing libraries, ...
            warnings.warn(f"task {self.name}: rendering unavailable, image skipped ({exc})", RuntimeWarning)
            self._renderer = None
            return None

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


def _add_path(scene, path: np.ndarray, width: float = 0.004, max_segments: int = 300) -> None:
    step = max(1, len(path) // max_segments)
    pts = path[::step]
    for a, b in zip(pts[:-1], pts[1:]):
        if scene.ngeom >= scene.maxgeom:
            break
        g = scene.geoms[scene.ngeom]
        mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_CAPSULE, np.zeros(3), np.zeros(3), np.zeros(9),
                            np.array([1.0, 0.1, 0.1, 1.0], dtype=np.float32))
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
