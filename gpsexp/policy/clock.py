"""A network that knows the step: the clock as extra inputs (``algo.policy.clock``).

The paper's policy is stationary, pi(u | o). With ``clock = n > 0`` the network's input is the
observation o_t followed by the 2n features sin(2 pi 2^j t / T), cos(2 pi 2^j t / T), j = 0..n-1,
of the step t of a horizon of T steps: a time-indexed policy pi(u | o_t, t), the simplest memory
input (it carries the phase of a motion the observation does not tell apart). The network itself
(``GaussianMLP``) sees the inputs; ``ClockedPolicy`` wraps its numpy snapshot so that callers pass
observations: ``mean`` of observations with a time axis of T steps, ``act_at(t, obs, xi)`` in a
rollout (``sampling.sample_policy`` calls it for a policy with ``timed``).
"""
from __future__ import annotations

import numpy as np

__all__ = ["clock_features", "policy_inputs", "ClockedPolicy"]


def clock_features(steps, horizon: int, n: int) -> np.ndarray:
    """(len(steps), 2n): per step t, [sin(2 pi 2^j t / T), cos(2 pi 2^j t / T)] for j = 0..n-1
    (T = horizon); n = 0 gives (len(steps), 0)."""
    t = np.asarray(steps, dtype=np.float64).reshape(-1, 1) / float(horizon)
    f = 2.0 * np.pi * (2.0 ** np.arange(int(n)))[None, :] * t  # (k, n)
    return np.stack([np.sin(f), np.cos(f)], axis=2).reshape(len(t), 2 * int(n))


def policy_inputs(O: np.ndarray, steps, horizon: int, n: int) -> np.ndarray:
    """The network's inputs for observations O (..., k, dO) at the k steps ``steps``: O and the
    clock features of its step, (..., k, dO + 2n); O itself when n = 0."""
    O = np.asarray(O, dtype=np.float64)
    if not n:
        return O
    F = clock_features(steps, horizon, n)
    if F.shape[0] != O.shape[-2]:
        raise ValueError(f"policy_inputs: {O.shape[-2]} steps of observations, {F.shape[0]} steps given")
    return np.concatenate([O, np.broadcast_to(F, O.shape[:-1] + F.shape[-1:])], axis=-1)


class ClockedPolicy:
    """A policy of observations and the step, around ``inner`` (a NumpyPolicy or anything with
    ``mean(inputs)``, ``act(inputs, xi)``, ``dO`` (the inputs), ``dU``, ``std``, ``cov``) whose inputs are
    ``policy_inputs``: ``mean(O)`` for O (..., T, dO) over the whole horizon, ``mean_at(O, steps)``
    at given steps, ``act_at(t, obs, xi)`` for one observation (dO,) at step t."""

    timed = True

    def __init__(self, inner, horizon: int, n: int):
        self.inner, self.horizon, self.n = inner, int(horizon), int(n)
        self.F = clock_features(np.arange(self.horizon), self.horizon, self.n)
        self.dO = int(inner.dO) - 2 * self.n  # the observation's size (the inner network's inputs less the clock)
        self.dU, self.std, self.cov = inner.dU, inner.std, inner.cov

    def mean(self, obs) -> np.ndarray:
        o = np.asarray(obs, dtype=np.float64)
        if o.ndim < 2 or o.shape[-2] != self.horizon:
            raise ValueError(f"obs: a clocked policy's mean needs a time axis of its horizon {self.horizon} "
                             f"(shape (..., {self.horizon}, dO)), got {o.shape}; use mean_at(obs, steps)")
        return self.mean_at(o, np.arange(self.horizon))

    def mean_at(self, obs, steps) -> np.ndarray:
        return self.inner.mean(policy_inputs(obs, steps, self.horizon, self.n))

    def act_at(self, t: int, obs: np.ndarray, xi: np.ndarray | None = None) -> np.ndarray:
        return self.inner.act(np.concatenate([obs, self.F[t]]), xi)

    def act(self, obs, xi=None):
        raise TypeError("a clocked policy needs the step: act_at(t, obs, xi)")
