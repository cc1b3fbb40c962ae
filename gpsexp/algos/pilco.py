"""``algo=pilco``: PILCO (Deisenroth & Rasmussen, ICML 2011), the model-based baseline of Figure 1.

Per iteration and condition: N real rollouts of the current linear-Gaussian controller (the same
smoothed exploration noise as ``algo=lqr``); a Gaussian-process dynamics model (``gpsexp.gp``:
one SE-ARD GP per state dimension predicting x_{t+1} - x_t from (x_t, u_t), hyperparameters by
maximum marginal likelihood) on a subset of all transitions seen so far; then L-BFGS on the
controller's mean parameters (K_t, k_t) of the expected saturating cost, whose value and gradient
come from analytic moment matching of the state distribution through the GP over the horizon
(torch autograd through the whole propagation).

Choices (the keys of schema.algos.PILCOConfig):
* Controller: time-varying linear u_t = K_t x_t + k_t + N(0, C_t) by default, the class every
  method of Figure 1 optimizes (and that of the task's initial controller); ``controller:
  time_invariant`` (one K, k: the original PILCO linear policy) is an option. C_t stays the
  initial controller's covariance (PILCO's policy is deterministic: the noise is exploration,
  and it is propagated through the model as part of the action distribution).
* GP training set: ``gp_points`` transitions drawn uniformly without replacement from all
  transitions collected so far on that condition (a fresh draw each iteration, from the
  algorithm's own random stream).
* Saturating cost c(x) = 1 - exp(-1/2 (x - x*)^T W (x - x*) / sigma_c^2), derived from the task's
  cost terms (``saturating_target``); the action term of the task cost is not part of it.
* Moment matching ignores MuJoCo's action clamp (the model sees applied actions, the controller's
  Gaussian is unclamped).
"""
from __future__ import annotations

import time

import numpy as np
import torch
from scipy.optimize import minimize
from torch.utils.checkpoint import checkpoint

from gpsexp import gp as gplib
from gpsexp.algos.base import Configured, IterationLog, sample_metrics
from gpsexp.algos.local import NOISE, spawn
from gpsexp.lingauss import LinearGaussianController
from gpsexp.schema import PILCOConfig
from gpsexp.sampling import sample_controller, smooth_noise

__all__ = ["PILCO", "saturating_target", "trajectory_cost", "optimize_controller",
           "select_subset", "transitions"]

GP_SUBSET = 20  # key of the GP-subset random stream (spawn(rng, GP_SUBSET, m)); local.py uses 0..3

CONTROLLERS = ("time_varying", "time_invariant")


# -- the saturating cost from the task's cost terms ------------------------------------------
def _inverse_kinematics(task, cond, term, iterations: int) -> tuple[np.ndarray, np.ndarray]:
    """(q*, J*): joint angles whose point p(q*) hits the target of ``term`` (damped Gauss-Newton
    from the initial pose), and the point Jacobian there (rows: the term's dims)."""
    nq = task.dX // 2
    dims = list(range(3)) if term.dims is None else list(term.dims)
    x = cond.x0.copy()

    def kin(x):
        k = task.kinematics(x[None, None], cond, jacobian=True)
        return (k["point"][0, 0, dims] - np.asarray(k["target"])[dims]), k["point_jac"][0, 0][dims]

    e, J = kin(x)
    lam = 1e-3
    for _ in range(iterations):
        if np.linalg.norm(e) < 1e-7:
            break
        H = J.T @ J
        dq = -np.linalg.solve(H + lam * (np.trace(H) / nq + 1e-12) * np.eye(nq), J.T @ e)
        xn = x.copy()
        xn[:nq] += dq
        en, Jn = kin(xn)
        if np.linalg.norm(en) < np.linalg.norm(e):
            x, e, J, lam = xn, en, Jn, max(lam / 3, 1e-9)
        else:
            lam *= 10
    return x[:nq], J


def saturating_target(task, cond, cfg) -> tuple[np.ndarray, np.ndarray]:
    """(x* (dX,), W (dX, dX)) of the saturating cost 1 - exp(-1/2 (x - x*)^T W (x - x*)).

    Derived from the task's cost terms (no task names): a point term wp l12(p(q) - p*) becomes
    wp |J* (q - q*)|^2 + wp joint_weight (tr(J*^T J*) / nq) |q - q*|^2 on the joint angles, with q*
    the inverse kinematics solution nearest the initial pose (damped Gauss-Newton on
    task.kinematics) and J* the point Jacobian there: the end-effector distance linearized at the
    target, plus a small joint-space term so that the null space of J* is not free; a state term
    1/2 w (x_i - target)^2 becomes w (x_i - target)^2; action terms are dropped. Velocities have
    no target. The width: W is divided by sigma_c^2 with sigma_c = cost_width times the initial
    state's distance in that metric, so the cost is 1 - exp(-1/(2 cost_width^2)) at x0.
    """
    dX = task.dX
    nq = dX // 2
    xs = cond.x0.astype(np.float64).copy()
    W = np.zeros((dX, dX))
    used = 0
    for term in task.cost_terms:
        if hasattr(term, "wp"):  # a point cost on the end effector (PointL12Cost)
            q, J = _inverse_kinematics(task, cond, term, cfg.ik_iterations)
            H = J.T @ J
            W[:nq, :nq] += term.wp * (H + cfg.joint_weight * np.trace(H) / nq * np.eye(nq))
            xs[:nq] = q
            used += 1
        elif hasattr(term, "index") and hasattr(term, "target"):  # StateTargetCost
            i = term.index % dX
            W[i, i] += term.weight
            xs[i] = term.target
            used += 1
    if not used:
        raise ValueError(f"algo=pilco: task {task.name} has no point or state-target cost term to derive "
                         "the saturating cost from")
    e = cond.x0 - xs
    d2 = float(e @ W @ e)
    if d2 <= 0:
        raise ValueError(f"algo=pilco: task {task.name} condition {cond.label} starts at its target; "
                         "the saturating cost width is undefined")
    sigma2 = cfg.cost_width ** 2 * d2
    return xs, W / sigma2


# -- data ------------------------------------------------------------------------------------
def transitions(X: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """GP inputs (x_t, u_t) (n, dX+dU) and targets x_{t+1} - x_t (n, dX) from rollouts X (N, T, dX),
    U (N, T, dU); n = N (T - 1)."""
    inp = np.concatenate([X[:, :-1], U[:, :-1]], axis=-1)
    out = X[:, 1:] - X[:, :-1]
    return inp.reshape(-1, inp.shape[-1]), out.reshape(-1, out.shape[-1])


def select_subset(n: int, size: int, rng: np.random.Generator) -> np.ndarray:
    """Indices of the GP training set: ``size`` of n transitions uniformly without replacement
    (all of them, in order, if n <= size)."""
    if n <= size:
        return np.arange(n)
    return np.sort(rng.choice(n, size=size, replace=False))


# -- moment-matching rollout and the controller optimization ----------------------------------
def _step(gp, noise, dX, m, S, K, k, cov, keep=False):
    """One time step: p(x_t) = N(m, S), u_t = K x_t + k + N(0, cov) -> p(x_{t+1}) = N(m', S')
    (``keep``: see gp.moment_match)."""
    um = K @ m + k
    SK = S @ K.T
    Su = K @ SK + cov
    mu = torch.cat([m, um])
    Sig = torch.cat([torch.cat([S, SK], 1), torch.cat([SK.T, Su], 1)], 0)
    M, Sd, C = gplib.moment_match(gp, mu, Sig, noise, keep)
    Cx = C[:dX]
    Sn = S + Sd + Cx + Cx.T
    return m + M, 0.5 * (Sn + Sn.T)


def trajectory_cost(gp: gplib.GP, x0, K, k, cov, target, W, noise: bool = True, checkpoint_steps: bool = True):
    """Mean over t = 1..T-1 of E[c(x_t)] under the moment-matched state distributions.

    x0 (dX,) known initial state; K (T, dU, dX), k (T, dU), cov (T, dU, dU) torch tensors (the
    last step's action is not simulated); target (dX,), W (dX, dX). With ``checkpoint_steps``
    each step's graph is recomputed in the backward pass (memory O(T) states instead of O(T)
    step graphs). Returns (cost, means (T, dX), covariances (T, dX, dX)).
    """
    dX = x0.shape[0]
    m, S = x0, torch.zeros(dX, dX, dtype=gplib.DTYPE)
    ms, Ss, costs = [m], [S], []
    for t in range(K.shape[0] - 1):
        if checkpoint_steps and torch.is_grad_enabled():
            # recomputed in the backward pass one step at a time: that step keeps its Q matrices
            m, S = checkpoint(_step, gp, noise, dX, m, S, K[t], k[t], cov[t], True, use_reentrant=False)
        else:
            m, S = _step(gp, noise, dX, m, S, K[t], k[t], cov[t])
        ms.append(m)
        Ss.append(S)
        costs.append(gplib.expected_saturating_cost(m, S, target, W))
    return torch.stack(costs).mean(), torch.stack(ms), torch.stack(Ss)


def optimize_controller(gp: gplib.GP, x0, ctrl: LinearGaussianController, target, W, maxiter: int,
                        time_varying: bool = True, noise: bool = True, checkpoint_steps: bool = True):
    """L-BFGS (scipy L-BFGS-B, torch gradients) on the controller means of the expected cost.

    Returns (new controller, J before, J after, scipy result). time_varying: K_t, k_t per step;
    else one K, k (initialized from step 0). The covariance stays ctrl.cov.
    """
    T, dU, dX = ctrl.K.shape
    x0t, tgt, Wt = gplib._t(x0), gplib._t(target), gplib._t(W)
    cov = gplib._t(ctrl.cov)
    if time_varying:
        theta0 = np.concatenate([ctrl.K.ravel(), ctrl.k.ravel()])
    else:
        theta0 = np.concatenate([ctrl.K[0].ravel(), ctrl.k[0].ravel()])

    def unpack(th):
        if time_varying:
            return th[: T * dU * dX].reshape(T, dU, dX), th[T * dU * dX:].reshape(T, dU)
        K = th[: dU * dX].reshape(dU, dX)
        return K.expand(T, dU, dX), th[dU * dX:].expand(T, dU)

    values = []

    def fun(theta):
        th = torch.tensor(theta, dtype=gplib.DTYPE, requires_grad=True)
        J = trajectory_cost(gp, x0t, *unpack(th), cov, tgt, Wt, noise, checkpoint_steps)[0]
        if not torch.isfinite(J):
            values.append(1e6)
            return 1e6, np.zeros_like(theta)
        J.backward()
        values.append(float(J.detach()))
        return values[-1], th.grad.numpy().copy()

    # gtol/ftol 0: the iteration budget decides (the mean saturating cost is O(1) with small
    # gradients, below scipy's default tolerances long before the optimum)
    res = minimize(fun, theta0, jac=True, method="L-BFGS-B",
                   options={"maxiter": int(maxiter), "gtol": 0.0, "ftol": 0.0})
    J0 = values[0] if values else float("inf")  # L-BFGS-B evaluates theta0 first
    theta = res.x if res.fun <= J0 else theta0  # never return a worse point than the start
    K, k = unpack(torch.tensor(theta))
    new = LinearGaussianController(K.numpy().copy(), k.numpy().copy(), ctrl.cov.copy())
    return new, J0, float(min(res.fun, J0)), res


class _Condition:
    """One condition's controller, saturating-cost target, data and random streams."""

    def __init__(self, task, m: int, cfg, rng: np.random.Generator):
        self.task, self.m, self.cond = task, m, task.conditions[m]
        self.ctrl = task.init_controller(self.cond)
        self.target, self.W = saturating_target(task, self.cond, cfg)
        self.noise_rng = spawn(rng, NOISE, m)
        self.subset_rng = spawn(rng, GP_SUBSET, m)
        self.X = np.zeros((0, task.T, task.dX))
        self.U = np.zeros((0, task.T, task.dU))

    def collect(self, N: int, cfg):
        """N rollouts of the controller with smoothed exploration noise, added to the condition's
        data, and one noise-free rollout: (batch, evaluation batch)."""
        task = self.task
        noise = smooth_noise(self.noise_rng, N, task.T, task.dU, cfg.noise_sigma, cfg.noise_renormalize)
        batch = sample_controller(task, self.cond, self.ctrl, noise)
        ev = sample_controller(task, self.cond, self.ctrl, np.zeros((1, task.T, task.dU)))
        self.X = np.concatenate([self.X, batch.X])
        self.U = np.concatenate([self.U, batch.U])
        return batch, ev

    def fit_model(self, cfg) -> tuple[gplib.GP, float]:
        """The GP dynamics model on ``gp_points`` of all transitions so far: (model, negative log
        marginal likelihood)."""
        inp, out = transitions(self.X, self.U)
        idx = select_subset(len(inp), cfg.gp_points, self.subset_rng)
        hyp, nlml = gplib.fit_hyperparameters(inp[idx], out[idx], maxiter=cfg.gp_maxiter)
        return gplib.GP(inp[idx], out[idx], hyp), nlml

    def state_dict(self) -> dict:
        return {"ctrl": self.ctrl.state_dict(), "X": self.X, "U": self.U,
                "noise_rng": self.noise_rng.bit_generator.state, "subset_rng": self.subset_rng.bit_generator.state}

    def load_state_dict(self, d: dict) -> None:
        self.ctrl = LinearGaussianController.from_state_dict(d["ctrl"])
        self.X, self.U = np.asarray(d["X"], dtype=np.float64), np.asarray(d["U"], dtype=np.float64)
        self.noise_rng.bit_generator.state = d["noise_rng"]
        self.subset_rng.bit_generator.state = d["subset_rng"]


class PILCO(Configured):
    """PILCO with a GP dynamics model per condition and a linear-Gaussian controller.

    Options: ``schema.PILCOConfig``. The prior config is not used (the GP is the model). Refuses
    tasks with more than ``max_state_dim`` state dimensions (the moment matching costs O(dX^2 n^2
    (dX+dU)) per time step: impractical on the octopus, dX = 50).
    """

    Config = PILCOConfig

    def __init__(self, task, cfg=None, prior=None, samples=None, rng=None, **options):
        super().__init__(task, cfg, prior, samples, rng, **options)
        if task.dX > self.cfg.max_state_dim:
            raise ValueError(f"algo=pilco refuses task {task.name}: dX={task.dX} > algo.max_state_dim="
                             f"{self.cfg.max_state_dim} (moment matching over {task.dX}x{task.dX} output pairs "
                             "is impractical; the paper did not run PILCO there either)")
        self.conds = [_Condition(task, m, self.cfg, rng) for m in range(len(task.conditions))]

    def iterate(self) -> IterationLog:
        task, cfg = self.task, self.cfg
        times = {"time/sample_s": 0.0, "time/fit_s": 0.0, "time/opt_s": 0.0}
        batches, evals, diags = {}, {}, []
        for c in self.conds:
            label = c.cond.label
            t0 = time.perf_counter()
            batch, evals[label] = c.collect(self.N, cfg)
            batches[label] = batch
            J_act = float(gplib.saturating_cost(batch.X[:, 1:], c.target, c.W).mean())
            t1 = time.perf_counter()
            model, nlml = c.fit_model(cfg)
            t2 = time.perf_counter()
            c.ctrl, J_prev, J_pred, res = optimize_controller(
                model, c.cond.x0, c.ctrl, c.target, c.W, cfg.policy_maxiter,
                time_varying=cfg.controller == "time_varying", noise=cfg.process_noise,
                checkpoint_steps=cfg.checkpoint_steps)
            t3 = time.perf_counter()
            times["time/sample_s"] += t1 - t0
            times["time/fit_s"] += t2 - t1
            times["time/opt_s"] += t3 - t2
            n = model.X.shape[0]  # the GP's training points
            diags.append({"J_prev": J_prev, "J_pred": J_pred, "J_act": J_act, "gp_points": n,
                          "gp_nlml": nlml / (n * task.dX), "lbfgs_iterations": res.nit,
                          "lbfgs_evaluations": res.nfev})
        name = task.metric_name
        metrics = sample_metrics(name, batches, evals)
        for key in diags[0]:
            metrics[f"diag/{key}"] = float(np.mean([d[key] for d in diags]))
        metrics["diag/predicted_improvement"] = metrics["diag/J_prev"] - metrics["diag/J_pred"]
        metrics.update(times)
        log = IterationLog(self.iteration, self.N * len(task.conditions), metrics, evals)
        self.iteration += 1
        return log

    # -- checkpoints ---------------------------------------------------------------------
    def snapshot(self) -> dict:
        """What the per-iteration checkpoint artifact keeps: the controllers (plain data)."""
        return {"ctrl": [c.ctrl.state_dict() for c in self.conds]}

    def state_dict(self) -> dict:
        return {"iteration": self.iteration, "conds": [c.state_dict() for c in self.conds]}

    def load_state_dict(self, state: dict) -> None:
        self.iteration = int(state["iteration"])
        for c, d in zip(self.conds, state["conds"]):
            c.load_state_dict(d)
