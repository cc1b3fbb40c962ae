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
Where the paper form's step has no PD solution at any eta (its M_t uses the state marginals under
the fitted dynamics, which can diverge), that condition's step takes the reference's KL form
instead, with a warning (``diag/policy_kl_fallbacks``), as MDGPS falls back to its controller.
"""
from __future__ import annotations

import logging
from dataclasses import replace

import numpy as np

from gpsexp import lqg
from gpsexp.algos import dual
from gpsexp.algos.base import IterationLog
from gpsexp.algos.policy_search import IterationResult, PolicySearch, Timer, action_roughness
from gpsexp.schema import GPSConfig

log = logging.getLogger("gpsexp")

__all__ = ["GPS", "action_roughness"]


class GPS(PolicySearch):
    """Guided policy search with a GaussianMLP policy and one LocalTrajectory per train condition.

    Options (``schema.GPSConfig``): the trajectory optimizer's and the policy search's keys
    (``PolicySearch``), and alpha (dual step), lambda0 (initial lambda_{i,t}), policy_kl ("paper" |
    "reference"), kl_inner_iterations, kl_passes (lqg.PolicyTerm), dual_update and its
    lg_step_schedule / schedule_iterations, relative_lambda, inner_iterations.
    """

    Config = GPSConfig

    def __init__(self, task, cfg=None, prior=None, samples=None, rng=None, **options):
        super().__init__(task, cfg, prior, samples, rng, **options)
        self.lam = np.full((len(self.trajs), task.T), float(self.cfg.lambda0))  # lambda_{i,t}

    def step_weights(self) -> np.ndarray:
        return self.lam

    def _dual_step(self, m: int, kl_t: np.ndarray, eps_t: float) -> None:
        """lambda_{m,t} by the configured rule (gpsexp.algos.dual)."""
        cfg, rule = self.cfg, self.cfg.dual_update
        if rule in ("paper", "before_update"):
            self.lam[m] = dual.paper_step(self.lam[m], kl_t, cfg.alpha)
        elif rule == "excess":
            self.lam[m] = dual.excess_step(self.lam[m], kl_t, cfg.alpha, eps_t)
        else:  # reference: the scheduled additive step, then (from the 2nd iteration) doubling / halving
            lg = dual.schedule(list(cfg.lg_step_schedule), self.iteration, cfg.schedule_iterations)
            self.lam[m] = dual.reference_step(self.lam[m], kl_t, lg, rescale=self.iteration >= 1)

    def iterate(self) -> IterationLog:
        cfg, timer = self.cfg, Timer()
        batches, evals, models = self.sample_and_fit(timer)
        before = dual.RULES[cfg.dual_update] == "before"
        n_inner = int(cfg.inner_iterations)
        targets = [lt.ctrl for lt in self.trajs]  # the S-step first fits the controllers that sampled
        for inner in range(n_inner):
            last = inner == n_inner - 1
            with timer("policy"):
                info = self.train_policy(batches, targets, first=self.iteration == 0 and inner == 0)
                npol = self.policy.numpy_policy()
            with timer("policy_fit"):
                lins = self.linearize(batches, npol)
            with timer("opt"):
                if inner == 0:
                    diags = self.adapt(models)
                results, policy_kl, fallbacks = [], [], 0
                for m, (lt, (dyn, cost), lin) in enumerate(zip(self.trajs, models, lins)):
                    if before and last:  # the violation left after step 4: the new policy against its targets
                        c = targets[m]
                        self._dual_step(m, lqg.PolicyTerm(lin, self.lam[m]).kl(c, *lqg.forward(dyn, c)),
                                        lt.epsilon / self.task.T)
                    term = lqg.PolicyTerm(lin, self.lam[m].copy(), form=cfg.policy_kl,
                                          inner_iterations=cfg.kl_inner_iterations, passes=cfg.kl_passes,
                                          relative=bool(cfg.relative_lambda))
                    try:
                        res = lt.step(dyn, cost, term)  # from the controller that sampled, in every inner iteration
                    except lqg.NotPositiveDefinite as exc:
                        if term.form != "paper":
                            raise
                        # the paper form needs the state marginals under the fitted dynamics; where they
                        # diverge no eta gives a PD step: this step takes the reference's KL(p || pi)
                        log.warning("gps: condition %s: %s; this step uses the reference's policy KL "
                                    "(algo.policy_kl=reference) instead (diag/policy_kl_fallbacks)",
                                    lt.cond.label, exc)
                        term = replace(term, form="reference")
                        res = lt.step(dyn, cost, term)
                        fallbacks += 1
                    kl_t = term.kl(res.ctrl, res.mu, res.sigma)
                    if not before and last:  # step 6 as ordered in Algorithm 1: KL(pi || p_i) per step, new controller
                        self._dual_step(m, kl_t, res.epsilon / self.task.T)
                    results.append((res, term))
                    policy_kl.append(kl_t)
            targets = [r.ctrl for r, _ in results]  # a later inner S-step fits the new controllers
        for lt, (dyn, cost), (res, term) in zip(self.trajs, models, results):
            lt.commit(res, dyn, cost, term)
        extra = {"diag/lambda": float(self.lam.mean()), "diag/lambda_max": float(self.lam.max()),
                 "diag/policy_kl_fallbacks": float(fallbacks)}
        return self.finish(IterationResult(npol, batches, evals, [r for r, _ in results], diags, policy_kl, info,
                                           timer, extra))

    # -- checkpoints ---------------------------------------------------------------------
    def snapshot(self) -> dict:
        return {**super().snapshot(), "lam": self.lam.copy()}

    def state_dict(self) -> dict:
        return {**super().state_dict(), "lam": self.lam.copy()}

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        self.lam = np.array(state["lam"], dtype=np.float64)
