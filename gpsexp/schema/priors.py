"""The ``prior=`` group: how each condition's dynamics are fitted (Section 3.2).

Each option builds, per condition, an object with ``update(X, U)`` and ``fit_dynamics(X, U,
regularization)`` (``gpsexp.dynamics``): ``none`` plain per-step regression, ``gmm`` the paper's
GMM background prior, ``window`` our per-step prior from the recent trajectories at nearby steps.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

from gpsexp import checks as c
from gpsexp.schema.fields import opt

__all__ = ["PriorConfig", "NoPriorConfig", "GMMPriorConfig", "WindowPriorConfig"]


@dataclass
class PriorConfig:
    """What every prior option has: its builder and its name (the MLflow tag ``prior``)."""

    _target_: str = "gpsexp.dynamics.NoPrior"
    name: str = opt("none", "the option's name (MLflow tag prior)")


@dataclass
class NoPriorConfig(PriorConfig):
    """No prior: plain per-time-step linear regression (the paper's "no prior")."""

    window: int = opt(0, "pool the samples of steps t-w..t+w into the fit of step t (ours; 0: the paper's "
                         "per-step fit)", c.nonnegative_int)


@dataclass
class GMMPriorConfig(PriorConfig):
    """The GMM background dynamics prior (Section 3.2), refit each iteration on recent samples."""

    _target_: str = "gpsexp.dynamics.GMMPrior"
    name: str = opt("gmm", "the option's name (MLflow tag prior)")
    max_clusters: int = opt(20, "most GMM clusters", c.integer_at_least(2))
    min_samples_per_cluster: int = opt(40, "K = clip(points / min_samples_per_cluster, 2, max_clusters)",
                                       c.positive_int)
    max_trajectories: int = opt(20, "trajectories kept for the GMM (current and previous iterations)",
                                c.positive_int)
    strength: float = opt(1.0, "pseudo-count of the prior", c.positive)
    shrinkage: Optional[float] = opt(None, "pseudo-points pulling each cluster covariance to the data's "
                                           "(null: the point dimension; 0: none, the paper)",
                                     c.optional(c.nonnegative))
    tol: float = opt("${oc.select:task.prior_defaults.gmm.tol,1e-4}",
                     "EM stops when the per-point objective changes by <= tol * max(1, |F|) (a task may "
                     "set its own: task.prior_defaults.gmm.tol)", c.nonnegative)
    stride: int = opt("${oc.select:task.prior_defaults.gmm.stride,1}",
                      "EM on every stride-th step of each trajectory, weighted stride (1: all, the paper; "
                      "a task may set its own: task.prior_defaults.gmm.stride)", c.positive_int)
    e_step: str = opt("float64", "precision of the E-step's product of the points with the clusters' inverse "
                                 "factors where D is too large for the quadratic features (the octopus): float64, "
                                 "or float32 (responsibilities to about 1e-5; the octopus's prior 10-15% faster)",
                      c.one_of("float32", "float64"))


@dataclass
class WindowPriorConfig(PriorConfig):
    """A per-time-step NIW prior from the recent trajectories at steps t-window..t+window (ours)."""

    _target_: str = "gpsexp.dynamics.WindowPrior"
    name: str = opt("window", "the option's name (MLflow tag prior)")
    max_trajectories: int = opt(20, "trajectories kept (current and previous iterations)", c.positive_int)
    window: int = opt(3, "steps on each side pooled into step t's prior", c.nonnegative_int)
    strength: float = opt(1.0, "pseudo-count of the prior", c.positive)
