"""Dynamics fitting with a GMM prior (paper Section 3.2); numpy/scipy only.

``fit(X, U, prior)`` -> LinearGaussianDynamics; ``GMM`` (EM); ``GMMPrior`` (background
distribution, also usable for the policy linearization of Appendix A through
``update_points`` and ``conditional_gaussian_fit``).
"""
from gpsexp.dynamics.gmm import GMM
from gpsexp.dynamics.prior import GMMPrior, dynamics_points
from gpsexp.dynamics.regression import (
    NIW,
    condition_gaussian,
    conditional_gaussian_fit,
    empirical_moments,
    fit,
    initial_state_fit,
    niw_covariance,
)

__all__ = [
    "GMM",
    "GMMPrior",
    "NIW",
    "condition_gaussian",
    "conditional_gaussian_fit",
    "dynamics_points",
    "empirical_moments",
    "fit",
    "initial_state_fit",
    "niw_covariance",
]
