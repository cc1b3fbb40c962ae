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

The S-step's data beyond Algorithm 1, each an option measured in docs/experiments/: DART rollouts
(``dart``: the controllers' noise widened by the network's measured error), DAgger states
(``dagger``: the network's own rollouts, labelled by the controllers by the clock or the nearest
phase), synthetic states around the samples labelled by the controllers' gains (``perturb``),
targets clipped to the actuators (``clip_targets``), an entropy schedule
(``ent_reg_schedule``). ``keep_best``: the run's policy is that of the iteration with the best
noise-free metric on the training conditions. ``shared_step``: one step multiplier for all
conditions (``local.shared_adapt``). ``Timer`` sums the seconds of each phase into the ``time/``
metrics.
"""
from __future__ import annotations

import time
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np

from gpsexp import faults

from gpsexp.algos import dual
from gpsexp.algos.base import (Configured, IterationLog, extras_summary, policy_metrics,
                               sample_metrics)
from gpsexp.algos.local import (DAGGER_NOISE, DART_NOISE, PERTURB_NOISE, POLICY_INIT, POLICY_PRIOR, LocalTrajectory,
                                shared_adapt, spawn, step_metrics)
from gpsexp.policy.diagnostics import condition_spread, controller_targets, fit_quality, fit_quality_by_phase
from gpsexp.policy.labels import phase_targets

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


def _seed_state(rng: np.random.Generator) -> dict:
    """The SeedSequence behind rng (entropy, spawn_key, pool_size): what ``spawn`` derives from."""
    ss = rng.bit_generator.seed_seq
    e = ss.entropy
    return {"entropy": int(e) if np.isscalar(e) else [int(x) for x in e],
            "spawn_key": [int(k) for k in ss.spawn_key], "pool_size": int(ss.pool_size)}


def _rng_from_seed_state(state: dict) -> np.random.Generator:
    """The generator of ``_seed_state``'s SeedSequence (its streams spawn as the original's)."""
    return np.random.default_rng(np.random.SeedSequence(state["entropy"], spawn_key=tuple(state["spawn_key"]),
                                                        pool_size=int(state["pool_size"])))


def perturbed_states(X: np.ndarray, copies: int, scale: float, rng: np.random.Generator) -> list[np.ndarray]:
    """``copies`` arrays like X (N, T, dX), each X + scale * s_t * xi with s_t (T, dX) the std of
    the N states at step t (per dimension) and xi standard normal: synthetic states around the
    samples, at which the controllers' law gives the S-step its feedback gains."""
    sd = X.std(axis=0)
    return [X + scale * sd * rng.standard_normal(X.shape) for _ in range(int(copies))]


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
        self.policy = make_network(self.pcfg, task.dO, task.dU, seed, horizon=task.T)
        self.history: list[list[np.ndarray]] = [[] for _ in range(M)]  # states of previous iterations
        self.targets = [lt.ctrl for lt in self.trajs]
        self.seed_rng = rng  # its seed only: perturb's streams are spawned per iteration (resume-safe)
        self.dart_rngs = [spawn(rng, DART_NOISE, m) for m in range(M)]
        self.dagger_rngs = [spawn(rng, DAGGER_NOISE, m) for m in range(M)]
        self.dart_cov = np.zeros((M, task.dU, task.dU))  # the network's error covariance per condition
        self.dart_states: list[list[np.ndarray]] = [[] for _ in range(M)]  # DART rollouts' states, newest first
        self.dagger_states: list[list[np.ndarray]] = [[] for _ in range(M)]  # the policy's states, newest first
        self.nominal_obs: list[np.ndarray | None] = [None] * M  # the sampling controllers' noise-free rollouts
        self.best: dict | None = None  # keep_best: {"value", "iteration", "policy"}
        self.extra_samples = 0  # this iteration's rollouts beyond the N per condition (DART, DAgger)

    # -- what subclasses decide ---------------------------------------------------------------
    def step_weights(self) -> np.ndarray:
        """(M, T) weights of the S-step's points per condition and step (GPS: lambda)."""
        return np.ones((len(self.trajs), self.task.T))

    # -- the shared steps ----------------------------------------------------------------------
    def adapt(self, models: list, anchors: list | None = None) -> list:
        """The step adaptation of every condition (Sec. 3.1; ``anchors``: MDGPS's policy
        linearizations), one multiplier for all with ``shared_step``; the J values per condition."""
        anchors = anchors if anchors is not None else [None] * len(self.trajs)
        shared = bool(self.cfg.shared_step)
        diags = [lt.adapt(dyn, cost, current=a, update=not shared)
                 for lt, (dyn, cost), a in zip(self.trajs, models, anchors)]
        if shared:
            shared_adapt(self.trajs, diags)
        return diags

    def ent_reg(self) -> float:
        """The policy's entropy penalty at this iteration: ``ent_reg_schedule`` or policy.ent_reg."""
        sch = self.cfg.ent_reg_schedule
        if not sch:
            return float(self.pcfg.ent_reg)
        return dual.schedule(list(sch), self.iteration, self.cfg.schedule_iterations)

    def _labels(self, c, X: np.ndarray, ts, m: int, phase: bool) -> tuple[np.ndarray, np.ndarray]:
        """The S-step's targets of controller c at states X (N, T', dX) of steps ts: its law by the
        clock, or (``phase``) at the nearest step of condition m's nominal rollout; clipped to the
        actuators with ``clip_targets``."""
        if phase and self.nominal_obs[m] is not None:
            flat = X.reshape(-1, X.shape[-1])
            mu, prec = phase_targets(c, flat, self.task.observe(flat), self.nominal_obs[m])
            mu, prec = mu.reshape(X.shape[:2] + mu.shape[-1:]), prec.reshape(X.shape[:2] + prec.shape[-2:])
        else:
            mu, prec = controller_targets(c, X, ts)
        if self.cfg.clip_targets:
            mu = self.task.applied_actions(mu)
        return mu, prec

    def training_parts(self, m: int, batch) -> list:
        """(X (n, T', dX), steps, weight, phase labels?) of condition m's S-step states: this
        iteration's samples at every step; the o-th earlier iteration's states at steps o % s,
        o % s + s, ... weighted s (augment_stride s: its total weight unchanged); ``perturb.copies``
        perturbed copies of each of those (``perturbed_states``, at the same steps and weights);
        the newest DART rollouts and DAgger states at every step, their earlier ones (o = 1, 2, ...
        iterations old) as the earlier samples, at steps o % s, o % s + s, ... weighted s."""
        s = self.augment_stride

        def strided(o):  # the o-th older iteration's steps and weight (its total weight unchanged)
            return slice(o % s, None, s), float(s)

        parts = [(batch.X, slice(None), 1.0, False)]
        parts += [(Xh, *strided(o), False) for o, Xh in enumerate(self.history[m])]
        pt = self.cfg.perturb
        if pt.copies:  # around this iteration's and the earlier iterations' sample states alike
            parts += [(Xc, ts, w, False) for i, (X, ts, w, _) in enumerate(list(parts))
                      for Xc in perturbed_states(X, pt.copies, pt.scale,
                                                 spawn(self.seed_rng, PERTURB_NOISE, self.iteration, m, i))]
        phase = self.cfg.dagger.label == "phase"
        for kept, ph in ((self.dart_states[m], False), (self.dagger_states[m], phase)):
            parts += [(X, *((slice(None), 1.0) if o == 0 else strided(o)), ph) for o, X in enumerate(kept)]
        return parts

    def inputs(self, X: np.ndarray, ts) -> np.ndarray:
        """The network's inputs (n T', dO [+ 2 clock]) at states X (n, T', dX) of steps ts (a slice of
        the horizon): the observations, and with ``policy.clock`` the clock features of their steps."""
        from gpsexp.policy.clock import policy_inputs

        steps = np.arange(self.task.T)[ts]
        return policy_inputs(self.task.observe(X), steps, self.task.T, int(self.pcfg.clock)).reshape(len(X) * len(steps), -1)

    def train_policy(self, batches: list, targets: list, first: bool) -> dict:
        """The S-step: the Appendix A objective on the samples (and relabelled earlier states), with
        targets[m] (a controller per condition) as condition m's trajectory distribution;
        ``first`` selects the policy's first-update budget. Records the targets (``self.targets``:
        the controllers the policy was last fitted to)."""
        from gpsexp.policy import train_kwargs, train_policy

        faults.point("policy_step")
        task = self.task
        weights = self.step_weights()
        obs, mu, prec, wt = [], [], [], []
        for m, (c, batch) in enumerate(zip(targets, batches)):
            for X, ts, w, phase in self.training_parts(m, batch):
                X = X[:, ts]
                m_, p_ = self._labels(c, X, ts, m, phase)
                obs.append(self.inputs(X, ts))
                mu.append(m_.reshape(-1, task.dU))
                prec.append(p_.reshape(-1, task.dU, task.dU))
                wt.append(np.broadcast_to(w * weights[m][ts], X.shape[:2]).reshape(-1))
        self.targets = list(targets)
        return train_policy(self.policy, np.concatenate(obs), np.concatenate(mu), np.concatenate(prec),
                            np.concatenate(wt), ent_reg=self.ent_reg(), seed=self.iteration,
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
        dynamics fit; the DART and DAgger rollouts of the S-step (``sample_extra``). Returns
        (batches, evals, models)."""
        dart = self.cfg.dart
        widen = [dart.scale * C for C in self.dart_cov] if dart.scale > 0 else [None] * len(self.trajs)
        with timer("sample"):
            if self.on_policy():
                npol = self.policy.numpy_policy()
                batches = [lt.sample_policy(npol, self.N) for lt in self.trajs]
            else:  # DART without extra rollouts: the iteration's own samples carry the widened noise
                batches = [lt.sample(self.N, widen=w if dart.samples == 0 else None)
                           for lt, w in zip(self.trajs, widen)]
            evals = {lt.cond.label: lt.evaluate() for lt in self.trajs}
            self.nominal_obs = [self.task.observe(evals[lt.cond.label].X[0]) for lt in self.trajs]
            self.sample_extra(widen)
        with timer("fit"):
            models = [lt.fit(b) for lt, b in zip(self.trajs, batches)]
        return batches, evals, models

    def sample_extra(self, widen: list) -> None:
        """The S-step's extra rollouts, each from its own random stream (the samples' noise does
        not depend on them): ``dart.samples`` rollouts per condition of its controller with the
        noise covariance C_t + widen, and ``dagger.samples`` of the policy with its own noise;
        their states kept for ``dart.iterations`` / ``dagger.iterations`` iterations. They run on
        the system: they count as samples (``extra_samples``)."""
        dart, dagger = self.cfg.dart, self.cfg.dagger
        self.extra_samples = 0
        if dart.samples:
            for m, (lt, w) in enumerate(zip(self.trajs, widen)):
                X = lt.sample(dart.samples, widen=w, rng=self.dart_rngs[m]).X
                self.dart_states[m] = ([X] + self.dart_states[m])[: dart.iterations]
            self.extra_samples += dart.samples * len(self.trajs)
        if dagger.samples:
            npol = self.policy.numpy_policy()
            for m, lt in enumerate(self.trajs):
                X = lt.sample_policy(npol, dagger.samples, rng=self.dagger_rngs[m]).X
                self.dagger_states[m] = ([X] + self.dagger_states[m])[: dagger.iterations]
            self.extra_samples += dagger.samples * len(self.trajs)

    def measure_error(self, npol, evals: dict) -> None:
        """DART's noise: per condition the covariance E[(pi(x) - K_t x - k_t)(...)^T] of the
        policy's error against its targets on their noise-free rollouts (``self.targets``)."""
        for m, (lt, c) in enumerate(zip(self.trajs, self.targets)):
            X = evals[lt.cond.label].X
            mu, _ = controller_targets(c, X)
            d = (npol.mean(self.task.observe(X)) - mu).reshape(-1, self.task.dU)
            self.dart_cov[m] = d.T @ d / len(d)

    def _evaluate_policy(self, npol) -> dict:
        from gpsexp.sampling import sample_policy

        task = self.task
        zeros = np.zeros((1, task.T, task.dU))
        return {label: sample_policy(task, c, npol, zeros) for label, c in task.conditions_by_label().items()}

    def finish(self, res: IterationResult) -> IterationLog:
        """The policy's noise-free rollouts on every train and test condition, the states kept for
        relabelling in later iterations, DART's error measurement, the best policy so far
        (``keep_best``) and the iteration's log."""
        with res.timer("eval"):
            pevals = self._evaluate_policy(res.npol)
        for m, b in enumerate(res.batches):  # the states that later iterations relabel
            self.history[m] = ([b.X] + self.history[m])[: self.augment]
        if self.cfg.dart.scale > 0:
            self.measure_error(res.npol, res.evals)
        if self.cfg.keep_best:
            res.extra.update(self._keep_best(pevals))
        return self._log(res, pevals)

    def _keep_best(self, pevals: dict) -> dict:
        """Keep the policy if its noise-free metric on the training conditions (mean over them)
        is the best so far; the logged best value and the iteration (from 1) it came from."""
        value = float(np.mean([pevals[lt.cond.label].metric[0] for lt in self.trajs]))
        best = self.best
        better = best is None or (value > best["value"] if self.task.metric_goal == "max" else value < best["value"])
        if better:
            self.best = best = {"value": value, "iteration": self.iteration + 1, "policy": self.policy.to_arrays()}
        name = self.task.metric_name
        return {f"best_policy_{name}": float(best["value"]), "best_policy_iteration": float(best["iteration"])}

    def run_policy(self):
        """The run's policy: the best one with ``keep_best`` (once there is one), else the current."""
        if self.best is None:
            return self.policy
        from gpsexp.policy import GaussianMLP

        return GaussianMLP(**self.policy.config()).load_arrays(self.best["policy"])

    def _diagnostics(self, npol, evals: dict, pevals: dict) -> dict:
        """The S-step's fit on states it never saw (the noise-free rollouts of the controllers that
        produced its training states), and the policy's error on its own noise-free rollouts
        (covariate shift), both against the controllers it was fitted to (``self.targets``)."""
        def quality(rollouts):  # (fit quality, the observations (M, T, dO), per quarter): each rollout observed once
            X = np.concatenate([rollouts[lt.cond.label].X for lt in self.trajs])  # (M, T, dX), one per condition
            O = self.task.observe(X)
            mu, prec = zip(*(controller_targets(c, rollouts[lt.cond.label].X) for lt, c in zip(self.trajs, self.targets)))
            mu, prec, pred = np.concatenate(mu), np.concatenate(prec), npol.mean(O)
            return fit_quality(pred, mu, prec), O, fit_quality_by_phase(pred, mu, prec, 4)

        (fit, O_fit, fit_q), (on, O_on, on_q) = quality(evals), quality(pevals)
        out = {"diag/policy_fit_r2": fit["r2"], "diag/policy_fit_error": fit["error"], "diag/policy_fit_rms": fit["rms"],
               "diag/policy_error_on_policy": on["rms"], "diag/policy_fit_error_on_policy": on["error"]}
        for q, (f, o) in enumerate(zip(fit_q, on_q), 1):  # where in the rollout the fit fails (quarters of T)
            out[f"diag/policy_fit_r2_q{q}"] = f["r2"]
            out[f"diag/policy_error_on_policy_q{q}"] = o["rms"]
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
        log = IterationLog(self.iteration, self.N * len(self.trajs) + self.extra_samples, metrics, shown,
                           {k: pevals[k] for k in labels})
        self.iteration += 1
        return log

    # -- artifacts and checkpoints -------------------------------------------------------
    def models(self) -> dict:
        """Torch modules to log as MLflow models at the end of a run: {name: (module, input_example)}."""
        return {"policy": (self.run_policy(), np.zeros((1, self.policy.dO)))}

    def snapshot(self) -> dict:
        """What the per-iteration checkpoint artifact keeps: controllers, policy weights and config."""
        out = {"ctrl": [lt.ctrl.state_dict() for lt in self.trajs], "policy": self.policy.to_arrays(),
               "policy_config": self.policy.config()}
        if self.best is not None:  # keep_best: gpsexp-eval evaluates this one
            out.update(best_policy=self.best["policy"], best_iteration=int(self.best["iteration"]))
        return out

    def state_dict(self) -> dict:
        return {"iteration": self.iteration, "trajs": [lt.state_dict() for lt in self.trajs],
                "policy": self.policy.to_arrays(),
                "policy_prior": None if self.policy_prior is None else self.policy_prior.state_dict(),
                "history": [list(h) for h in self.history],
                "dart": {"cov": self.dart_cov.copy(), "states": [list(h) for h in self.dart_states],
                         "rngs": [r.bit_generator.state for r in self.dart_rngs]},
                "dagger": {"states": [list(h) for h in self.dagger_states],
                           "rngs": [r.bit_generator.state for r in self.dagger_rngs]},
                "best": self.best, "perturb_seed": _seed_state(self.seed_rng)}

    def load_state_dict(self, state: dict) -> None:
        self.iteration = int(state["iteration"])
        for lt, d in zip(self.trajs, state["trajs"]):
            lt.load_state_dict(d)
        self.policy.load_arrays(state["policy"])
        if self.policy_prior is not None and state["policy_prior"] is not None:
            self.policy_prior.load_state_dict(state["policy_prior"])
        self.history = [[np.array(x, dtype=np.float64) for x in h] for h in state["history"]]
        as_states = lambda hs: [[np.array(x, dtype=np.float64) for x in h] for h in hs]  # noqa: E731
        if "dart" in state:
            self.dart_cov = np.array(state["dart"]["cov"], dtype=np.float64)
            self.dart_states = as_states(state["dart"]["states"])
            self.dagger_states = as_states(state["dagger"]["states"])
            for r, st in zip(self.dart_rngs + self.dagger_rngs, state["dart"]["rngs"] + state["dagger"]["rngs"]):
                r.bit_generator.state = st
        if "perturb_seed" in state:  # perturb's per-iteration streams derive from the run's seed
            self.seed_rng = _rng_from_seed_state(state["perturb_seed"])
        best = state.get("best")
        self.best = None if best is None else {"value": float(best["value"]), "iteration": int(best["iteration"]),
                                               "policy": best["policy"]}
