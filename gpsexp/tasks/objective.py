"""The task half of a MuJoCo task: the cost, the metric and the conditions (as dm_control's Task).

``MujocoObjective`` holds what Appendix B defines on top of the simulation: the cost terms
(``tasks.costs``) with their analytic quadratic expansion, the metric (the figures' y-axis) and
its fall rule, the training and test conditions (an initial state and model edits each, such as
a hole position), what a policy observes, and the initial controller (a PD hold or a saved
controller). It needs the simulation's ``physics``, ``kinematics`` and ``_id`` (``MujocoTask``
combines the two).
"""
from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np

from gpsexp.lingauss import LinearGaussianController, QuadraticCost, expansion_sums
from gpsexp.schema.tasks import ACTIONS, MAXIMIZED_METRIC_TYPES, METRIC_TYPES
from gpsexp.tasks.costs import CostTerms, build_term
from gpsexp.tasks.protocol import Condition
from gpsexp.tasks.simulation import EDIT_FIELDS as _EDIT_FIELDS, Physics, set_mj_state as _set

__all__ = ["MujocoObjective", "DATA", "load_controller_file", "resolve_data_file"]

DATA = Path(__file__).resolve().parents[1] / "data"  # shipped demonstrations (init: {from: ...})
_FALL_DEFAULTS = {"height_index": None, "height_offset": 0.0, "min_height": None, "tilt_index": None,
                  "max_tilt": None, "fallen_value": 0.0}


class MujocoObjective:
    """Costs, metric, conditions, observation and initial controller of a MuJoCo task (module
    docstring)."""

    def _init_objective(self, cost: list, metric: dict, point: dict | None, target_site: str | None,
                        obs_indices: list | None, init: dict, conditions: list, test_conditions: list,
                        actions: str) -> None:
        """Cost terms, metric (and its fall rule), the drawn point and the target site, what a
        policy observes, the initial controller's settings, the conditions (after the model is
        loaded: each builds its own simulator)."""
        name = self.name
        self.cost_terms = [build_term(dict(c)) for c in cost]
        self._metric = dict(metric)
        if self._metric.get("type") not in METRIC_TYPES:
            raise ValueError(f"task {name}: unknown metric type {self._metric.get('type')!r}; allowed: {list(METRIC_TYPES)}")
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
        self.conditions = [self._make_condition(i, c, False) for i, c in enumerate(conditions or [{}])]
        self.test_conditions = [self._make_condition(i, c, True) for i, c in enumerate(test_conditions or [])]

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
