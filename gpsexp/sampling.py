"""Rollouts of linear-Gaussian controllers and stationary policies on a task -> SampleBatch.

Exploration noise is temporally smoothed as in the reference implementation: unit Gaussian noise
xi (T, dU) filtered in time with a Gaussian of ``sigma`` steps, then renormalized to unit
empirical variance per dimension; the action is u_t = K_t x_t + k_t + chol(C_t) xi_t.

Commanded versus applied actions. The controller commands u_t; MuJoCo clamps it to the
actuators' ctrlrange before applying it. A batch keeps both: ``U_cmd`` (what the controller
commanded: the variable of the controller's Gaussian p(u|x) and of its KL) and ``U``, the action
the algorithms fit the dynamics to and evaluate the cost on. ``U`` is chosen by the task option
``actions`` (conf/task/*.yaml; the Task protocol's default is ``commanded``): ``commanded`` (U = U_cmd: the fitted dynamics map what the
controller outputs to x_{t+1}, clamp included, so the LQR's model and its controller speak about
the same variable) or ``applied`` (U = clip(U_cmd): the fitted dynamics see the actions the plant
really applied; the default: measured better on the octopus, whose learned activations often sit
at their limits, and on par on peg3d).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Protocol

import numpy as np
from scipy.ndimage import gaussian_filter1d

from gpsexp.lingauss import LinearGaussianController

__all__ = ["SampleBatch", "Policy", "smooth_noise", "rollout", "sample_controller", "sample_policy"]


@dataclass
class SampleBatch:
    """N rollouts of one condition.

    X (N, T, dX) states, X[:, t] the state at which action t is taken (X[:, 0] = x0);
    U (N, T, dU) the actions the algorithms use (dynamics fit, cost): the commanded or the applied
    (clamped) actions according to the task option ``actions``; obs (N, T, dO) observations
    task.observe(X); cost (N, T) per-step cost of (X, U); metric (N,) the task metric;
    noise (N, T, dU) the unit noise that drove the actions; U_cmd (N, T, dU) the actions the
    controller or policy commanded (before MuJoCo's clamp; equal to U under ``commanded``);
    kin: the task's ``batch_kinematics(X, cond)`` when the sampler was asked to keep them (the
    cost expansion's kinematics, computed once with the cost and metric), else None.
    """

    X: np.ndarray
    U: np.ndarray
    obs: np.ndarray
    cost: np.ndarray
    metric: np.ndarray
    noise: np.ndarray
    U_cmd: np.ndarray | None = None
    kin: dict | None = None

    def __post_init__(self):
        if self.U_cmd is None:
            self.U_cmd = self.U

    @property
    def N(self) -> int:
        return self.X.shape[0]


class Policy(Protocol):
    """A stationary stochastic policy: u = act(obs (dO,), xi (dU,)) with unit noise xi."""

    def act(self, obs: np.ndarray, xi: np.ndarray) -> np.ndarray: ...


def smooth_noise(rng: np.random.Generator, N: int, T: int, dU: int, sigma: float = 2.0,
                 renormalize: bool = True) -> np.ndarray:
    """Temporally smoothed unit noise (N, T, dU); sigma in time steps (0: white noise).

    Each (rollout, action dimension) sequence of white noise is filtered with a Gaussian kernel
    of std ``sigma`` steps (scipy ``gaussian_filter1d``, mode "nearest"), then divided by its
    empirical std over time, so every sequence has unit empirical variance.
    """
    if not np.isfinite(sigma) or sigma < 0:
        raise ValueError(f"noise sigma must be a finite number >= 0 (time steps), got {sigma}")
    xi = rng.standard_normal((N, T, dU))
    if sigma > 0:
        xi = gaussian_filter1d(xi, sigma, axis=1, mode="nearest")
        if renormalize:
            xi /= np.maximum(xi.std(axis=1, keepdims=True), 1e-12)
    return xi


def rollout(task, cond, act: Callable[[int, np.ndarray], np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """One rollout with action function act(t, x) -> u; returns X (T, dX), U (T, dU) (commanded):
    ``task.rollout`` (the Task protocol's loop, or a task's tighter one). The last action U[T-1]
    is recorded but not simulated (no state follows it)."""
    return task.rollout(cond, act)


def _check_noise(task, noise) -> np.ndarray:
    noise = np.asarray(noise, dtype=np.float64)
    if noise.ndim != 3 or noise.shape[1:] != (task.T, task.dU):
        raise ValueError(f"noise must have shape (N, {task.T}, {task.dU}), got {noise.shape}")
    return noise


def _batch(task, cond, X: np.ndarray, U_cmd: np.ndarray, noise: np.ndarray,
           kinematics: bool = False) -> SampleBatch:
    """Cost and metric of rollouts (X, U_cmd) on the actions the task's ``actions`` option picks;
    ``kinematics``: keep the task's ``batch_kinematics`` (where it has them) in the batch."""
    U = task.applied_actions(U_cmd) if task.actions == "applied" else U_cmd
    kin = task.batch_kinematics(X, cond) if kinematics else None
    cost, metric = task.evaluate(X, U, cond, kin=kin)  # one kinematics pass for both
    return SampleBatch(X, U, task.observe(X), cost, metric, noise, U_cmd, kin)


def sample_controller(task, cond, ctrl: LinearGaussianController, noise: np.ndarray,
                      kinematics: bool = False) -> SampleBatch:
    """Rollouts of a linear-Gaussian controller, one per noise sequence in noise (N, T, dU)
    (zeros give the noise-free mean rollout): u_t = K_t x_t + k_t + chol(C_t) xi_t.
    ``kinematics``: keep the cost expansion's kinematics in the batch (``SampleBatch.kin``)."""
    noise = _check_noise(task, noise)
    # precompute the open-loop part k_t + L_t xi_t per rollout.
    K = ctrl.K
    Xs, Us = [], []
    for xi in noise:
        ff = ctrl.k + np.einsum("tij,tj->ti", ctrl.chol, xi) if xi.any() else ctrl.k  # zeros: evaluation
        X, U = task.rollout_linear(cond, K, ff)
        Xs.append(X)
        Us.append(U)
    return _batch(task, cond, np.stack(Xs), np.stack(Us), noise, kinematics)


def sample_policy(task, cond, policy: Policy, noise: np.ndarray, kinematics: bool = False) -> SampleBatch:
    """Rollouts of a stationary policy: u_t = policy.act(task.observe(x_t), xi_t), one per noise
    sequence in noise (N, T, dU) (zeros: noise-free evaluation rollouts); of a policy with
    ``timed`` (a clocked network): u_t = policy.act_at(t, task.observe(x_t), xi_t); ``kinematics``
    as in ``sample_controller``."""
    noise = _check_noise(task, noise)
    Xs, Us = [], []
    for xi in noise:
        if getattr(policy, "timed", False):  # a clocked policy (gpsexp.policy.clock) acts on the step too
            X, U = task.rollout(cond, lambda t, x: np.asarray(policy.act_at(t, task.observe(x), xi[t]), dtype=np.float64))
        else:
            X, U = task.rollout(cond, lambda t, x: np.asarray(policy.act(task.observe(x), xi[t]), dtype=np.float64))
        Xs.append(X)
        Us.append(U)
    return _batch(task, cond, np.stack(Xs), np.stack(Us), noise, kinematics)
