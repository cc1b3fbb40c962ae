"""``algo=rwr`` and ``algo=cem``: reward-weighted regression and the cross-entropy method (Section 5.1).

"RWR is an EM algorithm that fits the policy to previous samples weighted by the exponential of
their reward, and CEM fits the policy to the best samples in each batch. With Gaussian
trajectories, CEM and RWR only differ in the weights." Both refit by weighted maximum likelihood
(``episodic.Episodic``: the linear-Gaussian controllers of Figure 1 or, ``policy=nn``, the
network of Figure 2).

* RWR [18, 11]: w_n = exp(beta (R_n - max R) / std(R)), R_n = -total cost of rollout n. The
  returns are standardized (a scale-free transformation: a fixed temperature on raw returns
  would depend on each task's cost scale); beta is the temperature in standard deviations.
* CEM [21]: w_n = 1 for the ceil(elite_fraction N) rollouts of highest return, else 0.
"""
from __future__ import annotations

import math

import numpy as np

from gpsexp.algos.episodic import Episodic
from gpsexp.schema import CEMConfig, RWRConfig

__all__ = ["rwr_weights", "cem_weights", "RWR", "CEM"]


def rwr_weights(R: np.ndarray, beta: float) -> tuple[np.ndarray, dict]:
    """exp(beta (R - max R) / std(R)) (N,) for returns R (N,); equal returns: equal weights."""
    R = np.asarray(R, dtype=np.float64)
    s = float(R.std())
    if not s > 0:
        return np.ones_like(R), {"beta": float(beta)}
    return np.exp(beta * (R - R.max()) / s), {"beta": float(beta)}


def cem_weights(R: np.ndarray, elite_fraction: float) -> tuple[np.ndarray, dict]:
    """1 for the ceil(elite_fraction N) highest returns of R (N,), 0 for the others (ties broken
    by order: exactly that many elites)."""
    R = np.asarray(R, dtype=np.float64)
    n = min(len(R), max(1, math.ceil(elite_fraction * len(R) - 1e-9)))
    w = np.zeros_like(R)
    w[np.argsort(-R, kind="stable")[:n]] = 1.0
    return w, {"elites": float(n)}


class RWR(Episodic):
    """Reward-weighted regression. Options (``schema.RWRConfig``; ``algo=rwr_nn``:
    ``schema.RWRNNConfig``): beta (> 0, temperature on standardized returns) and the weighted
    refit's keys (policy: lingauss | nn)."""

    Config = RWRConfig

    def weights(self, R, m):
        return rwr_weights(R, self.cfg.beta)


class CEM(Episodic):
    """Cross-entropy method. Options (``schema.CEMConfig``; ``algo=cem_nn``: ``schema.CEMNNConfig``):
    elite_fraction in (0, 1] and the weighted refit's keys (policy: lingauss | nn)."""

    Config = CEMConfig

    def weights(self, R, m):
        return cem_weights(R, self.cfg.elite_fraction)
