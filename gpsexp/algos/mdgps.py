"""``algo=mdgps``: mirror descent guided policy search (Montgomery & Levine 2016; the reference's
ALG_MDGPS, gps_reference 5.4), beyond the paper.

The same policy, samples, dynamics fit, policy linearization and evaluation as ``algo=gps``
(``PolicySearch``), but no dual variables. Per iteration and condition:

  C-step: p_i <- argmin E[l] s.t. KL(p_i || pibar_i) <= epsilon_i, with pibar_i the policy's
          linear-Gaussian fit around condition i's samples (the KL step of Sec. 3.1 anchored at
          the policy instead of the previous controller);
  S-step: the policy fitted to the new p_i at the samples (Appendix A's objective, uniform
          weights; previous iterations' states relabelled as in ``GPS``).

epsilon_i adapts by Sec. 3.1's rule with the policy linearizations as the anchors: predicted
improvement J(pibar_prev) - J(p_prev) under the previous model, actual J(pibar_prev) - J(pibar)
with J(pibar) under the new model. At the first iteration the policy is fitted to the initial
controllers before it is linearized. ``policy_kl`` is KL(pi || p_i) after the C-step, per step,
averaged. If the anchored step has no positive-definite solution even at eta_max (the fitted
anchor can be ill-conditioned where the previous controller, which a KL step produced, never is),
that condition's step is anchored at its current controller for this iteration, with a warning and
``diag/anchor_fallbacks`` counting it; if that step has none either (the fitted model diverges under
any controller), the controller is kept for this iteration (``LocalTrajectory.hold``, a warning,
``diag/held_steps``). ``sample_on_policy``: from the second iteration the policy,
with its own (smoothed) noise, collects each condition's rollouts (on-policy MDGPS).
"""
from __future__ import annotations

import logging

import numpy as np

from gpsexp import lqg
from gpsexp.algos.base import IterationLog
from gpsexp.algos.policy_search import IterationResult, PolicySearch, Timer
from gpsexp.schema import MDGPSConfig

log = logging.getLogger("gpsexp")

__all__ = ["MDGPS"]


class MDGPS(PolicySearch):
    """Mirror descent GPS: the C-step anchored at the policy's linearization, then the S-step."""

    Config = MDGPSConfig

    def on_policy(self) -> bool:
        return bool(self.cfg.sample_on_policy) and self.iteration > 0

    def iterate(self) -> IterationLog:
        timer = Timer()
        batches, evals, models = self.sample_and_fit(timer)
        with timer("policy"):
            if self.iteration == 0:  # the policy first imitates the initial controllers
                self.train_policy(batches, [lt.ctrl for lt in self.trajs], first=True)
            npol = self.policy.numpy_policy()
        with timer("policy_fit"):
            lins = self.linearize(batches, npol)
        with timer("opt"):
            diags = self.adapt(models, lins)  # the policy linearizations are the anchors
            results, policy_kl, fallbacks, held = [], [], 0, 0
            for lt, (dyn, cost), lin in zip(self.trajs, models, lins):
                res, depth = _c_step(lt, dyn, cost, lin)
                fallbacks += depth >= 1
                held += depth == 2
                results.append(res)
                with np.errstate(over="ignore", invalid="ignore"):  # a held step's marginals may diverge
                    policy_kl.append(lqg.PolicyTerm(lin, np.ones(self.task.T)).kl(res.ctrl, res.mu, res.sigma))
        with timer("policy"):
            info = self.train_policy(batches, [r.ctrl for r in results], first=False)  # S-step: the new p_i
            npol = self.policy.numpy_policy()
        return self.finish(IterationResult(npol, batches, evals, results, diags, policy_kl, info, timer,
                                           {"diag/anchor_fallbacks": float(fallbacks),
                                            "diag/held_steps": float(held)}))


def _c_step(lt, dyn, cost, lin):
    """One condition's C-step: (StepResult, depth) with depth 0 for the step anchored at the policy
    linearization ``lin``, 1 where that has no PD solution at any eta and the step is anchored at the
    condition's own controller instead, 2 where neither has one and the controller is kept
    (``LocalTrajectory.hold``); each fallback with a warning."""
    try:
        return lt.update(dyn, cost, anchor=lin), 0
    except lqg.NotPositiveDefinite as exc:  # the fitted anchor can be ill-conditioned
        log.warning("mdgps: condition %s: %s; this iteration's step is anchored at the current "
                    "controller instead (diag/anchor_fallbacks)", lt.cond.label, exc)
    try:
        return lt.update(dyn, cost), 1
    except lqg.NotPositiveDefinite as exc:  # the fitted model diverges under any controller
        log.warning("mdgps: condition %s: %s; no step this iteration: the controller is kept "
                    "(diag/held_steps)", lt.cond.label, exc)
    return lt.hold(dyn, cost), 2
