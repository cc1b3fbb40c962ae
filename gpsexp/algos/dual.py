"""Dual steps of guided policy search: how lambda_{i,t} (the policy constraint's weights) move.

Algorithm 1, step 6 is the paper's rule, a penalty method: lambda_t += alpha KL_t(pi || p) with
alpha = 10. The other rules here answer one problem of that rule: the KL it adds after the C-step
is mostly the trust-region move of that C-step (about epsilon / T per step), not the policy's fit
error, so on a cost of small scale lambda outgrows the trust region's eta after one iteration and
the controllers stop moving (docs/algorithms.md, "The dual step").

All functions are pure: lam (M, T) or (T,) >= 0 and kl of the same shape in, new lam out.

- ``paper_step``: lambda + alpha kl (Algorithm 1; used by ``dual_update=paper`` after the C-step
  and by ``dual_update=before_update`` after the S-step);
- ``excess_step``: lambda + alpha max(kl - eps_t, 0): only the divergence beyond one trust-region
  step eps_t = epsilon / T counts as a violation (``dual_update=excess``);
- ``reference_step``: the public reference's BADMM rule (gps_reference 5.3: ``lg_step`` steps of a
  log-linear schedule, then ``fixed_lg_step`` 3: each step's weight doubled where its KL is at or
  above mean + upper std of the condition's KLs, halved below mean - lower std;
  ``dual_update=reference``);
- ``relative_lambda=true`` (with any rule): lambda is relative to the trust region: the C-step's
  policy term is eta lambda_t KL_t, so the backward pass weighs it lambda_t at every eta
  (lqg.PolicyTerm.relative) and the dual search can always spend its epsilon;
- ``schedule``: the reference's log-linear interpolation of a schedule over the iterations.
"""
from __future__ import annotations

import numpy as np

__all__ = ["RULES", "paper_step", "excess_step", "reference_step", "schedule"]

# dual_update values: when the rule runs (after the S-step, before the C-step: "before"; after
# the C-step: "after") and which step it takes
RULES = {"paper": "after", "before_update": "before", "excess": "after", "reference": "before"}


def paper_step(lam: np.ndarray, kl: np.ndarray, alpha: float) -> np.ndarray:
    """Algorithm 1, step 6: lam + alpha kl (lam, kl same shape; kl >= 0)."""
    return np.asarray(lam, dtype=np.float64) + float(alpha) * np.asarray(kl, dtype=np.float64)


def excess_step(lam: np.ndarray, kl: np.ndarray, alpha: float, eps_t: float) -> np.ndarray:
    """lam + alpha max(kl - eps_t, 0): lambda rises only by the KL beyond one trust-region step
    eps_t (the C-step's bound per time step, epsilon / T)."""
    kl = np.asarray(kl, dtype=np.float64)
    return np.asarray(lam, dtype=np.float64) + float(alpha) * np.maximum(kl - float(eps_t), 0.0)


def reference_step(lam: np.ndarray, kl: np.ndarray, lg_step: float, increase: float = 2.0,
                   decrease: float = 0.5, upper: float = 0.5, lower: float = 1.0,
                   rescale: bool = True) -> np.ndarray:
    """The reference's BADMM weight update, per condition (row of lam, kl (M, T) or one (T,)):
    lam + lg_step kl, then (if ``rescale``; the reference: once a previous KL exists) times
    ``increase`` where kl >= mean + upper std and times ``decrease`` where kl < mean - lower std
    (mean, std over that condition's time steps). Stays >= 0."""
    kl = np.asarray(kl, dtype=np.float64)
    out = np.maximum(np.asarray(lam, dtype=np.float64) + float(lg_step) * kl, 0.0)
    if not rescale:
        return out
    mean = kl.mean(axis=-1, keepdims=True)
    std = kl.std(axis=-1, keepdims=True)
    return np.where(kl >= mean + upper * std, out * increase, np.where(kl < mean - lower * std, out * decrease, out))


def schedule(values, iteration: int, iterations: int) -> float:
    """The value of a schedule at 0-based ``iteration`` of ``iterations``: log-linear
    interpolation of ``values`` (one or more positive numbers, evenly spread over the run) at
    s = min((iteration + 1) / (iterations - 1), 1) (the reference's ``_set_interp_values``)."""
    v = np.atleast_1d(np.asarray(values, dtype=np.float64))
    if v.size == 1:
        return float(v[0])
    s = min((iteration + 1) / max(iterations - 1, 1), 1.0)
    return float(np.exp(np.interp(s, np.linspace(0.0, 1.0, v.size), np.log(v))))
