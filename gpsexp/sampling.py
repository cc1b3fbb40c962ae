"""Rollouts of linear-Gaussian controllers (and, later, policies) on a task -> SampleBatch.

Exploration noise is temporally smoothed as in the reference implementation: unit Gaussian noise
xi (T, dU) filtered in time with a Gaussian of ``sigma`` steps, then renormalized to unit
empirical variance per dimension; the action is u_t = K_t x_t + k_t + chol(C_t) xi_t.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy.ndimage import gaussian_filter1d

from gpsexp.lingauss import LinearGaussianController

__all__ = ["SampleBatch", "smooth_noise", "rollout", "sample_controller"]


@dataclass
class SampleBatch:
    """N rollouts of one condition: X (N, T, dX), U (N, T, dU), obs (N, T, dO), cost (N, T),
    metric (N,), noise (N, T, dU) (the unit noise that drove the actions)."""

    X: np.ndarray
    U: np.ndarray
    obs: np.ndarray
    cost: np.ndarray
    metric: np.ndarray
    noise: np.ndarray

    @property
    def N(self) -> int:
        return self.X.shape[0]


def smooth_noise(rng: np.random.Generator, N: int, T: int, dU: int, sigma: float = 2.0,
                 renormalize: bool = True) -> np.ndarray:
    """Temporally smoothed unit noise (N, T, dU); sigma in time steps (0: white noise)."""
    xi = rng.standard_normal((N, T, dU))
    if sigma > 0:
        xi = gaussian_filter1d(xi, sigma, axis=1, mode="nearest")
        if renormalize:
            xi /= np.maximum(xi.std(axis=1, keepdims=True), 1e-12)
    return xi


def rollout(task, cond, act: Callable[[int, np.ndarray], np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """One rollout with action function act(t, x) -> u; returns X (T, dX), U (T, dU)."""
    T = task.T
    X = np.empty((T, task.dX))
    U = np.empty((T, task.dU))
    x = task.reset(cond)
    for t in range(T):
        X[t] = x
        U[t] = act(t, x)
        if t < T - 1:
            x = task.step(U[t])
    return X, U


def sample_controller(task, cond, ctrl: LinearGaussianController, noise: np.ndarray) -> SampleBatch:
    """Rollouts of a linear-Gaussian controller, one per noise sequence in noise (N, T, dU)
    (zeros give the noise-free mean rollout)."""
    noise = np.asarray(noise, dtype=np.float64)
    if noise.ndim != 3 or noise.shape[1:] != (task.T, task.dU):
        raise ValueError(f"noise must have shape (N, {task.T}, {task.dU}), got {noise.shape}")
    # u_t = K_t x + k_t + L_t xi_t; precompute the open-loop part k_t + L_t xi_t per rollout.
    K = ctrl.K
    Xs, Us = [], []
    for xi in noise:
        ff = ctrl.k + np.einsum("tij,tj->ti", ctrl.chol, xi)
        X, U = rollout(task, cond, lambda t, x: K[t] @ x + ff[t])
        Xs.append(X)
        Us.append(U)
    X, U = np.stack(Xs), np.stack(Us)
    if hasattr(task, "evaluate"):  # one kinematics pass for both
        cost, metric = task.evaluate(X, U, cond)
    else:
        cost, metric = task.cost(X, U, cond), task.metric(X, cond)
    return SampleBatch(X, U, task.observe(X), cost, metric, noise)
