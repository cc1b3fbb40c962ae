"""``gpsexp-demo task=walker``: a demonstration made with the known model, saved as a small .npz.

Section 5.2 initializes the walker from a demonstration stabilized by linear feedback. This
command makes one without outside data, reproducibly (deterministic simulation, no random numbers):

1. model-predictive iLQG from the task's initial state: every ``replan`` control steps, ``iters``
   iLQG iterations (:func:`gpsexp.algos.ilqg.backward_pass`, forward-difference derivatives from
   ``task.linearize``, line search on the true model) over a receding horizon of ``horizon`` steps
   on the task's own cost (plus an optional pitch penalty ``w_pitch``: 1/2 w (x[pitch_index])^2),
   warm-started from the shifted previous plan. The plant executes u = ū_i + K_i (x - x̄_i) of
   the current plan between replans;
2. that executed law is a time-varying linear feedback controller over the whole horizon
   (K_t, k_t = ū - K x̄), whose mean rollout from x0 reproduces the executed gait exactly;
3. optionally ``refine`` full-horizon iterations of ``algo=ilqg`` from it (with the task's cost);
4. with ``track=1``, the shipped feedback is a full-horizon time-varying LQR *tracking* controller
   around that nominal (X, U) instead of the planner's gains (which come from 0.35 s plans and do
   not stabilize the whole gait: under exploration noise most rollouts fell): the true dynamics
   linearized along (X, U) (``task.linearize``, centered differences of step ``lin_eps``), the
   tracking cost 1/2 dx^T Q dx + 1/2 r |du|^2 with Q = diag(q_pos on the joint angles, q_height,
   q_pitch on the torso height and pitch, q_x on the forward position, q_vel on all velocities),
   the backward Riccati recursion over the whole horizon (:func:`tvlqr_gains`) and
   u_t = U_t + K_t (x_t - X_t), i.e. k_t = U_t - K_t X_t (:func:`tracking_controller`), whose
   noise-free rollout reproduces the nominal. A finite-difference step of ~1e-2 (the size of the
   deviations exploration noise produces) instead of 1e-6 gives secant Jacobians across contact
   onsets, where the 1e-6 ones reach |A| ~ 1e5 and make the gains explode; ``nominal=<file>``
   restabilizes the nominal of a saved demonstration without planning again;
   ``tune=N`` first searches the tracking weights (Q, r and lin_eps) over N random settings on
   the fall count of ``tune_n`` noisy rollouts at ``var`` (seed ``tune_seed``, other noise than
   the robustness check's), :func:`tune_tracking`; info.tune records the chosen settings;
5. saved with covariance ``var`` I: K (T, dU, dX), k (T, dU), cov (T, dU, dU), X (T, dX) and
   U (T, dU) (the nominal), ``command`` and ``commit`` (strings) and ``info`` (JSON: the command,
   the git commit, the settings, and with ``check_n`` > 0 the fall fraction and distance of
   ``check_n`` noisy rollouts at covariances 1e-5, 1e-4, 1e-3 and ``var``, :func:`noise_robustness`).

Usage: ``gpsexp-demo task=walker [out=gpsexp/data/walker_demo.npz] [horizon=..] [replan=..] ...``
(``key=value`` for the keys of ``schema.DemoConfig``, ``plan.<key>=value`` for edits of the planner's
cost); the defaults of a task are the ``demo:`` section of its config (``conf/task/walker.yaml``),
including ``init``, the controller the planner starts from. A task config names the file as its initial
controller with ``init: {from: walker_demo.npz}``.
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from gpsexp import provenance

__all__ = ["mpc_gait", "make_demo", "save_demo", "main", "tvlqr_gains", "tracking_weights",
           "linearize_along", "tracking_controller", "noise_robustness", "tune_tracking", "TUNED_KEYS"]

CHECK_VARS = (1e-5, 1e-4, 1e-3)  # noise covariances of the robustness check (and the saved var)


def _rollout_from(task, cond, x0, U, K=None, Xref=None, ff=None):
    """Plan rollout from state x0 with u_i = ff_i + K_i (x - Xref_i) (open loop if K is None),
    clipped to the actuator ranges (so the plan stays where the derivatives are informative).
    Returns (X (H, dX), U (H, dU)) or None if the simulation became unstable."""
    from gpsexp.tasks.base import SimulationError

    H = U.shape[0]
    X = np.empty((H, task.dX))
    Uo = np.empty_like(U)
    x = task.set_state(cond, x0)
    ff = U if ff is None else ff
    try:
        for i in range(H):
            X[i] = x
            Uo[i] = np.clip(ff[i] if K is None else ff[i] + K[i] @ (x - Xref[i]), task.action_low, task.action_high)
            if i < H - 1:
                x = task.step(Uo[i])
    except SimulationError:
        return None
    return X, Uo


class _PlanCost:
    """The task's cost on a plan (N=1) plus 1/2 w_pitch x[pitch]^2, with derivatives."""

    def __init__(self, task, cond, w_pitch: float, pitch_index: int):
        self.task, self.cond, self.w, self.i = task, cond, float(w_pitch), int(pitch_index)

    def __call__(self, X, U) -> float:
        J = float(self.task.cost(X[None], U[None], self.cond).sum())
        return J + 0.5 * self.w * float(np.sum(X[:, self.i] ** 2))

    def derivatives(self, X, U):
        from gpsexp.algos.ilqg import derivatives_from_cost

        c = self.task.cost_expansion(X[None], U[None], self.cond)
        lx, lu, lxx, luu, lux = derivatives_from_cost(c, X, U, self.task.dX)
        lx = lx.copy()
        lxx = lxx.copy()
        lx[:, self.i] += self.w * X[:, self.i]
        lxx[:, self.i, self.i] += self.w
        return lx, lu, lxx, luu, lux


def _ilqg_iteration(task, cond, cost, x0, X, U, K, mu, centered=False):
    """One iLQG iteration on a plan from x0: returns (X, U, K, mu, accepted)."""
    from gpsexp.algos.ilqg import backward_pass

    H = U.shape[0]
    fx = np.empty((H - 1, task.dX, task.dX))
    fu = np.empty((H - 1, task.dX, task.dU))
    for t in range(H - 1):
        fx[t], fu[t] = task.linearize(cond, X[t], U[t], centered=centered)
    d = cost.derivatives(X, U)
    J = cost(X, U)
    for _ in range(12):
        res = backward_pass(fx, fu, *d, mu=mu)
        if isinstance(res, (int, np.integer)):
            mu = max(mu * 4, 1e-6)
            continue
        for alpha in (1.0, 0.5, 0.25, 0.1, 0.03):
            out = _rollout_from(task, cond, x0, U, res.K, X, ff=U + alpha * res.k)
            if out is None:
                continue
            Jn = cost(*out)
            if Jn < J:
                return out[0], out[1], res.K, max(mu / 2, 1e-6), True
        mu = max(mu * 4, 1e-6)
    return X, U, K, mu, False


def mpc_gait(task, cond, horizon: int, replan: int, iters: int, mu: float = 1e-3, w_pitch: float = 0.0,
             pitch_index: int = 2, init_iters: int = 10, progress=None, plant=None):
    """Receding-horizon iLQG on the true model (module docstring, step 1).

    ``task`` is the planner's model; ``plant`` (default: the same task) the simulator executed
    (e.g. the planner with coarser physics steps, see ``plan_substeps``).
    Returns (K (T, dU, dX), k (T, dU), X (T, dX), U (T, dU)): the executed linear feedback law and
    its trajectory (a rollout of N(K x + k, .)'s mean on the plant from its x0 reproduces X, U exactly).
    """
    import mujoco

    T, dX, dU = task.T, task.dX, task.dU
    H = int(horizon)
    cost = _PlanCost(task, cond, w_pitch, pitch_index)
    init = task.init_controller(cond)
    plant = task if plant is None else plant
    phys = plant.physics(plant.conditions[cond.index])
    real = mujoco.MjData(phys.model)  # the plant: never reset by the planner's set_state
    x0 = cond.x0.copy()
    real.qpos[:], real.qvel[:] = x0[: task.nq], x0[task.nq:]
    mujoco.mj_forward(phys.model, real)
    u_hold = init.K[0] @ x0 + init.k[0]
    Up = np.repeat(u_hold[None], H, 0)
    Kp = np.zeros((H, dU, dX))
    Xp = _rollout_from(task, cond, x0, Up)[0]
    K_out, k_out = np.empty((T, dU, dX)), np.empty((T, dU))
    X_out, U_out = np.empty((T, dX)), np.empty((T, dU))
    x = x0
    t = 0
    while t < T:
        n_it = init_iters if t == 0 else iters
        for _ in range(n_it):
            Xp, Up, Kp, mu, _ok = _ilqg_iteration(task, cond, cost, x, Xp, Up, Kp, mu)
        for i in range(min(replan, T - t)):
            X_out[t] = x
            K_out[t] = Kp[i]
            k_out[t] = Up[i] - Kp[i] @ Xp[i]
            U_out[t] = np.clip(K_out[t] @ x + k_out[t], plant.action_low, plant.action_high)
            real.ctrl[:] = U_out[t]
            mujoco.mj_step(phys.model, real, nstep=plant.frame_skip)
            x = np.concatenate([real.qpos, real.qvel])
            t += 1
        if progress is not None:
            progress(t, X_out[:t], U_out[:t])
        s = min(replan, H - 1)
        Up = np.concatenate([Up[s:], np.repeat(Up[-1:], s, 0)])
        Kp = np.concatenate([Kp[s:], np.repeat(Kp[-1:], s, 0)])
        out = _rollout_from(task, cond, x, Up, Kp, np.concatenate([Xp[s:], np.repeat(Xp[-1:], s, 0)]))
        if out is None:
            out = _rollout_from(task, cond, x, Up)
        Xp, Up = out
    return K_out, k_out, X_out, U_out


def tvlqr_gains(fx, fu, Q, R):
    """Finite-horizon time-varying LQR gains for dx_{t+1} = A_t dx_t + B_t du_t (fx = A (T-1, dX, dX),
    fu = B (T-1, dX, dU)) and cost sum_t 1/2 dx_t^T Q_t dx_t + 1/2 du_t^T R_t du_t (Q (dX, dX) or
    (T, dX, dX), R (dU, dU) or (T, dU, dU)), V_T = 0: the Riccati recursion
    P_t = Q + A^T P' A - A^T P' B (R + B^T P' B)^-1 B^T P' A, K_t = -(R + B^T P' B)^-1 B^T P' A
    (the iLQG backward pass with zero linear terms). Returns K (T, dU, dX); du_t = K_t dx_t."""
    from gpsexp.algos.ilqg import backward_pass

    fx, fu = np.asarray(fx, dtype=np.float64), np.asarray(fu, dtype=np.float64)
    T, dX, dU = fx.shape[0] + 1, fx.shape[1], fu.shape[2]
    Q = np.broadcast_to(np.asarray(Q, dtype=np.float64), (T, dX, dX))
    R = np.broadcast_to(np.asarray(R, dtype=np.float64), (T, dU, dU))
    res = backward_pass(fx, fu, np.zeros((T, dX)), np.zeros((T, dU)), Q, R, np.zeros((T, dU, dX)))
    if isinstance(res, (int, np.integer)):
        raise ValueError(f"gpsexp-demo: tracking weights give a non-positive-definite Quu at t={res}; "
                         f"R must be positive definite")
    return res.K


def tracking_weights(dX: int, nq: int, cfg: dict):
    """Diagonal tracking weights (Q (dX, dX), r: R = r I) from the demo settings:
    q_pos on the joint angles, q_vel on all velocities, q_height / q_pitch on qpos[height_index] /
    qpos[pitch_index] (torso height and pitch), q_x on qpos[x_index] (the forward position: 0,
    the gait may fall behind or ahead of the nominal in time)."""
    q = np.full(dX, float(cfg["q_pos"]))
    q[nq:] = float(cfg["q_vel"])
    q[int(cfg["height_index"])] = float(cfg["q_height"])
    q[int(cfg["pitch_index"])] = float(cfg["q_pitch"])
    q[int(cfg["x_index"])] = float(cfg["q_x"])
    return np.diag(q), float(cfg["r"])


def linearize_along(task, cond, X, U, eps: float = 1e-6, centered: bool = True):
    """Dynamics Jacobians (fx (T-1, dX, dX), fu (T-1, dX, dU)) of the true model along (X, U),
    centered differences of step eps (``task.linearize``)."""
    T = X.shape[0]
    fx = np.empty((T - 1, task.dX, task.dX))
    fu = np.empty((T - 1, task.dX, task.dU))
    for t in range(T - 1):
        fx[t], fu[t] = task.linearize(cond, X[t], U[t], eps=eps, centered=centered)
    return fx, fu


def tracking_controller(X, U, K, var: float):
    """u_t = U_t + K_t (x_t - X_t) + noise of covariance var I: N(K_t x + k_t, var I) with
    k_t = U_t - K_t X_t, whose noise-free rollout from X_0 reproduces (X, U) exactly."""
    from gpsexp.lingauss import LinearGaussianController

    k = U - np.einsum("tux,tx->tu", K, X)
    cov = np.repeat(float(var) * np.eye(U.shape[1])[None], U.shape[0], 0)
    return LinearGaussianController(np.array(K, dtype=np.float64), k, cov)


def noise_robustness(task, cond, ctrl, variances, n: int = 20, seed: int = 0, sigma: float = 2.0) -> dict:
    """Rollouts of ctrl with its covariance replaced by v I for each v in variances, driven by n
    temporally smoothed unit noise sequences (``smooth_noise``, ``sigma`` steps, the same seeded
    noise for every v, as algo=lqr samples): {str(v): {"distance": mean task metric (a fallen
    rollout counts the task's fallen_value), "fall_fraction", "distance_upright"}}."""
    from gpsexp.lingauss import LinearGaussianController
    from gpsexp.sampling import sample_controller, smooth_noise

    xi = smooth_noise(np.random.default_rng(seed), int(n), task.T, task.dU, sigma)
    out = {}
    for v in variances:
        c = LinearGaussianController(ctrl.K, ctrl.k, np.repeat(float(v) * np.eye(task.dU)[None], task.T, 0))
        b = sample_controller(task, cond, c, xi)
        ex = task.metric_extras(b.X, cond)
        out[f"{float(v):g}"] = {"distance": float(b.metric.mean()), "fall_fraction": ex["fall_fraction"],
                                "distance_upright": ex[f"{task.metric_name}_upright"]}
    return out


TUNED_KEYS = ("q_pos", "q_vel", "q_pitch", "q_height", "q_x", "r", "lin_eps")
# log10 ranges of the search (q_height and q_x are also tried at 0, half of the time each)
_TUNE_RANGES = {"q_pos": (-2, 1), "q_vel": (-3, 0), "q_pitch": (-1, 2), "q_height": (-2, 2), "q_x": (-3, 0),
                "r": (-0.7, 0.7)}


def tune_tracking(task, cond, X, U, cfg: dict, candidates: int, seed: int, n: int = 20):
    """Random search of the tracking weights (step 4b): the TVLQR tracking controller of (X, U)
    for ``candidates`` settings of TUNED_KEYS, the first the configured one, the others drawn
    log-uniformly (_TUNE_RANGES; lin_eps one of cfg's lin_eps x 1/3, 1, 3), each scored by how many
    of ``n`` rollouts with smoothed noise (seed ``seed``, covariance cfg["var"] I: the noise training
    samples with) fall, ties broken by the mean task metric. The Jacobians are computed once per
    lin_eps. Returns (best settings {key: value}, {"falls": f, "n": n, "metric": m, "tried": k})."""
    from gpsexp.sampling import sample_controller, smooth_noise

    rng = np.random.default_rng(seed)
    xi = smooth_noise(rng, int(n), task.T, task.dU, 2.0)
    eps_choices = [cfg["lin_eps"] / 3, cfg["lin_eps"], cfg["lin_eps"] * 3]
    lin = {}
    best, best_key, tried = None, None, 0
    for i in range(int(candidates)):
        c = {k: cfg[k] for k in TUNED_KEYS}
        if i > 0:
            for k, (lo, hi) in _TUNE_RANGES.items():
                c[k] = float(10 ** rng.uniform(lo, hi))
            for k in ("q_height", "q_x"):
                c[k] *= float(rng.integers(0, 2))
            c["lin_eps"] = float(eps_choices[rng.integers(0, 3)])
        if c["lin_eps"] not in lin:
            lin[c["lin_eps"]] = linearize_along(task, cond, X, U, eps=c["lin_eps"])
        Q, r = tracking_weights(task.dX, task.nq, {**cfg, **c})
        try:
            K = tvlqr_gains(*lin[c["lin_eps"]], Q, r * np.eye(task.dU))
        except ValueError:
            continue
        tried += 1
        b = sample_controller(task, cond, tracking_controller(X, U, K, cfg["var"]), xi)
        key = (int(task.fallen(b.X).sum()), -float(b.metric.mean()))
        if best_key is None or key < best_key:
            best, best_key = c, key
    return best, {"falls": best_key[0], "n": int(n), "metric": -best_key[1], "tried": tried}


def coarsen(task, substeps: int):
    """Make ``task`` (a separate instance) simulate each control step with ``substeps`` physics
    steps of dt / substeps (the planner's cheaper model); returns it."""
    substeps = int(substeps)
    if substeps < 1:
        raise ValueError(f"gpsexp-demo: plan_substeps={substeps} must be >= 1")
    for cond in task.conditions:
        task.physics(cond).model.opt.timestep = task.dt / substeps
    task.frame_skip = substeps
    return task


def make_demo(task, cond, cfg: dict, progress=None, plan=None):
    """(controller, X, U, info): steps 1-4 of the module docstring; ``plan``: the planner's task
    (default ``task``), ``task`` the plant. With ``cfg["nominal"]`` (a demonstration .npz) its
    (X, U) is the nominal and steps 1-3 are skipped."""
    from gpsexp.algos.ilqg import ILQG
    from gpsexp.sampling import rollout
    from gpsexp.tasks.base import resolve_data_file

    if cfg.get("tune") and not cfg["track"]:
        raise ValueError("gpsexp-demo: tune=... needs track=1 (it searches the tracking weights)")
    t0 = time.perf_counter()
    plan = task if plan is None else plan
    info = {}
    if cfg.get("nominal"):
        with np.load(resolve_data_file(cfg["nominal"]), allow_pickle=False) as z:
            X, U, K = z["X"].copy(), z["U"].copy(), z["K"].copy()
        if X.shape != (task.T, task.dX) or U.shape != (task.T, task.dU):
            raise ValueError(f"gpsexp-demo: nominal={cfg['nominal']}: X {X.shape}, U {U.shape}; the task needs "
                             f"({task.T}, {task.dX}), ({task.T}, {task.dU})")
        if not cfg["track"]:
            raise ValueError("gpsexp-demo: nominal=... needs track=1 (it only restabilizes a saved nominal)")
    else:
        K, k, X, U = mpc_gait(plan, plan.conditions[cond.index], cfg["horizon"], cfg["replan"], cfg["iters"],
                              cfg["mu"], cfg["w_pitch"], cfg["pitch_index"], cfg["init_iters"], progress,
                              plant=task)
        info["mpc_s"] = time.perf_counter() - t0
        Xr, Ur = rollout(task, cond, lambda t, x: K[t] @ x + k[t])
        info["replay_max_abs_diff"] = float(np.max(np.abs(Xr - X)))
        X, U = Xr, Ur
        if cfg["refine"]:
            algo = ILQG(task, {"output_var": cfg["var"]}, {"name": "none"}, 1, np.random.default_rng(0))
            c = algo.conds[cond.index]
            c.load_state_dict({"X": X, "U": U, "K": K, "J": c.objective(X, U), "mu": 1.0, "dmu": 1.0,
                               "converged": False, "failed": False})
            for _ in range(int(cfg["refine"])):
                algo.iterate()
            X, U, K = c.X, c.U, c.K
    if cfg["track"] and cfg["tune"]:  # step 4b: the tracking weights searched on the fall count
        t1 = time.perf_counter()
        chosen, score = tune_tracking(task, cond, X, U, cfg, cfg["tune"], cfg["tune_seed"], cfg["tune_n"])
        cfg = {**cfg, **chosen}
        info["tune"] = {**score, "seed": cfg["tune_seed"], "chosen": chosen, "tune_s": time.perf_counter() - t1}
    if cfg["track"]:  # step 4: full-horizon TVLQR tracking of (X, U)
        t1 = time.perf_counter()
        fx, fu = linearize_along(task, cond, X, U, eps=cfg["lin_eps"])
        Q, r = tracking_weights(task.dX, task.nq, cfg)
        K = tvlqr_gains(fx, fu, Q, r * np.eye(task.dU))
        info["track_s"] = time.perf_counter() - t1
        info["max_abs_gain"] = float(np.abs(K).max())
    ctrl = tracking_controller(X, U, K, cfg["var"])
    Xr, _ = rollout(task, cond, lambda t, x: ctrl.K[t] @ x + ctrl.k[t])
    info["nominal_max_abs_diff"] = float(np.max(np.abs(Xr - X)))  # the mean rollout is the nominal
    return ctrl, X, U, info


def save_demo(path, ctrl, X, U, info: dict) -> None:
    """Write the demonstration .npz: K, k, cov (the controller), X, U (its nominal), command and
    commit (strings, also in info) and info (JSON text)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, K=ctrl.K, k=ctrl.k, cov=ctrl.cov, X=X, U=U,
                        command=np.array(str(info.get("command", ""))), commit=np.array(str(info.get("commit", ""))),
                        info=np.array(json.dumps(info)))


def parse_args(argv: list[str], base: dict | None = None) -> dict:
    """{key: value} of ``schema.DemoConfig`` from ``base`` (the task config's ``demo:`` section)
    and the key=value arguments over it; ``plan.<path>=value`` arguments (e.g.
    ``plan.cost.1.target=1.0``) are collected under "plan": edits of the task config the planner
    optimizes (its cost), never of the plant or of the cost reported and saved. ValueError (one
    line) on an unknown key or a bad value."""
    import dataclasses

    from gpsexp.checks import ConfigError
    from gpsexp.commandline import parse
    from gpsexp.schema.commands import DemoConfig

    base = {k: v for k, v in dict(base or {}).items()}
    for key in ("task", "out"):
        if key in base:
            raise ValueError(f"gpsexp-demo: task config demo.{key}: not allowed there (a command line key)")
    try:
        cfg, _ = parse(DemoConfig, argv, "gpsexp-demo", prefix_keys=("plan",), base=base, base_prefix="demo.")
    except ConfigError as exc:
        raise ValueError(f"gpsexp-demo: {exc}") from None
    out = dataclasses.asdict(cfg)
    out["plan"] = {str(k): float(v) for k, v in (out["plan"] or {}).items()}
    if out["init"] is None:
        del out["init"]
    return out


EXAMPLES = ["gpsexp-demo task=walker", "gpsexp-demo task=walker nominal=walker_demo.npz tune=100",
            "gpsexp-demo task=walker horizon=40 plan.cost.1.target=1.0 out=my_demo.npz"]


def main(argv: list[str] | None = None) -> int:
    from omegaconf import OmegaConf

    from gpsexp.paths import conf_dir
    from gpsexp.tasks import make_task
    from gpsexp.tasks.base import DATA

    argv = sys.argv[1:] if argv is None else list(argv)
    if any(a in ("-h", "--help") for a in argv):
        from gpsexp.commandline import help_text
        from gpsexp.schema.commands import DemoConfig

        print(help_text("gpsexp-demo", DemoConfig, EXAMPLES, "a task's defaults are the demo: section of its "
                        "config (conf/task/walker.yaml)"))
        return 0
    commit = provenance.git_commit(short=False)  # the code that runs (read before anything can change the checkout)
    try:
        name = parse_args(argv)["task"]
        path = Path(conf_dir()) / "task" / f"{name}.yaml"
        if not path.is_file():
            raise ValueError(f"gpsexp-demo: unknown task {name!r}")
        tcfg = OmegaConf.to_container(OmegaConf.load(path))
        cfg = parse_args(argv, tcfg.get("demo"))
        if "init" in cfg:  # the planner's start: not the demonstration it is about to make
            tcfg["init"] = cfg["init"]
        elif "from" in (tcfg.get("init") or {}):
            raise ValueError(f"gpsexp-demo: task {name} starts from a file; give demo.init in its config")
        task = make_task(tcfg)
        pcfg = OmegaConf.create(tcfg)
        for key, val in cfg["plan"].items():
            if OmegaConf.select(pcfg, key, default=None) is None:
                raise ValueError(f"gpsexp-demo: plan.{key}: no such key in the task config")
            OmegaConf.update(pcfg, key, val)
        plan_task = make_task(OmegaConf.to_container(pcfg)) if cfg["plan"] or cfg["plan_substeps"] else task
        if cfg["plan_substeps"]:
            coarsen(plan_task, cfg["plan_substeps"])
    except ValueError as exc:
        print(f"gpsexp-demo: error: {str(exc).removeprefix('gpsexp-demo: ')}", file=sys.stderr)
        return 2
    out = Path(cfg["out"] or DATA / f"{cfg['task']}_demo.npz")
    cond = task.conditions[0]

    def progress(t, X, U):
        if t % 50 < cfg["replan"]:
            print(f"t {t:4d}/{task.T}  x {X[-1, 1]:6.3f} m  z {X[-1, 0]:+.3f}  pitch {X[-1, 2]:+.3f}", flush=True)

    try:
        ctrl, X, U, info = make_demo(task, cond, cfg, progress, plan=plan_task)
    except ValueError as exc:
        print(f"gpsexp-demo: error: {str(exc).removeprefix('gpsexp-demo: ')}", file=sys.stderr)
        return 2
    if "tune" in info:
        t = info["tune"]
        print(f"tracking weights searched ({t['tried']} settings, {t['n']} rollouts at var {cfg['var']:g}, seed "
              f"{t['seed']}): {t['falls']} of {t['n']} fall with " + ", ".join(f"{k}={v:.4g}" for k, v in t["chosen"].items()),
              flush=True)
    fell = bool(task.fallen(X[None])[0])
    info.update(command="gpsexp-demo " + " ".join(argv), commit=commit, settings=cfg,
                distance=float(X[-1, 1] - X[0, 1]), fell=fell,
                cost=float(task.cost(X[None], U[None], cond).sum()))
    if cfg["check_n"]:
        vs = sorted(set(CHECK_VARS) | {cfg["var"]})
        info["robustness"] = {"n": cfg["check_n"], "seed": cfg["check_seed"], "noise_sigma": 2.0,
                              "by_var": noise_robustness(task, cond, ctrl, vs, cfg["check_n"], cfg["check_seed"])}
        for v, r in info["robustness"]["by_var"].items():
            print(f"noise var {v}: {task.metric_name} {r['distance']:.2f} m (mean of {cfg['check_n']}), "
                  f"fall fraction {r['fall_fraction']:.2f}", flush=True)
    save_demo(out, ctrl, X, U, info)
    print(f"wrote {out}: distance {info['distance']:.3f} m in {task.T * task.dt:.1f} s, fell: {fell}, "
          f"cost {info['cost']:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
