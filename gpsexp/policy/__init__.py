"""Neural network policies for guided policy search (paper Section 4, Section 5, Appendix A).

``GaussianMLP`` / ``NumpyPolicy`` (mlp.py): the policy class; ``policy_objective`` /
``train_policy`` (train.py): the Appendix A weighted KL objective with the entropy penalty of
Section 4, minimised by LBFGS; ``linearize_policy`` / ``PolicyPrior`` (linearize.py): the
per-step linear-Gaussian fit of the policy in the state x, optionally with a GMM prior.
"""
import importlib

_WHERE = {"PolicyPrior": "linearize", "linearize_policy": "linearize", "policy_points": "linearize",
          "ACTIVATIONS": "options", "make_network": "options", "train_kwargs": "options", "GaussianMLP": "mlp", "NumpyPolicy": "mlp", "PolicyTargets": "train",
          "optimal_variance": "train", "policy_objective": "train", "train_policy": "train"}


def __getattr__(name: str):
    """The names below, imported on first use: ``gpsexp.policy.options`` (the config checks) loads
    without torch."""
    if name in _WHERE:
        return getattr(importlib.import_module(f"gpsexp.policy.{_WHERE[name]}"), name)
    raise AttributeError(f"module 'gpsexp.policy' has no attribute {name!r}")


__all__ = [
    "ACTIVATIONS",
    "GaussianMLP",
    "NumpyPolicy",
    "PolicyPrior",
    "PolicyTargets",
    "linearize_policy",
    "make_network",
    "optimal_variance",
    "policy_objective",
    "policy_points",
    "train_kwargs",
    "train_policy",
]
