"""``algo=lqr``: trajectory optimization under unknown dynamics (Section 3; "ours" in Figure 1).

Per iteration and condition (``LocalTrajectory``): N rollouts of the current linear-Gaussian
controller with smoothed exploration noise; cost expansion around the samples; dynamics fit
(plain regression, or with the GMM background prior over the current and previous iterations'
samples, Section 3.2); step-size adaptation from predicted vs actual improvement; the
KL-constrained update (Section 3.1).
"""
from __future__ import annotations

import time


from gpsexp.algos.base import Configured, IterationLog, extras_summary, sample_metrics
from gpsexp.algos.local import LocalTrajectory, step_metrics
from gpsexp.schema import LQRConfig

__all__ = ["LQR"]


class LQR(Configured):
    """KL-constrained LQR on fitted time-varying linear dynamics, one controller per condition.

    Options (``schema.LQRConfig``): kl_step (epsilon per time step; the total bound is kl_step *
    step_mult * T), min_step_mult, max_step_mult (bounds of the adapted step_mult), init_eta,
    noise_sigma (time steps), noise_renormalize, regularization (of the dynamics fit), eta_min,
    eta_max.
    """

    Config = LQRConfig

    def __init__(self, task, cfg=None, prior=None, samples=None, rng=None, **options):
        super().__init__(task, cfg, prior, samples, rng, **options)
        self.trajs = [LocalTrajectory(task, m, self.cfg, self.prior_cfg, rng) for m in range(len(task.conditions))]

    def iterate(self) -> IterationLog:
        task = self.task
        times = {"time/sample_s": 0.0, "time/fit_s": 0.0, "time/opt_s": 0.0}
        batches, evals, results, diags = {}, {}, [], []
        for lt in self.trajs:
            label = lt.cond.label
            t0 = time.perf_counter()
            batches[label] = batch = lt.sample(self.N)
            evals[label] = lt.evaluate()
            t1 = time.perf_counter()
            dyn, cost = lt.fit(batch)
            t2 = time.perf_counter()
            diags.append(lt.adapt(dyn, cost))
            results.append(lt.update(dyn, cost))
            t3 = time.perf_counter()
            times["time/sample_s"] += t1 - t0
            times["time/fit_s"] += t2 - t1
            times["time/opt_s"] += t3 - t2
        name = task.metric_name
        metrics = {**sample_metrics(name, batches, evals), **step_metrics(self.trajs, results, diags), **times}
        metrics.update(extras_summary(task, batches))  # e.g. the walker's fall_fraction
        metrics.update(extras_summary(task, evals, prefix="eval_"))
        log = IterationLog(self.iteration, self.N * len(task.conditions), metrics, evals)
        self.iteration += 1
        return log

    # -- checkpoints ---------------------------------------------------------------------
    def snapshot(self) -> dict:
        """What the per-iteration checkpoint artifact keeps: the controllers (plain data)."""
        return {"ctrl": [lt.ctrl.state_dict() for lt in self.trajs]}

    def state_dict(self) -> dict:
        return {"iteration": self.iteration, "trajs": [lt.state_dict() for lt in self.trajs]}

    def load_state_dict(self, state: dict) -> None:
        self.iteration = int(state["iteration"])
        for lt, d in zip(self.trajs, state["trajs"]):
            lt.load_state_dict(d)
