"""``algo=gps``: guided policy search under unknown dynamics (Algorithm 1, Section 4, Appendix A).

One neural-network policy pi_theta(u|o), o = task.observe(x), is trained from one linear-Gaussian
controller p_i per training condition. Per iteration k:

  2. N rollouts of every p_i (the policy never collects training samples);
  3. fit the dynamics p_i(x_{t+1}|x_t, u_t) (Sec. 3.2, prior as configured);
  4. minimize sum_{i,t} lambda_{i,t} sum_n KL(pi(u|x_{t,n}) || p_i(u|x_{t,n})) over theta (LBFGS),
     on the new samples and, with a prior or few samples, the states of the previous iterations
     relabelled with the current p_i (Appendix A, last paragraph);
  5. linearize pi around each condition's samples (GMM prior over (x, pi(x)) if configured) and
     update p_i by the KL step of Sec. 3.1 with the policy term lambda_t KL(p(x_t) pi || p(x_t, u_t))
     (lqg.PolicyTerm, the paper's KL(pi || p) or the reference's KL(p || pi));
  6. lambda_{i,t} += alpha KL_t(pi || p_i) (the penalty method of Sec. 4; the paper's alpha = 10,
     our default 0.01, gpsexp.algos.dual for the other rules);
  then the policy is evaluated noise-free on every train and test condition (not samples).
"""
from __future__ import annotations

import logging
import time

import numpy as np

from gpsexp import lqg
from gpsexp.algos import dual
from gpsexp.algos.base import IterationLog, conditions_by_label, extras_summary, policy_metrics, sample_metrics
from gpsexp.algos.local import (LQR_DEFAULTS, POLICY_INIT, POLICY_PRIOR, LocalTrajectory, spawn,
                                step_metrics)
from gpsexp.policy.diagnostics import condition_spread, controller_targets, fit_quality
from gpsexp.policy.options import policy_options, train_kwargs

log = logging.getLogger("gpsexp")

__all__ = ["GPS", "MDGPS", "GPS_DEFAULTS", "MDGPS_DEFAULTS", "action_roughness"]

GPS_DEFAULTS = {**LQR_DEFAULTS, "alpha": 0.01, "lambda0": 1e-2, "policy_kl": "paper",
                "augment_iterations": "auto", "augment_stride": 4, "policy_prior": "auto", "policy_prior_iterations": 20,
                "dual_update": "paper", "kl_inner_iterations": 30,
                "kl_passes": 3, "inner_iterations": 1, "lg_step_schedule": [1e-4, 1e-3, 1e-2, 1e-2],
                "schedule_iterations": 20, "relative_lambda": False, "sample_on_policy": False}


def action_roughness(U: np.ndarray) -> float:
    """Mean squared change of the action between consecutive steps, U (N, T, dU) -> float
    (how smooth a gait is: Section 5.2's claim about the stationary policy)."""
    return float(np.mean(np.sum(np.diff(U, axis=1) ** 2, axis=-1)))


MDGPS_DEFAULTS = {**LQR_DEFAULTS, "augment_iterations": "auto", "augment_stride": 4, "policy_prior": "auto",
                  "policy_prior_iterations": 20, "sample_on_policy": False}


def _check_common(cfg: dict, task, name: str = "mdgps") -> None:
    sop = cfg.get("sample_on_policy", False)
    if not isinstance(sop, bool):
        raise ValueError(f"algo.sample_on_policy={sop!r} is not allowed: use true or false")
    if sop and name == "gps":
        raise ValueError("algo.sample_on_policy=true is not supported by algo=gps (Algorithm 1 samples from its "
                         "controllers); on-policy sampling is algo=mdgps algo.sample_on_policy=true")
    if cfg["policy_prior"] not in ("auto", "gmm", "none"):
        raise ValueError(f"algo.policy_prior={cfg['policy_prior']!r} is not allowed; allowed: auto, gmm, none")
    it = cfg["policy_prior_iterations"]
    if isinstance(it, bool) or not isinstance(it, int) or it < 1:
        raise ValueError(f"algo.policy_prior_iterations={it!r} is not allowed: use an integer >= 1")
    aug = cfg["augment_iterations"]
    if aug != "auto" and (isinstance(aug, bool) or not isinstance(aug, int) or aug < 0):
        raise ValueError(f"algo.augment_iterations={aug!r} is not allowed: use auto or an integer >= 0")
    st = cfg["augment_stride"]
    if isinstance(st, bool) or not isinstance(st, int) or st < 1:
        raise ValueError(f"algo.augment_stride={st!r} is not allowed: use an integer >= 1")
    if not task.conditions:
        raise ValueError(f"algo={name}: task {task.name} has no training conditions to train the policy on")


def _check_cfg(cfg: dict, task) -> None:
    alpha = cfg["alpha"]
    if isinstance(alpha, bool) or not isinstance(alpha, (int, float)) or not np.isfinite(alpha) or alpha < 0:
        raise ValueError(f"algo.alpha={alpha!r} is not allowed: the dual step must be a number >= 0")
    lam0 = cfg["lambda0"]
    if isinstance(lam0, bool) or not isinstance(lam0, (int, float)) or not np.isfinite(lam0) or lam0 < 0:
        raise ValueError(f"algo.lambda0={lam0!r} is not allowed: the initial lambda must be a number >= 0")
    if cfg["policy_kl"] not in ("paper", "reference"):
        raise ValueError(f"algo.policy_kl={cfg['policy_kl']!r} is not allowed; allowed: paper, reference")
    if cfg["dual_update"] not in dual.RULES:
        raise ValueError(f"algo.dual_update={cfg['dual_update']!r} is not allowed; allowed: {', '.join(dual.RULES)}")
    if not isinstance(cfg["relative_lambda"], bool):
        raise ValueError(f"algo.relative_lambda={cfg['relative_lambda']!r} is not allowed: use true or false")
    for key in ("inner_iterations", "schedule_iterations"):
        v = cfg[key]
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise ValueError(f"algo.{key}={v!r} is not allowed: use an integer >= 1")
    sch = cfg["lg_step_schedule"]
    vals = list(sch) if isinstance(sch, (list, tuple)) else [sch]
    if not vals or any(isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or v <= 0
                       for v in vals):
        raise ValueError(f"algo.lg_step_schedule={sch!r} is not allowed: use a number > 0 or a list of them")
    _check_common(cfg, task, "gps")


class GPS:
    """Guided policy search with a GaussianMLP policy and one LocalTrajectory per train condition.

    cfg: the LQR keys (``LQR_DEFAULTS``) for the trajectory optimization, and alpha (dual step),
    lambda0 (initial lambda_{i,t}), policy_kl ("paper" | "reference"), augment_iterations
    ("auto": 3 with a prior or at most 10 samples, else 0; or a count of previous iterations
    whose states join the policy's training set), augment_stride (those states at every s-th
    time step, weighted s; default 4, 1: all), policy_prior ("auto": gmm when prior=gmm,
    else none), kl_inner_iterations, kl_passes (lqg.PolicyTerm), policy (conf/policy: the
    network and its LBFGS training).
    """

    NAME = "gps"
    DEFAULTS = GPS_DEFAULTS
    _check = staticmethod(_check_cfg)

    def __init__(self, task, cfg: dict, prior_cfg: dict, samples: int, rng: np.random.Generator):
        import torch  # noqa: F401  (imported here: algo=lqr never loads torch)

        from gpsexp.policy import GaussianMLP, PolicyPrior

        cfg = {k: v for k, v in dict(cfg).items() if k not in ("name", "_target_")}
        self.pcfg = policy_options(cfg.pop("policy", None), "algo.policy.")
        bad = sorted(set(cfg) - set(self.DEFAULTS))
        if bad:
            raise ValueError(f"algo={self.NAME}: unknown option(s) {bad}; allowed: {', '.join(sorted(self.DEFAULTS))}, policy")
        self.cfg = {**self.DEFAULTS, **cfg}
        self._check(self.cfg, task)
        if isinstance(samples, bool) or int(samples) != samples or int(samples) < 1:
            raise ValueError(f"samples must be a positive integer, got {samples}")
        self.task, self.N, self.iteration = task, int(samples), 0
        prior_cfg = dict(prior_cfg or {})
        M = len(task.conditions)
        self.trajs = [LocalTrajectory(task, m, self.cfg, prior_cfg, rng) for m in range(M)]
        aug = self.cfg["augment_iterations"]
        if aug == "auto":
            aug = 3 if prior_cfg.get("name", "none") != "none" or self.N <= 10 else 0
        self.augment = int(aug)
        self.augment_stride = int(self.cfg["augment_stride"])
        pp = self.cfg["policy_prior"]
        if pp == "auto":
            pp = "gmm" if prior_cfg.get("name") == "gmm" else "none"
        gmm_keys = ("max_clusters", "min_samples_per_cluster", "max_samples", "strength", "stride")
        gmm_cfg = {k: prior_cfg[k] for k in gmm_keys if prior_cfg.get("name") == "gmm" and k in prior_cfg}
        # one GMM prior for the policy linearization, shared by the conditions (the policy is one
        # function; its points [x, pi(x)] of all conditions' newest max_samples trajectories)
        self.policy_prior = (PolicyPrior(rng=spawn(rng, POLICY_PRIOR), max_iterations=self.cfg["policy_prior_iterations"],
                                         **gmm_cfg) if pp == "gmm" else None)
        seed = int(spawn(rng, POLICY_INIT).integers(2**62))
        self.policy = GaussianMLP(task.dO, task.dU, hidden=tuple(self.pcfg["hidden"]),
                                  activation=self.pcfg["activation"], init_std=self.pcfg["init_std"], seed=seed)
        # lambda_{i,t} (GPS: the dual variables; MDGPS: uniform policy-fit weights)
        self.lam = np.full((M, task.T), float(self.cfg.get("lambda0", 1.0)))
        self.history: list[list[np.ndarray]] = [[] for _ in range(M)]  # states of previous iterations

    # -- Algorithm 1 ---------------------------------------------------------------------
    def _train_policy(self, batches: list, targets: list, first: bool) -> dict:
        """Step 4: the Appendix A objective on the samples (and relabelled earlier states), with
        targets[m] (a controller per condition) as condition m's trajectory distribution;
        ``first`` selects the policy's init_iterations budget. Records the targets
        (``self.targets``: the controllers the policy was last fitted to)."""
        from gpsexp.policy import train_policy

        task = self.task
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
                wt.append(np.broadcast_to(w * self.lam[m][ts], X.shape[:2]).reshape(-1))
        self.targets = list(targets)
        return train_policy(self.policy, np.concatenate(obs), np.concatenate(mu), np.concatenate(prec),
                            np.concatenate(wt), ent_reg=self.pcfg["ent_reg"], seed=self.iteration,
                            **train_kwargs(self.pcfg, first))

    def _linearize(self, batches: list, npol) -> list:
        """Step 5 (first half): the policy's linear-Gaussian fit around each condition's samples,
        with the shared GMM prior (updated once with all conditions' samples) if configured."""
        from gpsexp.policy import linearize_policy

        reg = self.pcfg["linearization_regularization"]
        obs = [self.task.observe(b.X) for b in batches]
        if self.policy_prior is not None:
            self.policy_prior.update(np.concatenate([b.X for b in batches]), np.concatenate(obs), npol)
        return [linearize_policy(b.X, npol.mean(o), npol.cov, prior=self.policy_prior, regularization=reg)
                for b, o in zip(batches, obs)]

    def _evaluate_policy(self, npol) -> dict:
        from gpsexp.sampling import sample_policy

        task = self.task
        zeros = np.zeros((1, task.T, task.dU))
        return {label: sample_policy(task, c, npol, zeros) for label, c in conditions_by_label(task).items()}

    def _sample_and_fit(self):
        """Steps 2-3: N rollouts of every controller (on-policy MDGPS after its first iteration:
        of the policy, with its own noise) and one noise-free evaluation of every controller, then
        each condition's cost expansion and dynamics fit. Returns (batches, evals, models, times)."""
        t0 = time.perf_counter()
        if self.cfg.get("sample_on_policy") and self.iteration > 0:
            npol = self.policy.numpy_policy()
            batches = [lt.sample_policy(npol, self.N) for lt in self.trajs]
        else:
            batches = [lt.sample(self.N) for lt in self.trajs]
        evals = {lt.cond.label: lt.evaluate() for lt in self.trajs}
        t1 = time.perf_counter()
        models = [lt.fit(b) for lt, b in zip(self.trajs, batches)]
        return batches, evals, models, {"time/sample_s": t1 - t0, "time/fit_s": time.perf_counter() - t1}

    def _evaluate_and_log(self, npol, batches, evals, results, diags, policy_kl, info, times) -> IterationLog:
        """The policy's noise-free rollouts on every train and test condition, the states kept for
        relabelling in later iterations, and the iteration's log."""
        t0 = time.perf_counter()
        pevals = self._evaluate_policy(npol)
        times["time/eval_s"] = time.perf_counter() - t0
        for m, b in enumerate(batches):  # the states that later iterations relabel
            self.history[m] = ([b.X] + self.history[m])[: self.augment]
        return self._log(npol, batches, evals, pevals, results, diags, policy_kl, info, times)

    def _dual_step(self, m: int, kl_t: np.ndarray, eps_t: float) -> None:
        """lambda_{m,t} by the configured rule (gpsexp.algos.dual)."""
        cfg, rule = self.cfg, self.cfg["dual_update"]
        if rule in ("paper", "before_update"):
            self.lam[m] = dual.paper_step(self.lam[m], kl_t, cfg["alpha"])
        elif rule == "excess":
            self.lam[m] = dual.excess_step(self.lam[m], kl_t, cfg["alpha"], eps_t)
        else:  # reference: the scheduled additive step, then (from the 2nd iteration) doubling / halving
            lg = dual.schedule(cfg["lg_step_schedule"], self.iteration, cfg["schedule_iterations"])
            self.lam[m] = dual.reference_step(self.lam[m], kl_t, lg, rescale=self.iteration >= 1)

    def iterate(self) -> IterationLog:
        cfg = self.cfg
        batches, evals, models, times = self._sample_and_fit()
        before = dual.RULES[cfg["dual_update"]] == "before"
        n_inner = int(cfg["inner_iterations"])
        targets = [lt.ctrl for lt in self.trajs]  # the S-step first fits the controllers that sampled
        t_pol = t_lin = t_opt = 0.0
        for inner in range(n_inner):
            last = inner == n_inner - 1
            t2 = time.perf_counter()
            info = self._train_policy(batches, targets, first=self.iteration == 0 and inner == 0)
            npol = self.policy.numpy_policy()
            t3 = time.perf_counter()
            lins = self._linearize(batches, npol)
            t4 = time.perf_counter()
            if inner == 0:
                diags = [lt.adapt(dyn, cost) for lt, (dyn, cost) in zip(self.trajs, models)]
            results, policy_kl = [], []
            for m, (lt, (dyn, cost), lin) in enumerate(zip(self.trajs, models, lins)):
                if before and last:  # the violation left after step 4: the new policy against its targets
                    c = targets[m]
                    self._dual_step(m, lqg.PolicyTerm(lin, self.lam[m]).kl(c, *lqg.forward(dyn, c)),
                                    lt.epsilon / self.task.T)
                term = lqg.PolicyTerm(lin, self.lam[m].copy(), form=cfg["policy_kl"],
                                      inner_iterations=cfg["kl_inner_iterations"], passes=cfg["kl_passes"],
                                      relative=bool(cfg["relative_lambda"]))
                res = lt.step(dyn, cost, term)  # from the controller that sampled, in every inner iteration
                kl_t = term.kl(res.ctrl, res.mu, res.sigma)
                if not before and last:  # step 6 as ordered in Algorithm 1: KL(pi || p_i) per step, new controller
                    self._dual_step(m, kl_t, res.epsilon / self.task.T)
                results.append((res, term))
                policy_kl.append(kl_t)
            targets = [r.ctrl for r, _ in results]  # a later inner S-step fits the new controllers
            t_pol, t_lin, t_opt = t_pol + t3 - t2, t_lin + t4 - t3, t_opt + time.perf_counter() - t4
        for lt, (dyn, cost), (res, term) in zip(self.trajs, models, results):
            lt.commit(res, dyn, cost, term)
        times.update({"time/policy_s": t_pol, "time/policy_fit_s": t_lin, "time/opt_s": t_opt})
        return self._evaluate_and_log(npol, batches, evals, [r for r, _ in results], diags, policy_kl, info, times)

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

    def _log(self, npol, batches, evals, pevals, results, diags, policy_kl, info, times) -> IterationLog:
        task = self.task
        name = task.metric_name
        labels = [lt.cond.label for lt in self.trajs]
        samples = dict(zip(labels, batches))
        metrics = {**sample_metrics(name, samples, evals), **policy_metrics(task, pevals, labels),
                   **extras_summary(task, samples),  # e.g. the walker's fall_fraction
                   "policy_kl": float(np.mean(policy_kl))}
        for label, b in samples.items():
            metrics[f"{name}/{label}"] = float(np.mean(b.metric))
        metrics.update(step_metrics(self.trajs, results, diags))
        metrics.update({"diag/lambda": float(self.lam.mean()), "diag/lambda_max": float(self.lam.max()),
                        "diag/policy_loss": info["loss_after"], "diag/policy_lbfgs_iterations": info["iterations"],
                        "diag/policy_std": float(np.mean(np.exp(self.policy.log_std.detach().numpy()))),
                        "diag/eval_action_roughness": action_roughness(np.concatenate([b.U for b in evals.values()])),
                        "diag/policy_action_roughness": action_roughness(np.concatenate([pevals[k].U for k in labels]))})
        metrics.update(self._diagnostics(npol, evals, pevals))
        metrics.update(times)
        # renders: the controllers' mean rollouts on the train conditions, the policy's on the test ones
        shown = {**evals, **{k: v for k, v in pevals.items() if k not in labels}}
        log = IterationLog(self.iteration, self.N * len(self.trajs), metrics, shown,
                           {k: pevals[k] for k in labels})
        self.iteration += 1
        return log

    # -- artifacts and checkpoints -------------------------------------------------------
    def models(self) -> dict:
        """Torch modules to log as MLflow models at the end of a run: {name: (module, input_example)}."""
        return {"policy": (self.policy, np.zeros((1, self.task.dO)))}

    def snapshot(self) -> dict:
        """What the per-iteration checkpoint artifact keeps: controllers, policy weights and config."""
        return {"ctrl": [lt.ctrl.state_dict() for lt in self.trajs], "policy": self.policy.to_arrays(),
                "policy_config": self.policy.config(), "lam": self.lam.copy()}

    def state_dict(self) -> dict:
        return {"iteration": self.iteration, "trajs": [lt.state_dict() for lt in self.trajs],
                "lam": self.lam.copy(), "policy": self.policy.to_arrays(),
                "policy_prior": None if self.policy_prior is None else self.policy_prior.state_dict(),
                "history": [list(h) for h in self.history]}

    def load_state_dict(self, state: dict) -> None:
        self.iteration = int(state["iteration"])
        for lt, d in zip(self.trajs, state["trajs"]):
            lt.load_state_dict(d)
        self.lam = np.array(state["lam"], dtype=np.float64)
        self.policy.load_arrays(state["policy"])
        if self.policy_prior is not None and state["policy_prior"] is not None:
            self.policy_prior.load_state_dict(state["policy_prior"])
        self.history = [[np.array(x, dtype=np.float64) for x in h] for h in state["history"]]


class MDGPS(GPS):
    """``algo=mdgps``: mirror descent guided policy search (Montgomery & Levine 2016; the
    reference's ALG_MDGPS, gps_reference 5.4), beyond the paper: the same policy, samples,
    dynamics fit, policy linearization and evaluation as ``GPS``, but no dual variables. Per
    iteration and condition:

      C-step: p_i <- argmin E[l] s.t. KL(p_i || pibar_i) <= epsilon_i, with pibar_i the policy's
              linear-Gaussian fit around condition i's samples (the KL step of Sec. 3.1 anchored
              at the policy instead of the previous controller);
      S-step: the policy fitted to the new p_i at the samples (Appendix A's objective, uniform
              weights; previous iterations' states relabelled as in ``GPS``).

    epsilon_i adapts by Sec. 3.1's rule with the policy linearizations as the anchors: predicted
    improvement J(pibar_prev) - J(p_prev) under the previous model, actual J(pibar_prev) - J(pibar)
    with J(pibar) under the new model. At the first iteration the policy is fitted to the initial
    controllers before it is linearized. ``diag/lambda`` is not logged; ``policy_kl`` is
    KL(pi || p_i) after the C-step, per step, averaged. If the anchored step has no positive-definite
    solution even at eta_max (the fitted anchor can be ill-conditioned where the previous controller,
    which a KL step produced, never is), that condition's step is anchored at its current controller
    for this iteration, with a warning and ``diag/anchor_fallbacks`` counting it.
    """

    NAME = "mdgps"
    DEFAULTS = MDGPS_DEFAULTS
    _check = staticmethod(_check_common)

    def iterate(self) -> IterationLog:
        batches, evals, models, times = self._sample_and_fit()
        t2 = time.perf_counter()
        if self.iteration == 0:  # the policy first imitates the initial controllers
            self._train_policy(batches, [lt.ctrl for lt in self.trajs], first=True)
        npol = self.policy.numpy_policy()
        t3 = time.perf_counter()
        lins = self._linearize(batches, npol)
        t4 = time.perf_counter()
        diags = [lt.adapt(dyn, cost, current=lin) for lt, (dyn, cost), lin in zip(self.trajs, models, lins)]
        results, policy_kl, fallbacks = [], [], 0
        for lt, (dyn, cost), lin in zip(self.trajs, models, lins):
            try:
                res = lt.update(dyn, cost, anchor=lin)
            except lqg.NotPositiveDefinite as exc:  # no PD step around the fitted anchor even at eta_max:
                log.warning("mdgps: condition %s: %s; this iteration's step is anchored at the current "
                            "controller instead (diag/anchor_fallbacks)", lt.cond.label, exc)
                res = lt.update(dyn, cost)
                fallbacks += 1
            results.append(res)
            policy_kl.append(lqg.PolicyTerm(lin, np.ones(self.task.T)).kl(res.ctrl, res.mu, res.sigma))
        t5 = time.perf_counter()
        info = self._train_policy(batches, [r.ctrl for r in results], first=False)  # S-step: the new p_i
        npol = self.policy.numpy_policy()
        times.update({"time/policy_s": (t3 - t2) + (time.perf_counter() - t5), "time/policy_fit_s": t4 - t3,
                      "time/opt_s": t5 - t4})
        out = self._evaluate_and_log(npol, batches, evals, results, diags, policy_kl, info, times)
        for k in ("diag/lambda", "diag/lambda_max"):
            out.metrics.pop(k, None)
        out.metrics["diag/anchor_fallbacks"] = float(fallbacks)
        return out
