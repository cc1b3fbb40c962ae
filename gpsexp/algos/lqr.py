"""``algo=lqr``: trajectory optimization under unknown dynamics (Section 3; "ours" in Figure 1).

Per iteration and condition: N rollouts of the current linear-Gaussian controller with smoothed
exploration noise; cost expansion around the samples; dynamics fit (plain regression, or with
the GMM background prior over the current and previous iterations' samples, Section 3.2);
step-size adaptation from predicted vs actual improvement; the KL-constrained update (Section 3.1).
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from gpsexp import dynamics, lqg, trajopt
from gpsexp.algos.base import IterationLog, batch_summary, rng_state, set_rng_state
from gpsexp.lingauss import LinearGaussianController, LinearGaussianDynamics, QuadraticCost
from gpsexp.sampling import sample_controller, smooth_noise

__all__ = ["LQR", "make_dynamics_prior"]


def make_dynamics_prior(prior_cfg: dict, rng: np.random.Generator):
    """(prior, fit_window) from the prior config group (keys other than name go to the prior).

    prior=none: (None, window): plain per-step regression, pooled over steps t-w..t+w when the
    config's ``window`` w > 0; prior=gmm: ``dynamics.GMMPrior``; prior=window:
    ``dynamics.WindowPrior`` (our per-time-step extension); both with fit_window 0.
    """
    cfg = dict(prior_cfg or {})
    name = cfg.pop("name", "none")
    if name == "none":
        window = dynamics.check_window(cfg.pop("window", 0))
        if cfg:
            raise ValueError(f"prior=none: unknown parameters {sorted(cfg)}; allowed: window")
        return None, window
    if name == "window":
        return dynamics.WindowPrior(**cfg), 0
    if name != "gmm":
        raise ValueError(f"unknown prior {name!r}; allowed: gmm, none, window")
    return dynamics.GMMPrior(rng=rng, **cfg), 0


@dataclass
class _Model:
    """The controller that produced a batch, with the dynamics and cost fitted to that batch,
    and J_pred: the Laplace cost the KL step predicted for its new controller under them."""

    ctrl: LinearGaussianController
    dyn: LinearGaussianDynamics
    cost: QuadraticCost
    J_pred: float

    def state_dict(self) -> dict:
        return {"ctrl": self.ctrl.state_dict(), "dyn": self.dyn.state_dict(),
                "cost": {"Cm": self.cost.Cm, "cv": self.cost.cv, "cc": self.cost.cc},
                "J_pred": self.J_pred}

    @classmethod
    def from_state_dict(cls, d: dict) -> "_Model":
        return cls(LinearGaussianController.from_state_dict(d["ctrl"]),
                   LinearGaussianDynamics.from_state_dict(d["dyn"]), QuadraticCost(**d["cost"]),
                   float(d["J_pred"]))


class LQR:
    """KL-constrained LQR on fitted time-varying linear dynamics, one controller per condition.

    cfg: kl_step (epsilon per time step; the total bound is kl_step * step_mult * T),
    min_step_mult, max_step_mult (bounds of the adapted step_mult; default floor 1.0, see
    conf/algo/lqr.yaml), init_eta, noise_sigma (time steps), noise_renormalize,
    regularization (of the dynamics fit), eta_min, eta_max.
    """

    def __init__(self, task, cfg: dict, prior_cfg: dict, samples: int, rng: np.random.Generator):
        self.task = task
        self.cfg = {"kl_step": 0.2, "min_step_mult": 1.0, "max_step_mult": 10.0, "init_eta": 1.0,
                    "noise_sigma": 2.0, "noise_renormalize": True, "regularization": 1e-6,
                    "eta_min": 1e-8, "eta_max": 1e16, **{k: v for k, v in cfg.items()
                                                          if k not in ("name", "_target_")}}
        if int(samples) < 1:
            raise ValueError(f"samples must be a positive integer, got {samples}")
        self.N = int(samples)
        self.rng = rng
        self.iteration = 0
        self.ctrl = [task.init_controller(c) for c in task.conditions]
        self.eta = [float(self.cfg["init_eta"])] * len(task.conditions)
        self.step_mult = [1.0] * len(task.conditions)
        self.prev: list[_Model | None] = [None] * len(task.conditions)
        made = [make_dynamics_prior(prior_cfg, rng) for _ in task.conditions]
        self.priors = [p for p, _ in made]
        self.fit_window = made[0][1] if made else 0

    def _fit(self, m: int, batch) -> tuple[LinearGaussianDynamics, QuadraticCost]:
        cond = self.task.conditions[m]
        cost = self.task.cost_expansion(batch.X, batch.U, cond)
        prior = self.priors[m]
        if prior is not None:
            prior.update(batch.X, batch.U)
        dyn = dynamics.fit(batch.X, batch.U, prior=prior, regularization=self.cfg["regularization"],
                           window=self.fit_window)
        return dyn, cost

    def iterate(self) -> IterationLog:
        task, cfg = self.task, self.cfg
        times = {"time_sample_s": 0.0, "time_fit_s": 0.0, "time_opt_s": 0.0}
        batches, evals, logs, diag = {}, {}, [], []
        for m, cond in enumerate(task.conditions):
            t0 = time.perf_counter()
            noise = smooth_noise(self.rng, self.N, task.T, task.dU, cfg["noise_sigma"],
                                 cfg["noise_renormalize"])
            batch = sample_controller(task, cond, self.ctrl[m], noise)
            evals[cond.label] = sample_controller(task, cond, self.ctrl[m], np.zeros((1, task.T, task.dU)))
            batches[cond.label] = batch
            t1 = time.perf_counter()
            dyn, cost = self._fit(m, batch)
            t2 = time.perf_counter()
            prev = self.prev[m]
            if prev is not None:
                J_prev = trajopt.laplace_cost(prev.ctrl, prev.dyn, prev.cost)
                J_pred = prev.J_pred
                J_act = trajopt.laplace_cost(self.ctrl[m], dyn, cost)
                diag.append({"J_prev": J_prev, "J_pred": J_pred, "J_act": J_act})
                self.step_mult[m] = trajopt.adapt_step(
                    J_prev, J_pred, J_act, self.step_mult[m],
                    min_mult=cfg["min_step_mult"], max_mult=cfg["max_step_mult"])
            epsilon = cfg["kl_step"] * self.step_mult[m] * task.T
            res = trajopt.kl_step(self.ctrl[m], dyn, cost, epsilon, self.eta[m],
                                  eta_min=cfg["eta_min"], eta_max=cfg["eta_max"])
            J_pred = float(lqg.expected_cost(cost, res.mu, res.sigma).sum())  # res.ctrl's marginals
            self.prev[m] = _Model(self.ctrl[m], dyn, cost, J_pred)
            self.ctrl[m], self.eta[m] = res.ctrl, res.eta
            t3 = time.perf_counter()
            times["time_sample_s"] += t1 - t0
            times["time_fit_s"] += t2 - t1
            times["time_opt_s"] += t3 - t2
            logs.append(res)
        name = task.metric_name
        s, e = batch_summary("", batches), batch_summary("", evals)
        metrics = {
            name: s["metric"], "cost": s["cost"], f"eval_{name}": e["metric"], "eval_cost": e["cost"],
            "kl": float(np.mean([r.kl for r in logs])), "eta": float(np.mean([r.eta for r in logs])),
            "epsilon": float(np.mean([r.epsilon for r in logs])),
            "step_mult": float(np.mean(self.step_mult)),
            "dual_iterations": float(np.mean([r.iterations for r in logs])), **times,
        }
        if diag:  # Laplace estimates behind the step adaptation (from the 2nd iteration on)
            for key in ("J_prev", "J_pred", "J_act"):
                metrics[key] = float(np.mean([d[key] for d in diag]))
            metrics["predicted_improvement"] = metrics["J_prev"] - metrics["J_pred"]
            metrics["actual_improvement"] = metrics["J_prev"] - metrics["J_act"]
        metrics["kl_converged"] = float(np.mean([r.converged for r in logs]))
        log = IterationLog(self.iteration, self.N * len(task.conditions), metrics, evals)
        self.iteration += 1
        return log

    # -- checkpoints ---------------------------------------------------------------------
    def state_dict(self) -> dict:
        return {
            "iteration": self.iteration,
            "ctrl": [c.state_dict() for c in self.ctrl],
            "eta": list(self.eta),
            "step_mult": list(self.step_mult),
            "prev": [None if p is None else p.state_dict() for p in self.prev],
            "priors": [None if p is None else p.state_dict() for p in self.priors],
            "rng": rng_state(self.rng),
        }

    def load_state_dict(self, state: dict) -> None:
        self.iteration = int(state["iteration"])
        self.ctrl = [LinearGaussianController.from_state_dict(c) for c in state["ctrl"]]
        self.eta = [float(e) for e in state["eta"]]
        self.step_mult = [float(s) for s in state["step_mult"]]
        self.prev = [None if p is None else _Model.from_state_dict(p) for p in state["prev"]]
        for prior, d in zip(self.priors, state["priors"]):
            if prior is not None and d is not None:
                prior.load_state_dict(d)
        set_rng_state(self.rng, state["rng"])
