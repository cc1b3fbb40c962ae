"""Per-time-step linear-Gaussian approximation of the policy around the samples (Appendix A).

The trajectory update needs pi_theta(u_t | x_t) ~= N(K_pi_t x_t + k_pi_t, cov_pi_t) in the
*state* x_t (design.md section 9), although the network sees the observation o_t = observe(x_t).
As the paper says, this linearization "is fitted to the samples in the same fashion as the
dynamics": at every step t a Gaussian over the points [x_t, pi(x_t)] of the N samples
(pi(x_t) the network mean at the observation of x_t) is fitted, optionally with a normal-inverse-
Wishart prior from a GMM over the points of all steps and recent iterations, and conditioned
on x_t (``gpsexp.dynamics.conditional_gaussian_fit``).  The network's own state-independent
noise Sigma_pi is added to the conditional covariance (gps_reference 5.2):
cov_pi_t = Cov(pi(x) | x)_fit + Sigma_pi.

Regularization: ``regularization`` r is added to the diagonal of the x-block of each step's
covariance, so K_pi_t = S_ux (S_xx + r I)^-1, a ridge regression of pi(x_t) on x_t.  With
N <= dX samples and no prior, S_xx is singular; then, for r much smaller than the sample
spread, K_pi_t is the least-squares slope along the directions the samples span and ~0 across
the others (the linearization is then a statement only about the explored directions, and it
is constant in the unexplored ones); k_pi_t makes the fit exact at the sample mean.

``PolicyPrior`` keeps the states (and observations) of the newest trajectories, re-evaluates
the *current* policy at all of them before every refit of its GMM (as the reference does,
gps_reference 5.2), and can be passed as ``prior``.
"""
from __future__ import annotations

import numpy as np

from gpsexp.dynamics import GMMPrior, conditional_gaussian_fit
from gpsexp.lingauss import LinearGaussianController, as_finite_array

__all__ = ["linearize_policy", "policy_points", "PolicyPrior"]


def policy_points(X, pol_mu) -> np.ndarray:
    """[x_t, pi(x_t)]: X (N, T, dX), pol_mu (N, T, dU) -> (N, T, dX+dU)."""
    return np.concatenate([X, pol_mu], axis=2)


def _check_samples(X, pol_mu) -> tuple[np.ndarray, np.ndarray]:
    X = as_finite_array("X", X, 3)
    pol_mu = as_finite_array("pol_mu", pol_mu, 3)
    if pol_mu.shape[:2] != X.shape[:2]:
        raise ValueError(
            f"pol_mu: expected leading shape (N, T) = {X.shape[:2]} to match X, got {pol_mu.shape}"
        )
    if min(X.shape) < 1 or pol_mu.shape[2] < 1:
        raise ValueError(f"X, pol_mu: need N, T, dX, dU >= 1, got {X.shape}, {pol_mu.shape}")
    return X, pol_mu


def linearize_policy(X, pol_mu, pol_cov, prior=None, regularization=1e-6) -> LinearGaussianController:
    """Linear-Gaussian fit of the policy in the state (module docstring).

    X (N, T, dX) sampled states, pol_mu (N, T, dU) the policy mean at their observations,
    pol_cov (dU, dU) the policy's own covariance (state-independent), ``prior`` None, a
    ``GMMPrior`` over the points [x_t, pi(x_t)] (D = dX + dU; e.g. ``PolicyPrior.gmm``), a
    ``PolicyPrior`` or anything ``conditional_gaussian_fit`` accepts; ``regularization``
    (scalar or (T,), >= 0) on the x-block.  Without a prior N >= 2.
    Returns LinearGaussianController(K_pi (T, dU, dX), k_pi (T, dU), cov_pi (T, dU, dU)).
    """
    X, pol_mu = _check_samples(X, pol_mu)
    dU = pol_mu.shape[2]
    pol_cov = as_finite_array("pol_cov", pol_cov, 2)
    if pol_cov.shape != (dU, dU):
        raise ValueError(f"pol_cov: expected shape {(dU, dU)}, got {pol_cov.shape}")
    if isinstance(prior, PolicyPrior):
        prior = prior.gmm
    K, k, cov = conditional_gaussian_fit(
        X.transpose(1, 0, 2), pol_mu.transpose(1, 0, 2), prior, regularization=regularization
    )
    return LinearGaussianController(K, k, cov + pol_cov)


def _policy_mean(policy, obs: np.ndarray) -> np.ndarray:
    """The mean of ``policy`` (NumpyPolicy, GaussianMLP, or callable obs -> mean) at obs (..., dO)."""
    if hasattr(policy, "numpy_policy"):
        policy = policy.numpy_policy()
    if hasattr(policy, "mean"):
        return np.asarray(policy.mean(obs), dtype=np.float64)
    if callable(policy):
        return np.asarray(policy(obs), dtype=np.float64)
    raise ValueError(
        f"policy: expected a GaussianMLP, a NumpyPolicy or a callable obs -> mean, got {type(policy).__name__}"
    )


class PolicyPrior:
    """GMM prior for the policy linearization (Appendix A; gps_reference 5.2).

    Keeps the states X (n, T, dX) and observations O (n, T, dO) of the newest ``max_trajectories``
    trajectories; ``update(X, obs, policy)`` adds trajectories, ``refresh(policy)`` does not;
    both recompute the points [x_t, pi(x_t)] of every buffered trajectory with the given
    (current) policy and refit the GMM on them (``GMMPrior.set_points``).  ``obs=None`` means the
    policy sees the state (O = X).  Keyword arguments configure the ``GMMPrior`` (max_clusters,
    min_samples_per_cluster, max_trajectories, strength, rng, ...); or pass ``gmm`` (its
    ``max_trajectories`` is used).  ``mode="replace"`` in ``update`` keeps only the new trajectories
    (the reference's BADMM/MDGPS examples), "add" (default) appends.
    Usable as the ``prior`` of ``linearize_policy`` (``eval``/``eval_batch`` delegate to the GMM).
    """

    def __init__(self, gmm: GMMPrior | None = None, **gmm_kwargs):
        if gmm is not None and gmm_kwargs:
            raise ValueError(f"PolicyPrior: pass either gmm or GMMPrior keyword arguments, got both ({sorted(gmm_kwargs)})")
        self.gmm = gmm if gmm is not None else GMMPrior(**gmm_kwargs)
        self.X: np.ndarray | None = None
        self.obs: np.ndarray | None = None

    @property
    def max_trajectories(self) -> int:
        return self.gmm.max_trajectories

    @property
    def n_trajectories(self) -> int:
        return 0 if self.X is None else self.X.shape[0]

    def update(self, X, obs, policy, mode: str = "add") -> "PolicyPrior":
        """Add trajectories X (n, T, dX) with observations obs (n, T, dO) (or None: obs = X), keep
        the newest max_trajectories, recompute all points with ``policy`` and refit."""
        if mode not in ("add", "replace"):
            raise ValueError(f"mode: must be 'add' or 'replace', got {mode!r}")
        X = as_finite_array("X", X, 3)
        O = X if obs is None else as_finite_array("obs", obs, 3)
        if O.shape[:2] != X.shape[:2] or min(X.shape) < 1 or O.shape[2] < 1:
            raise ValueError(f"X, obs: expected shapes (n, T, dX), (n, T, dO), got {X.shape}, {O.shape}")
        if mode == "add" and self.X is not None:
            if X.shape[1:] != self.X.shape[1:] or O.shape[1:] != self.obs.shape[1:]:
                raise ValueError(
                    f"X, obs: per-trajectory shapes {X.shape[1:]}, {O.shape[1:]} differ from the "
                    f"buffer's {self.X.shape[1:]}, {self.obs.shape[1:]}"
                )
            X = np.concatenate([self.X, X])
            O = np.concatenate([self.obs, O])
        self.X = X[-self.max_trajectories:].copy()
        self.obs = O[-self.max_trajectories:].copy()
        return self.refresh(policy)

    def refresh(self, policy) -> "PolicyPrior":
        """Recompute the points of all buffered trajectories with ``policy`` and refit the GMM."""
        if self.X is None:
            raise ValueError("PolicyPrior.refresh: the buffer is empty (call update first)")
        U = _policy_mean(policy, self.obs)
        if U.shape[:2] != self.X.shape[:2] or U.ndim != 3:
            raise ValueError(f"policy: mean has shape {U.shape}, expected {self.X.shape[:2] + ('dU',)}")
        self.gmm.set_points(policy_points(self.X, U))
        return self

    def eval(self, points):
        return self.gmm.eval(points)

    def eval_batch(self, points):
        return self.gmm.eval_batch(points)

    def fit(self, X, pol_mu, pol_cov, regularization=1e-6) -> LinearGaussianController:
        """``linearize_policy`` with this prior."""
        return linearize_policy(X, pol_mu, pol_cov, prior=self.gmm, regularization=regularization)

    def state_dict(self) -> dict:
        d = {"gmm": self.gmm.state_dict()}
        if self.X is not None:
            d["X"] = self.X.copy()
            d["obs"] = self.obs.copy()
        return d

    def load_state_dict(self, d: dict) -> "PolicyPrior":
        self.gmm.load_state_dict(d["gmm"])
        self.X = np.array(d["X"], dtype=np.float64) if "X" in d else None
        self.obs = np.array(d["obs"], dtype=np.float64) if "obs" in d else None
        return self
