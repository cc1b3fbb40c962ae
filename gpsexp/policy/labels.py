"""The S-step's labels at states a controller did not visit at their own time step (DAgger).

``phase_steps(O, O_nominal)``: for each observed state the step of the controller's noise-free
rollout nearest to it (each observation dimension scaled by its spread along that rollout): the
"phase" of a periodic motion, where the clock of a drifting gait is the wrong index.
``phase_targets(ctrl, X, O, O_nominal)``: the controller's law K_tau x + k_tau and precision
C_tau^-1 at those steps tau. ``controller_targets`` (``policy.diagnostics``) labels by the clock.
"""
from __future__ import annotations

import numpy as np

__all__ = ["phase_steps", "phase_targets"]


def phase_steps(O: np.ndarray, O_nominal: np.ndarray) -> np.ndarray:
    """(n,) int: argmin_t sum_j ((O_ij - O_nominal_tj) / s_j)^2 for observations O (n, dO) and a
    nominal rollout O_nominal (T, dO); s_j the std of O_nominal's dimension j over time (a floor
    of 1e-6 times the largest keeps constant dimensions harmless)."""
    O, On = np.asarray(O, dtype=np.float64), np.asarray(O_nominal, dtype=np.float64)
    s = On.std(axis=0)
    s = np.maximum(s, 1e-6 * max(float(s.max()), 1e-12))
    A, B = O / s, On / s
    d2 = (A ** 2).sum(1)[:, None] - 2.0 * A @ B.T + (B ** 2).sum(1)[None, :]
    return np.argmin(d2, axis=1)


def phase_targets(ctrl, X: np.ndarray, O: np.ndarray, O_nominal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """mu (n, dU) = K_tau x + k_tau and prec (n, dU, dU) = C_tau^-1 of ``ctrl`` at states X (n, dX)
    with observations O (n, dO), tau = ``phase_steps(O, O_nominal)``."""
    tau = phase_steps(O, O_nominal)
    X = np.asarray(X, dtype=np.float64)
    mu = np.einsum("nux,nx->nu", ctrl.K[tau], X) + ctrl.k[tau]
    return mu, ctrl.prec[tau]
