"""Dynamics fitting with a GMM prior (paper Section 3.2); numpy/scipy only.

``fit(X, U, prior, window=0)`` -> LinearGaussianDynamics; ``GMM`` (EM); ``NoPrior``, ``GMMPrior``
(background distribution, also usable for the policy linearization of Appendix A through
``update_points`` and ``conditional_gaussian_fit``).  Our extensions beyond the paper: the
regression ``window`` (pool steps t-w..t+w into the fit of step t) and ``WindowPrior``
(a per-time-step background distribution from the recent trajectories).
"""
from gpsexp.dynamics.gmm import GMM
from gpsexp.dynamics.prior import GMMPrior, NoPrior, WindowPrior, dynamics_points
from gpsexp.dynamics.regression import (
    NIW,
    condition_gaussian,
    conditional_gaussian_fit,
    check_window,
    empirical_moments,
    fit,
    initial_state_fit,
    niw_covariance,
    window_bounds,
    windowed_moments,
)

__all__ = [
    "GMM",
    "GMMPrior",
    "NIW",
    "NoPrior",
    "WindowPrior",
    "check_window",
    "condition_gaussian",
    "conditional_gaussian_fit",
    "dynamics_points",
    "empirical_moments",
    "fit",
    "initial_state_fit",
    "niw_covariance",
    "window_bounds",
    "windowed_moments",
]
