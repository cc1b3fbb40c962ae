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
4. saved with covariance ``var`` I: K (T, dU, dX), k (T, dU), cov (T, dU, dU), X (T, dX) and
   U (T, dU) (the nominal), the command, the git commit and the settings (``info``, JSON).

Usage: ``gpsexp-demo task=walker [out=gpsexp/data/walker_demo.npz] [horizon=..] [replan=..] ...``
(``key=value`` for the keys of ``DEFAULTS``, ``plan.<key>=value`` for edits of the planner's
cost); the defaults of a task are the ``demo:`` section of its config (``conf/task/walker.yaml``),
including ``init``, the controller the planner starts from. A task config names the file as its initial
controller with ``init: {from: walker_demo.npz}``.
"""
from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

__all__ = ["DEFAULTS", "mpc_gait", "make_demo", "save_demo", "main"]

DEFAULTS = {"task": "walker", "out": None, "horizon": 50, "replan": 2, "iters": 1, "mu": 1e-3,
            "w_pitch": 0.0, "pitch_index": 2, "refine": 0, "var": 1e-4, "init_iters": 10,
            "plan_substeps": 0}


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
    """(controller, X, U, info): steps 1-3 of the module docstring; ``plan``: the planner's task
    (default ``task``), ``task`` the plant."""
    from gpsexp.algos.ilqg import ILQG, ILQG_DEFAULTS
    from gpsexp.lingauss import LinearGaussianController
    from gpsexp.sampling import rollout

    t0 = time.perf_counter()
    plan = task if plan is None else plan
    K, k, X, U = mpc_gait(plan, plan.conditions[cond.index], cfg["horizon"], cfg["replan"], cfg["iters"],
                          cfg["mu"], cfg["w_pitch"], cfg["pitch_index"], cfg["init_iters"], progress, plant=task)
    info = {"mpc_s": time.perf_counter() - t0}
    Xr, Ur = rollout(task, cond, lambda t, x: K[t] @ x + k[t])
    info["replay_max_abs_diff"] = float(np.max(np.abs(Xr - X)))
    X, U = Xr, Ur
    if cfg["refine"]:
        algo = ILQG(task, {**ILQG_DEFAULTS, "output_var": cfg["var"]}, {"name": "none"}, 0, np.random.default_rng(0))
        c = algo.conds[cond.index]
        c.load_state_dict({"X": X, "U": U, "K": K, "J": c.objective(X, U), "mu": 1.0, "dmu": 1.0,
                           "converged": False, "failed": False})
        for _ in range(int(cfg["refine"])):
            algo.iterate()
        X, U, K = c.X, c.U, c.K
        k = U - np.einsum("tux,tx->tu", K, X)
    cov = np.repeat(cfg["var"] * np.eye(task.dU)[None], task.T, 0)
    return LinearGaussianController(K, k, cov), X, U, info


def _git_commit() -> str:
    root = Path(__file__).resolve().parents[1]
    try:
        rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=10)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                               capture_output=True, text=True, timeout=10)
        if rev.returncode != 0:
            return "unknown"
        return rev.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def save_demo(path, ctrl, X, U, info: dict) -> None:
    """Write the demonstration .npz (K, k, cov, X, U, info as JSON text)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, K=ctrl.K, k=ctrl.k, cov=ctrl.cov, X=X, U=U, info=np.array(json.dumps(info)))


def parse_args(argv: list[str], base: dict | None = None) -> dict:
    """{key: value} of DEFAULTS updated by key=value arguments; ``plan.<path>=value`` arguments
    (e.g. ``plan.cost.1.target=1.0``) are collected under "plan": edits of the task config the
    planner optimizes (its cost), never of the plant or of the cost reported and saved."""
    cfg = dict(DEFAULTS)
    cfg["plan"] = {}
    for key, val in (base or {}).items():  # the task config's demo section
        if key == "plan":
            cfg["plan"].update({str(k): float(v) for k, v in dict(val).items()})
        elif key == "init":
            cfg["init"] = dict(val)
        elif key in DEFAULTS and key not in ("task", "out"):
            cfg[key] = type(DEFAULTS[key])(val)
        else:
            raise ValueError(f"gpsexp-demo: task config demo.{key}: unknown; allowed: plan, init, "
                             f"{', '.join(k for k in DEFAULTS if k not in ('task', 'out'))}")
    for a in argv:
        key, sep, val = a.partition("=")
        if sep and key.startswith("plan.") and len(key) > 5:
            try:
                cfg["plan"][key[5:]] = float(val)
            except ValueError:
                raise ValueError(f"gpsexp-demo: {key}={val!r} is not a number") from None
            continue
        if not sep or key not in DEFAULTS:
            raise ValueError(f"gpsexp-demo: bad argument {a!r}; use key=value with key in {', '.join(DEFAULTS)}")
        if key in ("task", "out"):
            cfg[key] = val
            continue
        try:
            cfg[key] = type(DEFAULTS[key])(float(val)) if isinstance(DEFAULTS[key], int) else float(val)
        except ValueError:
            raise ValueError(f"gpsexp-demo: {key}={val!r} is not a number") from None
    for key in ("horizon", "replan", "iters"):
        if cfg[key] < 1:
            raise ValueError(f"gpsexp-demo: {key}={cfg[key]} must be >= 1")
    if cfg["replan"] >= cfg["horizon"]:
        raise ValueError(f"gpsexp-demo: replan={cfg['replan']} must be below horizon={cfg['horizon']}")
    return cfg


def main(argv: list[str] | None = None) -> int:
    from omegaconf import OmegaConf

    from gpsexp.paths import conf_dir
    from gpsexp.tasks import make_task
    from gpsexp.tasks.base import DATA

    argv = sys.argv[1:] if argv is None else list(argv)
    commit = _git_commit()  # the code that runs (read before anything can change the checkout)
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
        print(f"error: {exc}", file=sys.stderr)
        return 2
    out = Path(cfg["out"] or DATA / f"{cfg['task']}_demo.npz")
    cond = task.conditions[0]

    def progress(t, X, U):
        if t % 50 < cfg["replan"]:
            print(f"t {t:4d}/{task.T}  x {X[-1, 1]:6.3f} m  z {X[-1, 0]:+.3f}  pitch {X[-1, 2]:+.3f}", flush=True)

    ctrl, X, U, info = make_demo(task, cond, cfg, progress, plan=plan_task)
    fell = bool(task.fallen(X[None])[0])
    info.update(command="gpsexp-demo " + " ".join(argv), commit=commit, settings=cfg,
                distance=float(X[-1, 1] - X[0, 1]), fell=fell,
                cost=float(task.cost(X[None], U[None], cond).sum()))
    save_demo(out, ctrl, X, U, info)
    print(f"wrote {out}: distance {info['distance']:.3f} m in {task.T * task.dt:.1f} s, fell: {fell}, "
          f"cost {info['cost']:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
