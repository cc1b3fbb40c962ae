"""How well the policy matches its controllers: fit quality on given states (pure numpy).

``fit_quality(pred, mu, prec)`` compares the policy's mean actions ``pred`` (M, dU) with the
controllers' ``mu`` (M, dU) = K_t x + k_t at the same M states, where the controllers' precisions
are ``prec`` (M, dU, dU) = C_t^-1:

- ``r2``: 1 - sum_i (mu_ij - pred_ij)^2 / sum_i (mu_ij - mean_i mu_ij)^2, averaged over the action
  dimensions j (dimensions whose target does not vary are left out; nan if none varies);
- ``error``: mean_i (mu_i - pred_i)^T P_i (mu_i - pred_i), the precision-weighted squared error
  (twice the mean term of Appendix A's objective per point; about dU when the policy misses by
  the controllers' own noise);
- ``rms``: sqrt(mean_i |mu_i - pred_i|^2 / dU), the action error in action units.

``controller_targets(ctrl, X)`` gives (mu, prec) of a linear-Gaussian controller at states X.

``condition_spread(O, parts)`` measures whether rollouts of different conditions share a path in
what the policy sees: O (M, T, dO) holds one rollout per condition; per time step the standard
deviation across the M rollouts of each observation dimension, rms over the dimensions, averaged
over each of ``parts`` equal parts of the horizon. Where the conditions differ only in what the
policy cannot see (a hole's position), a policy can tell them apart only where this is large.
"""
from __future__ import annotations

import numpy as np

__all__ = ["fit_quality", "controller_targets", "condition_spread"]


def controller_targets(ctrl, X: np.ndarray, steps=slice(None)) -> tuple[np.ndarray, np.ndarray]:
    """mu (N, T', dU) = K_t x_nt + k_t and prec (N, T', dU, dU) = C_t^-1 of ``ctrl`` at the states
    X (N, T', dX) of its time steps ``steps`` (a slice of 0..T-1; default all, T' = T)."""
    X = np.asarray(X, dtype=np.float64)
    mu = np.einsum("tux,ntx->ntu", ctrl.K[steps], X) + ctrl.k[steps]
    P = ctrl.prec[steps]
    return mu, np.broadcast_to(P, X.shape[:2] + P.shape[1:])


def fit_quality(pred: np.ndarray, mu: np.ndarray, prec: np.ndarray) -> dict:
    """{"r2", "error", "rms"} of predictions pred (M, dU) against targets mu (M, dU) with
    precisions prec (M, dU, dU) (module docstring)."""
    pred = np.asarray(pred, dtype=np.float64).reshape(-1, np.shape(mu)[-1])
    mu = np.asarray(mu, dtype=np.float64).reshape(pred.shape)
    prec = np.asarray(prec, dtype=np.float64).reshape(pred.shape + pred.shape[-1:])
    d = mu - pred
    sse = (d ** 2).sum(axis=0)
    sst = ((mu - mu.mean(axis=0)) ** 2).sum(axis=0)
    varies = sst > 1e-12 * max(float(sst.max()), 1e-300)
    r2 = float(np.mean(1.0 - sse[varies] / sst[varies])) if varies.any() else float("nan")
    error = float(np.einsum("mi,mij,mj->m", d, prec, d).mean())
    rms = float(np.sqrt(np.mean(d ** 2)))
    return {"r2": r2, "error": error, "rms": rms}


def condition_spread(O: np.ndarray, parts: int = 4) -> np.ndarray:
    """(parts,) spread across conditions of rollouts O (M, T, dO), one per condition, in each
    equal part of the horizon (module docstring); zeros for a single condition."""
    O = np.asarray(O, dtype=np.float64)
    sd = np.sqrt(np.mean(O.std(axis=0) ** 2, axis=-1))  # (T,)
    return np.array([c.mean() for c in np.array_split(sd, int(parts))])


def fit_quality_by_phase(pred: np.ndarray, mu: np.ndarray, prec: np.ndarray, parts: int = 4) -> list[dict]:
    """``fit_quality`` in each of ``parts`` equal parts of the horizon: pred, mu (M, T, dU) (M
    rollouts), prec (M, T, dU, dU) -> one {"r2", "error", "rms"} per part (the quarters of T for
    parts = 4: where in the rollout the fit fails)."""
    pred, mu = np.asarray(pred, dtype=np.float64), np.asarray(mu, dtype=np.float64)
    prec = np.broadcast_to(prec, mu.shape + mu.shape[-1:])
    dU = mu.shape[-1]
    out = []
    for idx in np.array_split(np.arange(mu.shape[1]), int(parts)):
        out.append(fit_quality(pred[:, idx].reshape(-1, dU), mu[:, idx].reshape(-1, dU),
                               prec[:, idx].reshape(-1, dU, dU)))
    return out
