"""What guided policy search (``algo=gps``) and mirror descent GPS (``algo=mdgps``) share.

One neural-network policy pi_theta(u|o), o = task.observe(x), trained from one linear-Gaussian
controller p_i per training condition (``LocalTrajectory``). The pieces of an iteration both use:

- ``sample_and_fit``: N rollouts of every controller (on-policy MDGPS: of the policy) and one
  noise-free evaluation of each, then each condition's cost expansion and dynamics fit;
- ``train_policy``: the S-step, Appendix A's objective on the samples' states and, with a prior or
  few samples, the states of the previous iterations relabelled by the current controllers,
  weighted per step by ``step_weights`` (GPS: the dual variables lambda_{i,t}; MDGPS: uniform);
- ``linearize``: the policy's linear-Gaussian fit around each condition's samples (Appendix A),
  with a GMM prior shared by the conditions when configured;
- ``finish``: the policy's noise-free rollouts on every training and test condition, the states
  kept for relabelling, the diagnostics and the iteration's log, from one ``IterationResult``.

``Timer`` sums the seconds of each phase into the ``time/`` metrics.
"""
from __future__ import annotations

import time
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np

from gpsexp.algos.base import (Configured, IterationLog, extras_summary, policy_metrics,
                               sample_metrics)
from gpsexp.algos.local import POLICY_INIT, POLICY_PRIOR, LocalTrajectory, spawn, step_metrics
from gpsexp.policy.diagnostics import condition_spread, controller_targets, fit_quality

__all__ = ["PolicySearch", "IterationResult", "Timer", "action_roughness"]


def action_roughness(U: np.ndarray) -> float:
    """Mean squared change of the action between consecutive steps, U (N, T, dU) -> float
    (how smooth a gait is: Section 5.2's claim about the stationary policy)."""
    return float(np.mean(np.sum(np.diff(U, axis=1) ** 2, axis=-1)))


class Timer:
    """Seconds per phase, summed over the phase's runs: ``with timer("policy"): ...`` adds to
    ``timer.times["time/policy_s"]``."""

    def __init__(self, **start: float):
        self.times = {f"time/{k}_s": float(v) for k, v in start.items()}

    @contextmanager
    def __call__(self, phase: str):
        t0 = time.perf_counter()
        try:
            yield
        finally:
            key = f"time/{phase}_s"
            self.times[key] = self.times.get(key, 0.0) + time.perf_counter() - t0


@dataclass
class IterationResult:
    """One iteration of GPS or MDGPS, for its log: the policy after the S-step (``npol``), the
    samples and the controllers' evaluation rollouts, the KL steps' results and the step
    adaptation's diagnostics per condition, the per-step policy KL per condition, the S-step's
    info, the timer, and the algorithm's own metrics (``extra``)."""

    npol: object
    batches: list
    evals: dict
    results: list
    diags: list
    policy_kl: list
    info: dict
    timer: Timer
    extra: dict = field(default_factory=dict)


class PolicySearch(Configured):
    """The policy, the per-condition trajectories and the shared steps of GPS and MDGPS.

    Options: the trajectory optimizer's keys (``schema.LQRConfig``) and augment_iterations
    ("auto": 3 with a prior or at most 10 samples, else 0; or a count of previous iterations whose
    states join the policy's training set), augment_stride (those states at every s-th time step,
    weighted s), policy_prior ("auto": gmm when the dynamics prior is the GMM, else none),
    policy_prior_iterations, policy (the network and its training, ``schema.PolicyConfig``).
    """

    def __init__(self, task, cfg=None, prior=None, samples=None, rng=None, **options):
        import torch  # noqa: F401  (imported here: algo=lqr never loads torch)

        from gpsexp.dynamics import GMMPrior, NoPrior
        from gpsexp.policy import PolicyPrior, make_network

        super().__init__(task, cfg, prior, samples, rng, **options)
        if not task.conditions:
            raise ValueError(f"algo={self.cfg.name}: task {task.name} has no training conditions to train the policy on")
        self.pcfg = self.cfg.policy
        M = len(task.conditions)
        self.trajs = [LocalTrajectory(task, m, self.cfg, self.prior_cfg, rng) for m in range(M)]
        gmm = isinstance(self.trajs[0].prior, GMMPrior)
        aug = self.cfg.augment_iterations
        has_prior = not isinstance(self.trajs[0].prior, NoPrior)
        self.augment = int((3 if has_prior or self.N <= 10 else 0) if aug == "auto" else aug)
        self.augment_stride = int(self.cfg.augment_stride)
        pp = self.cfg.policy_prior
        if pp == "auto":
            pp = "gmm" if gmm else "none"
        # one GMM prior for the policy linearization, shared by the conditions (the policy is one
        # function; its points [x, pi(x)] of all conditions' newest trajectories), with the dynamics
        # prior's cluster settings (or the GMM's defaults without one)
        p = self.prior_cfg
        gmm_cfg = {k: getattr(p, k) for k in ("max_clusters", "min_samples_per_cluster", "max_trajectories",
                                               "strength", "stride")} if gmm else {}
        self.policy_prior = (PolicyPrior(rng=spawn(rng, POLICY_PRIOR), max_iterations=self.cfg.policy_prior_iterations,
                                         **gmm_cfg) if pp == "gmm" else None)
        seed = int(spawn(rng, POLICY_INIT).integers(2**62))
        self.policy = make_network(self.pcfg, task.dO, task.dU, seed)
        self.history: list[list[np.ndarray]] = [[] for _ in range(M)]  # states of previous iterations
        self.targets = [lt.ctrl for lt in self.trajs]

    # -- what subclasses decide ---------------------------------------------------------------
    def step_weights(self) -> np.ndarray:
        """(M, T) weights of the S-step's points per condition and step (GPS: lambda)."""
        return np.ones((len(self.trajs), self.task.T))

    # -- the shared steps ----------------------------------------------------------------------
    def train_policy(self, batches: list, targets: list, first: bool) -> dict:
        """The S-step: the Appendix A objective on the samples (and relabelled earlier states), with
        targets[m] (a controller per condition) as condition m's trajectory distribution;
        ``first`` selects the policy's first-update budget. Records the targets (``self.targets``:
        the controllers the policy was last fitted to)."""
        from gpsexp.policy import train_kwargs, train_policy

        task = self.task
        weights = self.step_weights()
        obs, mu, prec, wt = [], [], [], []
        s = self.augment_stride
        for m, (c, batch) in enumerate(zip(targets, batches)):
            # this iteration's samples at every step; the o-th earlier iteration's states at steps
            # o % s, o % s + s, ... weighted s (its total weight unchanged; s = 1: every step)
            parts = [(batch.X, slice(None), 1.0)]
            parts += [(Xh, slice(o % s, None, s), float(s)) for o, Xh in enumerate(self.history[m])]
            for X, ts, w in parts:
                X = X[:, ts]
                m_, p_ = controller_targets(c, X, ts)
                obs.append(task.observe(X).reshape(-1, task.dO))
                mu.append(m_.reshape(-1, task.dU))
                prec.append(p_.reshape(-1, task.dU, task.dU))
                wt.append(np.broadcast_to(w * weights[m][ts], X.shape[:2]).reshape(-1))
        self.targets = list(targets)
        return train_policy(self.policy, np.concatenate(obs), np.concatenate(mu), np.concatenate(prec),
                            np.concatenate(wt), ent_reg=self.pcfg.ent_reg, seed=self.iteration,
                            **train_kwargs(self.pcfg, first))

    def linearize(self, batches: list, npol) -> list:
        """The policy's linear-Gaussian fit around each condition's samples, with the shared GMM
        prior (updated once with all conditions' samples) if configured."""
        from gpsexp.policy import linearize_policy

        reg = self.pcfg.linearization_regularization
        obs = [self.task.observe(b.X) for b in batches]
        if self.policy_prior is not None:
            self.policy_prior.update(np.concatenate([b.X for b in batches]), np.concatenate(obs), npol)
        return [linearize_policy(b.X, npol.mean(o), npol.cov, prior=self.policy_prior, regularization=reg)
                for b, o in zip(batches, obs)]

    def on_policy(self) -> bool:
        """Whether this iteration's rollouts are the policy's (on-policy MDGPS after its first)."""
        return False

    def sample_and_fit(self, timer: Timer):
        """N rollouts of every controller (``on_policy``: of the policy, with its own noise) and one
        noise-free evaluation of every controller, then each condition's cost expansion and
        dynamics fit. Returns (batches, evals, models)."""
        with timer("sample"):
            if self.on_policy():
                npol = self.policy.numpy_policy()
                batches = [lt.sample_policy(npol, self.N) for lt in self.trajs]
            else:
                batches = [lt.sample(self.N) for lt in self.trajs]
            evals = {lt.cond.label: lt.evaluate() for lt in self.trajs}
        with timer("fit"):
            models = [lt.fit(b) for lt, b in zip(self.trajs, batches)]
        return batches, evals, models

    def _evaluate_policy(self, npol) -> dict:
        from gpsexp.sampling import sample_policy

        task = self.task
        zeros = np.zeros((1, task.T, task.dU))
        return {label: sample_policy(task, c, npol, zeros) for label, c in task.conditions_by_label().items()}

    def finish(self, res: IterationResult) -> IterationLog:
        """The policy's noise-free rollouts on every train and test condition, the states kept for
        relabelling in later iterations, and the iteration's log."""
        with res.timer("eval"):
            pevals = self._evaluate_policy(res.npol)
        for m, b in enumerate(res.batches):  # the states that later iterations relabel
            self.history[m] = ([b.X] + self.history[m])[: self.augment]
        return self._log(res, pevals)

    def _diagnostics(self, npol, evals: dict, pevals: dict) -> dict:
        """The S-step's fit on states it never saw (the noise-free rollouts of the controllers that
        produced its training states), and the policy's error on its own noise-free rollouts
        (covariate shift), both against the controllers it was fitted to (``self.targets``)."""
        def quality(rollouts):  # (fit quality, the observations (M, T, dO)): each rollout observed once
            X = np.concatenate([rollouts[lt.cond.label].X for lt in self.trajs])  # (M, T, dX), one per condition
            O = self.task.observe(X)
            mu, prec = zip(*(controller_targets(c, rollouts[lt.cond.label].X) for lt, c in zip(self.trajs, self.targets)))
            return fit_quality(npol.mean(O), np.concatenate(mu), np.concatenate(prec)), O

        (fit, O_fit), (on, O_on) = quality(evals), quality(pevals)
        out = {"diag/policy_fit_r2": fit["r2"], "diag/policy_fit_error": fit["error"], "diag/policy_fit_rms": fit["rms"],
               "diag/policy_error_on_policy": on["rms"], "diag/policy_fit_error_on_policy": on["error"]}
        if len(self.trajs) > 1:  # do the controllers share a path the policy can follow (the quarters of T)?
            for name, O in (("spread", O_fit), ("policy_spread", O_on)):
                for q, v in enumerate(condition_spread(O, 4), 1):
                    out[f"diag/{name}_q{q}"] = float(v)
        return out

    def _log(self, res: IterationResult, pevals: dict) -> IterationLog:
        task = self.task
        name = task.metric_name
        labels = [lt.cond.label for lt in self.trajs]
        samples = dict(zip(labels, res.batches))
        evals, info = res.evals, res.info
        metrics = {**sample_metrics(name, samples, evals), **policy_metrics(task, pevals, labels),
                   **extras_summary(task, samples),  # e.g. the walker's fall_fraction
                   "policy_kl": float(np.mean(res.policy_kl))}
        for label, b in samples.items():
            metrics[f"{name}/{label}"] = float(np.mean(b.metric))
        metrics.update(step_metrics(self.trajs, res.results, res.diags))
        metrics.update({"diag/policy_loss": info["loss_after"], "diag/policy_lbfgs_iterations": info["iterations"],
                        "diag/policy_std": float(np.mean(np.exp(self.policy.log_std.detach().numpy()))),
                        "diag/eval_action_roughness": action_roughness(np.concatenate([b.U for b in evals.values()])),
                        "diag/policy_action_roughness": action_roughness(np.concatenate([pevals[k].U for k in labels]))})
        metrics.update(res.extra)
        metrics.update(self._diagnostics(res.npol, evals, pevals))
        metrics.update(res.timer.times)
        # renders: the controllers' mean rollouts on the train conditions, the policy's on the test ones
        shown = {**evals, **{k: v for k, v in pevals.items() if k not in labels}}
        log = IterationLog(self.iteration, self.N * len(self.trajs), metrics, shown, {k: pevals[k] for k in labels})
        self.iteration += 1
        return log

    # -- artifacts and checkpoints -------------------------------------------------------
    def models(self) -> dict:
        """Torch modules to log as MLflow models at the end of a run: {name: (module, input_example)}."""
        return {"policy": (self.policy, np.zeros((1, self.task.dO)))}

    def snapshot(self) -> dict:
        """What the per-iteration checkpoint artifact keeps: controllers, policy weights and config."""
        return {"ctrl": [lt.ctrl.state_dict() for lt in self.trajs], "policy": self.policy.to_arrays(),
                "policy_config": self.policy.config()}

    def state_dict(self) -> dict:
        return {"iteration": self.iteration, "trajs": [lt.state_dict() for lt in self.trajs],
                "policy": self.policy.to_arrays(),
                "policy_prior": None if self.policy_prior is None else self.policy_prior.state_dict(),
                "history": [list(h) for h in self.history]}

    def load_state_dict(self, state: dict) -> None:
        self.iteration = int(state["iteration"])
        for lt, d in zip(self.trajs, state["trajs"]):
            lt.load_state_dict(d)
        self.policy.load_arrays(state["policy"])
        if self.policy_prior is not None and state["policy_prior"] is not None:
            self.policy_prior.load_state_dict(state["policy_prior"])
        self.history = [[np.array(x, dtype=np.float64) for x in h] for h in state["history"]]
