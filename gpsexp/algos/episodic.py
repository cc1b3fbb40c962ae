"""Episodic policy search from weighted rollouts: the shared core of the Figure 1/2 baselines.

REPS, RWR and CEM (Section 5.1) all (1) run N rollouts of the current policy with exploration
noise, (2) give every rollout a weight from its total cost, (3) refit the policy by weighted
maximum likelihood. "With Gaussian trajectories, CEM and RWR only differ in the weights": this
module holds the weightings' common pieces and the two refits,

* ``weighted_controller_fit``: the time-varying linear-Gaussian controller per time step by
  weighted linear regression of u_t on x_t (Figure 1);
* ``fit_policy_weighted``: the neural-network policy (``GaussianMLP``) by weighted maximum
  likelihood of the actions it took (Figure 2),

and ``Episodic``, the algorithm shell (sampling, evaluation, metrics, checkpoints) that the
concrete algorithms (``reps.REPS``, ``reps.REPSPseudo``, ``weighted.RWR``, ``weighted.CEM``) give a
weighting. The returns of a condition are R_n = -sum_t l(x_t, u_t) (total cost of rollout n).
"""
from __future__ import annotations

import math
import time

import numpy as np

from gpsexp.algos.base import (Configured, IterationLog, batch_summary, extras_summary,
                               policy_metrics, sample_metrics)
from gpsexp.algos.local import POLICY_INIT, spawn
from gpsexp.lingauss import LinearGaussianController
from gpsexp.sampling import sample_controller, sample_policy, smooth_noise

__all__ = ["effective_sample_size", "sample_kl", "weighted_controller_fit", "fit_policy_weighted", "Episodic"]

# Keys of the random streams spawned from the seed (gpsexp.algos.local.spawn); distinct from
# local.py's 0..3 so a baseline and algo=lqr with the same seed do not share noise by accident.
EPISODIC_NOISE, PSEUDO_NOISE = 10, 11



# ----------------------------------------------------------------------------- weights
def effective_sample_size(w: np.ndarray) -> float:
    """(sum w)^2 / sum w^2 of weights w (N,) >= 0: N for equal weights, 1 for a single one."""
    w = np.asarray(w, dtype=np.float64)
    return float(w.sum() ** 2 / np.sum(w**2))


def sample_kl(w: np.ndarray) -> float:
    """KL(q || p) of the reweighted sample distribution q_n = w_n / sum w against the sampling
    distribution p_n = 1/N (the quantity the REPS bound constrains), w (N,) >= 0."""
    w = np.asarray(w, dtype=np.float64)
    q = w / w.sum()
    nz = q > 0
    return float(np.sum(q[nz] * np.log(q[nz] * len(q))))


# ----------------------------------------------------------------------------- controller refit
def weighted_controller_fit(X: np.ndarray, U: np.ndarray, w: np.ndarray, prev: LinearGaussianController,
                            ridge: float = 1e-6, cov_floor: float = 1e-8, gain_ess: float = 0.0,
                            dof_correction: bool = False) -> LinearGaussianController:
    """Weighted ML refit of a time-varying linear-Gaussian controller, per time step.

    X (N, T, dX) states, U (N, T, dU) the actions the controller commanded, w (N,) >= 0 rollout
    weights, prev the controller that produced them. For each t, with q = w / sum w:
    (K_t, k_t) = argmin sum_n q_n |u_nt - K x_nt - k|^2 (weighted linear regression of u_t on
    x_t) and C_t = sum_n q_n r_nt r_nt^T + cov_floor I with the residuals r_nt.

    Where the weighted states do not span the state space (fewer effective samples than dX + 1,
    or a deterministic x_0), the regression is solved for the change K - prev.K_t with
    minimum norm (lstsq), so the gain keeps prev's value in the directions the data do not see;
    ``ridge`` adds ridge * Var_q(x_j) to the normal equations of that change (relative to each
    state dimension's weighted variance; 0 = plain least squares).

    Few effective samples (our additions, off by default): with ESS = (sum w)^2 / sum w^2 below
    ``gain_ess`` * (dX + 1) the gains are kept (K_t = prev.K_t) and only k_t, C_t are refit (the
    regression would interpolate the samples and leave no residual); ``dof_correction`` divides
    C_t by 1 - p / ESS (p = dX + 1 coefficients per action dim, or 1 with the gains kept), the
    usual degrees-of-freedom correction of a residual covariance, with ESS in place of N.
    """
    X = np.asarray(X, dtype=np.float64)
    U = np.asarray(U, dtype=np.float64)
    w = np.asarray(w, dtype=np.float64)
    N, T, dX = X.shape
    dU = U.shape[-1]
    if U.shape != (N, T, dU) or w.shape != (N,):
        raise ValueError(f"weighted_controller_fit: X {X.shape}, U {U.shape}, w {w.shape} do not agree")
    if (w < 0).any() or not np.isfinite(w).all() or not w.sum() > 0:
        raise ValueError("weighted_controller_fit: weights must be finite, >= 0, with a positive sum")
    if prev.K.shape != (T, dU, dX):
        raise ValueError(f"weighted_controller_fit: prev.K has shape {prev.K.shape}, expected {(T, dU, dX)}")
    q = w / w.sum()
    ess = 1.0 / np.sum(q**2)
    fit_gains = ess >= gain_ess * (dX + 1)
    p = dX + 1 if fit_gains else 1
    scale = 1.0 / max(1.0 - p / ess, 1e-3) if dof_correction and ess > 1 + 1e-9 else 1.0
    sq = np.sqrt(q)[:, None]
    K = prev.K.copy()
    k = np.empty((T, dU))
    cov = np.empty((T, dU, dU))
    for t in range(T):
        x, u = X[:, t], U[:, t]
        xbar = q @ x
        if fit_gains:
            xc = x - xbar
            r = u - x @ prev.K[t].T  # the action minus prev's feedback: regress the change of K on x
            rc = r - q @ r
            A, b = sq * xc, sq * rc
            if ridge > 0:
                var = q @ xc**2
                A = np.vstack([A, np.diag(np.sqrt(ridge * var))])
                b = np.vstack([b, np.zeros((dX, dU))])
            K[t] = prev.K[t] + np.linalg.lstsq(A, b, rcond=None)[0].T  # (dU, dX), minimum norm change
        k[t] = q @ u - K[t] @ xbar
        res = u - x @ K[t].T - k[t]
        C = scale * ((q[:, None] * res).T @ res)
        cov[t] = 0.5 * (C + C.T) + cov_floor * np.eye(dU)
    return LinearGaussianController(K, k, cov)


# ----------------------------------------------------------------------------- network refit
def fit_policy_weighted(policy, obs: np.ndarray, U: np.ndarray, w: np.ndarray, iterations: int = 50,
                        tolerance: float = 1e-7, history: int = 10, min_std: float = 1e-4,
                        train_dtype: str = "float32", **train_kw) -> dict:
    """Weighted maximum likelihood refit of a ``GaussianMLP`` (in place), warm-started.

    obs (P, dO) observations, U (P, dU) the actions the policy (or the controller that
    generated the data) took there, w (P,) >= 0 point weights (a rollout's weight on each of its
    steps). Maximizes sum_i w_i log N(u_i | mu(o_i), diag(sigma^2)): the mean by
    ``gpsexp.policy.train_policy`` with targets u_i and the current precision sigma^-2 (its
    objective is then the weighted squared error in sigma^-2 units plus a sigma-only constant, and
    its closed-form std leaves sigma as it is), then the closed form
    sigma_j^2 = sum_i w_i (u_ij - mu_j(o_i))^2 / sum_i w_i (floored at min_std). The observation
    normalization is set from the data at the first fit (or refitted, per ``train_kw``).
    train_dtype and ``train_kw`` (optimizer, lr, weight_decay, batch_size, refit_normalization):
    train_policy's. Returns {loss_before,
    loss_after, iterations} of train_policy's objective.
    """
    import torch

    from gpsexp.policy import train_policy

    obs = np.asarray(obs, dtype=np.float64)
    U = np.asarray(U, dtype=np.float64)
    w = np.asarray(w, dtype=np.float64)
    if obs.ndim != 2 or U.ndim != 2 or w.shape != (obs.shape[0],) or U.shape[0] != obs.shape[0]:
        raise ValueError(f"fit_policy_weighted: obs {obs.shape}, U {U.shape}, w {w.shape} do not agree")
    if (w < 0).any() or not w.sum() > 0:
        raise ValueError("fit_policy_weighted: weights must be >= 0 with a positive sum")
    keep = w > 0
    obs, U, q = obs[keep], U[keep], w[keep] / w[keep].sum()
    prec = np.diag(np.exp(-2.0 * policy.log_std.detach().numpy()))
    info = train_policy(policy, obs, U, np.broadcast_to(prec, (len(q),) + prec.shape), q,
                        iterations=int(iterations), tolerance=tolerance, history=int(history),
                        train_dtype=train_dtype, **train_kw)
    d = U - policy.numpy_policy().mean(obs)
    var = np.maximum(q @ (d * d), min_std**2)
    with torch.no_grad():
        policy.log_std.copy_(torch.from_numpy(0.5 * np.log(var)))
    return {"loss_before": info["loss_before"], "loss_after": info["loss_after"], "iterations": info["iterations"]}


# ----------------------------------------------------------------------------- the algorithm shell
class Episodic(Configured):
    """Sample, weight, refit: the loop shared by REPS, REPS (20 + 500), RWR and CEM.

    policy="lingauss" (Figure 1): one time-varying linear-Gaussian controller per training
    condition, starting at ``task.init_controller`` (as algo=lqr), sampled with smoothed noise
    (``noise_sigma`` steps), refit by ``weighted_controller_fit``; the noise-free rollout of each
    controller's mean is the evaluation (eval_<metric>, not counted).
    policy="nn" (Figure 2): the ``GaussianMLP`` of algo=gps (architecture from ``network``, the
    algo.policy keys), one network for all training conditions. Iteration 1 samples the initial
    controllers (the paper: "initialized with samples from this controller") and fits the net to
    them by weighted ML; later iterations sample the net with its own noise (std exp(log_std)
    times smoothed unit noise). The net is evaluated noise-free on the train (policy_<metric>)
    and test (test_<metric>) conditions. Only real rollouts count as samples.

    Subclasses implement ``weights(batch, m) -> (w (N,), diag dict)`` and may override
    ``training_data(batch, m)`` (REPS (20 + 500) adds pseudo-rollouts there).
    """

    def __init__(self, task, cfg=None, prior=None, samples=None, rng=None, **options):
        super().__init__(task, cfg, prior, samples, rng, **options)
        if not task.conditions:
            raise ValueError(f"algo={self.cfg.name}: task {task.name} has no training conditions")
        M = len(task.conditions)
        self.ctrls = [task.init_controller(c) for c in task.conditions]
        self.noise_rngs = [spawn(rng, EPISODIC_NOISE, m) for m in range(M)]
        self.policy = None
        if self.cfg.policy == "nn":
            self._make_policy(rng)
        self.setup(rng)

    # -- hooks ------------------------------------------------------------------------------
    def setup(self, rng: np.random.Generator) -> None:
        """Subclass state built after the common one (e.g. the dynamics prior)."""

    def weights(self, R: np.ndarray, m: int) -> tuple[np.ndarray, dict]:
        """Rollout weights w (N,) >= 0 from the returns R (N,) = -total cost, and diagnostics."""
        raise NotImplementedError

    def training_data(self, batch, m: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
        """(X, U_cmd, R) the refit uses for condition m, and diagnostics: the real rollouts."""
        return batch.X, batch.U_cmd, -batch.cost.sum(axis=1), {}

    # -- network -----------------------------------------------------------------------------
    def _make_policy(self, rng) -> None:
        from gpsexp.policy import make_network

        self.net = self.cfg.network
        if self.net.clock:
            raise ValueError(f"algo.network.clock={self.net.clock}: a clocked network is for algo=gps and algo=mdgps "
                             f"(algo.policy.clock); algo={self.cfg.name}'s network is stationary (clock=0)")
        seed = int(spawn(rng, POLICY_INIT).integers(2**62))
        self.policy = make_network(self.net, self.task.dO, self.task.dU, seed)

    # -- one iteration -----------------------------------------------------------------------
    def _noise(self, m: int) -> np.ndarray:
        c, t = self.cfg, self.task
        return smooth_noise(self.noise_rngs[m], self.N, t.T, t.dU, c.noise_sigma, c.noise_renormalize)

    def _sample(self, m: int, npol):
        cond = self.task.conditions[m]
        if npol is None:
            return sample_controller(self.task, cond, self.ctrls[m], self._noise(m))
        return sample_policy(self.task, cond, npol, self._noise(m))

    def iterate(self) -> IterationLog:
        task, c = self.task, self.cfg
        nn = self.policy is not None
        npol = self.policy.numpy_policy() if nn and self.iteration > 0 else None
        times = {"time/sample_s": 0.0, "time/fit_s": 0.0, "time/opt_s": 0.0}
        batches, evals, diags, fit_data = {}, {}, [], []
        for m, cond in enumerate(task.conditions):
            t0 = time.perf_counter()
            batches[cond.label] = batch = self._sample(m, npol)
            if not nn:
                zeros = np.zeros((1, task.T, task.dU))
                evals[cond.label] = sample_controller(task, cond, self.ctrls[m], zeros)
            t1 = time.perf_counter()
            X, U, R, d_data = self.training_data(batch, m)
            t2 = time.perf_counter()
            w, d = self.weights(R, m)
            d = {**d_data, **d, "ess": effective_sample_size(w), "sample_kl": sample_kl(w)}
            if not nn:
                self.ctrls[m] = weighted_controller_fit(X, U, w, self.ctrls[m], c.ridge, c.cov_floor,
                                                        c.gain_ess, c.dof_correction)
            else:
                fit_data.append((task.observe(X).reshape(-1, task.dO), U.reshape(-1, task.dU),
                                 np.repeat(w / w.sum(), task.T)))
            t3 = time.perf_counter()
            diags.append(d)
            times["time/sample_s"] += t1 - t0
            times["time/fit_s"] += t2 - t1
            times["time/opt_s"] += t3 - t2
        metrics = {}
        if nn:
            t0 = time.perf_counter()
            obs, U, w = (np.concatenate(a) for a in zip(*fit_data))
            from gpsexp.policy.options import train_kwargs

            kw = train_kwargs(self.net, first=self.iteration == 0)
            if self.net.optimizer == "lbfgs":  # the LBFGS budget is fit_iterations (init_iterations at least, first)
                kw["iterations"] = (max(c.fit_iterations, self.net.init_iterations) if self.iteration == 0
                                    else c.fit_iterations)
            info = fit_policy_weighted(self.policy, obs, U, w, min_std=c.min_std, **kw)
            t1 = time.perf_counter()
            npol = self.policy.numpy_policy()
            zeros = np.zeros((1, task.T, task.dU))
            evals = {label: sample_policy(task, cd, npol, zeros) for label, cd in task.conditions_by_label().items()}
            times["time/policy_fit_s"] = t1 - t0
            times["time/eval_s"] = time.perf_counter() - t1
            metrics.update({"diag/policy_loss": info["loss_after"], "diag/policy_lbfgs_iterations": info["iterations"],
                            "diag/policy_std": float(np.mean(npol.std))})
        return self._log(batches, evals, diags, metrics, times)

    def _log(self, batches, evals, diags, extra, times) -> IterationLog:
        task = self.task
        name = task.metric_name
        labels = [c.label for c in task.conditions]
        if self.policy is None:
            metrics = sample_metrics(name, batches, evals)
        else:
            s = batch_summary("", batches)
            metrics = {name: s["metric"], "cost": s["cost"], **policy_metrics(task, evals, labels)}
        for label, b in batches.items():
            metrics[f"{name}/{label}"] = float(np.mean(b.metric))
        metrics.update(extras_summary(task, batches))  # the walker's fall_fraction, as algo=gps logs it
        for key in diags[0]:
            metrics[f"diag/{key}"] = float(np.mean([d[key] for d in diags]))
        if self.policy is None:
            metrics["diag/controller_std"] = float(np.mean([np.sqrt(np.diagonal(c.cov, axis1=1, axis2=2)).mean()
                                                            for c in self.ctrls]))
        metrics.update(extra)
        metrics.update(times)
        log = IterationLog(self.iteration, self.N * len(task.conditions), metrics, evals)
        self.iteration += 1
        return log

    # -- artifacts and checkpoints -------------------------------------------------------------
    def models(self) -> dict:
        """The network (policy=nn) as an MLflow model at the end of a run."""
        return {} if self.policy is None else {"policy": (self.policy, np.zeros((2, self.task.dO)))}

    def snapshot(self) -> dict:
        if self.policy is None:
            return {"ctrl": [c.state_dict() for c in self.ctrls]}
        return {"policy": self.policy.to_arrays(), "policy_config": self.policy.config()}

    def extra_state(self) -> dict:
        return {}

    def load_extra_state(self, d: dict) -> None:
        pass

    def state_dict(self) -> dict:
        return {"iteration": self.iteration, "ctrls": [c.state_dict() for c in self.ctrls],
                "noise_rngs": [r.bit_generator.state for r in self.noise_rngs],
                "policy": None if self.policy is None else self.policy.to_arrays(),
                "extra": self.extra_state()}

    def load_state_dict(self, state: dict) -> None:
        self.iteration = int(state["iteration"])
        self.ctrls = [LinearGaussianController.from_state_dict(d) for d in state["ctrls"]]
        for r, s in zip(self.noise_rngs, state["noise_rngs"]):
            r.bit_generator.state = s
        if self.policy is not None and state["policy"] is not None:
            self.policy.load_arrays(state["policy"])
        self.load_extra_state(state.get("extra") or {})
