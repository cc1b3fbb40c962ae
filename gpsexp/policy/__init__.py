"""Neural network policies for guided policy search (paper Section 4, Section 5, Appendix A).

``GaussianMLP`` / ``NumpyPolicy`` (mlp.py): the policy class; ``policy_objective`` /
``train_policy`` (train.py): the Appendix A weighted KL objective with the entropy penalty of
Section 4, minimised by LBFGS; ``linearize_policy`` / ``PolicyPrior`` (linearize.py): the
per-step linear-Gaussian fit of the policy in the state x, optionally with a GMM prior.
"""
from gpsexp.policy.linearize import PolicyPrior, linearize_policy, policy_points
from gpsexp.policy.mlp import ACTIVATIONS, GaussianMLP, NumpyPolicy
from gpsexp.policy.train import PolicyTargets, optimal_variance, policy_objective, train_policy

__all__ = [
    "ACTIVATIONS",
    "GaussianMLP",
    "NumpyPolicy",
    "PolicyPrior",
    "PolicyTargets",
    "linearize_policy",
    "optimal_variance",
    "policy_objective",
    "policy_points",
    "train_policy",
]
