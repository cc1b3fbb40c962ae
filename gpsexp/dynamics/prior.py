"""GMM priors (paper Sec. 3.2 for the dynamics, Appendix A for the policy linearization).

Also ``WindowPrior`` (our extension, not in the paper): a per-time-step background
distribution from the buffered trajectories.

``GMMPrior`` keeps a bounded buffer of trajectories, each a set of points (Tp, D) split into
an input block and an output block (dynamics: [x_t, u_t | x_{t+1}], Tp = T-1; policy:
[x_t | pi(x_t)], Tp = T), refits a GMM over all buffered points, and turns the GMM into a
normal-inverse-Wishart prior for the per-step fit (``regression.conditional_gaussian_fit``).

Strength convention: ``eval`` returns mu0, Phi = strength * Sigma_mix, m = n0 = strength,
so the prior counts as ``strength`` extra samples at every step (the reference uses
m = strength, n0 = strength (N_gmm - 2 - D) / N_gmm, Phi = strength * Sigma_mix; with
strength 1 both make the prior worth about one sample).

Initial state (``initial_state``, from the buffered x_0 of ``update(X, U)``): mu0 = mean,
Phi0 = n0 diag(max(var, var_floor)), m0 = n0 = dX * strength (as the reference).
"""
from __future__ import annotations

import numpy as np

from gpsexp.dynamics.gmm import GMM
from gpsexp.dynamics.regression import NIW, check_window, fit, windowed_moments
from gpsexp.lingauss import as_finite_array
from gpsexp.schema.priors import GMMPriorConfig as _GMM, NoPriorConfig as _NONE, WindowPriorConfig as _WINDOW

__all__ = ["NoPrior", "TrajectoryBuffer", "GMMPrior", "WindowPrior", "check_shrinkage", "dynamics_points"]


def check_shrinkage(shrinkage) -> float | None:
    """The GMM covariance ``shrinkage`` as None (= D pseudo-points) or a float >= 0, else
    ValueError."""
    if shrinkage is None:
        return None
    ok = isinstance(shrinkage, (int, float, np.integer, np.floating)) and not isinstance(
        shrinkage, (bool, np.bool_))
    if not ok or not np.isfinite(shrinkage) or shrinkage < 0:
        raise ValueError(
            f"shrinkage: must be null (= D, the point dimension) or a finite number >= 0 "
            f"(0 = none, as in the paper), got {shrinkage!r}"
        )
    return float(shrinkage)


def dynamics_points(X: np.ndarray, U: np.ndarray) -> np.ndarray:
    """[x_t, u_t, x_{t+1}] for t = 0..T-2: X (N, T, dX), U (N, T, dU) -> (N, T-1, 2dX+dU)."""
    return np.concatenate([X[:, :-1], U[:, :-1], X[:, 1:]], axis=2)


def _check_rollouts(X, U) -> tuple[np.ndarray, np.ndarray]:
    X = np.asarray(X, dtype=np.float64)
    U = np.asarray(U, dtype=np.float64)
    if X.ndim != 3 or U.ndim != 3 or X.shape[:2] != U.shape[:2] or X.shape[1] < 2 or min(X.shape + U.shape) < 1:
        raise ValueError(
            f"X, U: expected shapes (N, T, dX), (N, T, dU) with N >= 1, T >= 2, got {X.shape}, {U.shape}"
        )
    return as_finite_array("X", X), as_finite_array("U", U)


class NoPrior:
    """``prior=none``: plain per-step regression, pooled over steps t-window..t+window when
    ``window`` > 0 (our extension; 0 is the paper's per-step fit). The same face as the priors:
    ``update`` (nothing to keep), ``fit_dynamics``, ``state_dict`` / ``load_state_dict``."""

    def __init__(self, name: str = _NONE.name, window: int = _NONE.window, rng=None):
        self.name = name
        self.window = check_window(window)

    def update(self, X, U) -> "NoPrior":
        return self

    def fit_dynamics(self, X, U, regularization: float):
        """Time-varying linear-Gaussian dynamics of rollouts X (N, T, dX), U (N, T, dU)."""
        return fit(X, U, prior=None, regularization=regularization, window=self.window)

    def state_dict(self) -> dict:
        return {}

    def load_state_dict(self, d: dict) -> "NoPrior":
        return self


class TrajectoryBuffer:
    """The bounded buffer both priors keep: the point sets (n_traj, Tp, D) of the newest
    ``max_trajectories`` trajectories and their initial states; subclasses implement ``refit()``
    (called after every change of the buffer) and the NIW evaluation."""

    def __init__(self, max_trajectories: int, strength: float, initial_state_var: float):
        if isinstance(max_trajectories, bool) or int(max_trajectories) != max_trajectories or max_trajectories < 1:
            raise ValueError(f"max_trajectories: must be an integer >= 1, got {max_trajectories!r}")
        if not (np.isfinite(strength) and strength > 0):
            raise ValueError(f"strength: must be finite and > 0, got {strength!r}")
        if not (np.isfinite(initial_state_var) and initial_state_var >= 0):
            raise ValueError(f"initial_state_var: must be finite and >= 0, got {initial_state_var!r}")
        self.max_trajectories = int(max_trajectories)
        self.strength = float(strength)
        self.initial_state_var = float(initial_state_var)
        self.points: np.ndarray | None = None  # (n_traj, Tp, D)
        self.x0: np.ndarray | None = None  # (n_x0, dX)

    @property
    def n_trajectories(self) -> int:
        return 0 if self.points is None else self.points.shape[0]

    def refit(self):  # pragma: no cover - abstract
        raise NotImplementedError

    def _check_traj_points(self, points) -> np.ndarray:
        P = np.asarray(points, dtype=np.float64)
        if P.ndim != 3 or min(P.shape) < 1:
            raise ValueError(f"points: expected shape (n_traj, Tp, D) with all >= 1, got {P.shape}")
        as_finite_array("points", P)
        if self.points is not None and P.shape[1:] != self.points.shape[1:]:
            raise ValueError(
                f"points: per-trajectory shape {P.shape[1:]} differs from the buffer's "
                f"{self.points.shape[1:]}"
            )
        return P

    def update_points(self, points):
        """Append trajectories' point sets (n, Tp, D), keep the newest max_trajectories, refit."""
        P = self._check_traj_points(points)
        buf = P if self.points is None else np.concatenate([self.points, P])
        self.points = buf[-self.max_trajectories:].copy()
        return self.refit()

    def set_points(self, points):
        """Replace the buffer by points (n, Tp, D) (newest max_trajectories kept) and refit."""
        self.points = None
        return self.update_points(points)

    def update(self, X, U):
        """Dynamics prior: add rollouts X (N, T, dX), U (N, T, dU) and refit (Sec. 3.2)."""
        X, U = _check_rollouts(X, U)
        if self.x0 is not None and self.x0.shape[1] != X.shape[2]:
            raise ValueError(f"X: state dimension {X.shape[2]} differs from the buffer's {self.x0.shape[1]}")
        self.update_points(dynamics_points(X, U))
        x0 = X[:, 0] if self.x0 is None else np.concatenate([self.x0, X[:, 0]])
        self.x0 = x0[-self.max_trajectories:].copy()
        return self

    def fit_dynamics(self, X, U, regularization: float):
        """Time-varying linear-Gaussian dynamics of rollouts X (N, T, dX), U (N, T, dU) with this
        prior (``dynamics.fit``; call ``update`` with them first)."""
        return fit(X, U, prior=self, regularization=regularization)

    def initial_state(self) -> NIW | None:
        """NIW over x_0 from the buffered initial states, or None without any."""
        if self.x0 is None:
            return None
        dX = self.x0.shape[1]
        n0 = dX * self.strength
        var = np.maximum(self.x0.var(axis=0), self.initial_state_var)
        return NIW(self.x0.mean(axis=0), n0 * np.diag(var), n0, n0)

    def _buffer_state(self) -> dict:
        d = {"max_trajectories": self.max_trajectories, "strength": self.strength,
             "initial_state_var": self.initial_state_var}
        if self.points is not None:
            d["points"] = self.points.copy()
        if self.x0 is not None:
            d["x0"] = self.x0.copy()
        return d

    def _load_buffer(self, d: dict) -> None:
        self.max_trajectories = int(d.get("max_trajectories", d.get("max_samples")))  # (the key's earlier name)
        self.strength = float(d["strength"])
        self.initial_state_var = float(d["initial_state_var"])
        self.points = np.array(d["points"], dtype=np.float64) if "points" in d else None
        self.x0 = np.array(d["x0"], dtype=np.float64) if "x0" in d else None


class GMMPrior(TrajectoryBuffer):
    """Background distribution over trajectory point sets, used as an NIW prior.

    max_clusters, min_samples_per_cluster: K = clip(floor(P / min_samples_per_cluster), 2,
    max_clusters) for P buffered points.  max_trajectories: trajectories kept (the newest).
    strength: pseudo-count of the prior.  rng: np.random.Generator or seed for the GMM.
    Remaining keyword arguments configure the GMM (regularization, max_iterations, tol, init).
    shrinkage: pseudo-points pulling each cluster covariance towards the data covariance
    (Sigma_k = (scatter_k + nu S_data + c I) / (W_k + nu), GMM docstring): None = D, the
    point dimension (our earlier default); 0 = none (the paper and the reference); or a
    number >= 0.  ``check_shrinkage`` validates it.
    tol: relative EM tolerance on the per-point objective (GMM docstring); the config's default
    is the task's ``prior_defaults.gmm.tol`` if it sets one (the octopus: 1e-3), else 1e-4.
    stride: EM is run on every stride-th point of each buffered trajectory (steps 0, stride,
    2 stride, ...), each weighted by stride, so the fit's total weight, K, the regularization and
    the shrinkage's relative strength are those of the full buffer; 1 (default) = all points,
    as the paper.  Consecutive steps of a rollout at 100 Hz are nearly the same point, so the
    thinned fit is close to the full one at 1/stride of the EM cost (benchmarks/bench_tasks.py
    measures the one-step prediction error both ways).
    """

    def __init__(
        self,
        max_clusters: int = _GMM.max_clusters,
        min_samples_per_cluster: int = _GMM.min_samples_per_cluster,
        max_trajectories: int = _GMM.max_trajectories,
        strength: float = _GMM.strength,
        rng=None,
        warm_start: bool = True,
        initial_state_var: float = 1e-6,
        regularization: float = 1e-6,
        max_iterations: int = 100,
        tol: float = 1.0e-4,
        shrinkage: float | None = _GMM.shrinkage,
        init: str = "kmeans++",
        stride: int = 1,
        e_step: str = _GMM.e_step,
        name: str = _GMM.name,
    ):
        for key, v, lo in (
            ("max_clusters", max_clusters, 2),
            ("min_samples_per_cluster", min_samples_per_cluster, 1),
            ("stride", stride, 1),
        ):
            if isinstance(v, bool) or not isinstance(v, (int, np.integer, float)):
                raise ValueError(f"{key}: must be an integer >= {lo}, got {v!r}")
            if int(v) != v or v < lo:
                raise ValueError(f"{key}: must be an integer >= {lo}, got {v}")
        super().__init__(max_trajectories, strength, initial_state_var)
        self.name = name
        self.max_clusters = int(max_clusters)
        self.min_samples_per_cluster = int(min_samples_per_cluster)
        self.warm_start = bool(warm_start)
        self.stride = int(stride)
        self.shrinkage = check_shrinkage(shrinkage)
        self.gmm = GMM(
            rng,
            regularization=regularization,
            max_iterations=max_iterations,
            tol=tol,
            shrinkage=0.0 if self.shrinkage is None else self.shrinkage,
            init=init,
            e_step=e_step,
        )

    @property
    def K(self) -> int:
        return self.gmm.K

    def choose_K(self, n_points: int) -> int:
        return int(np.clip(n_points // self.min_samples_per_cluster, 2, self.max_clusters))

    def refit(self) -> "GMMPrior":
        """Refit the GMM (warm-started if enabled) on all buffered points."""
        if self.points is None:
            raise ValueError("GMMPrior.refit: the buffer is empty")
        n, Tp, D = self.points.shape
        K = self.choose_K(n * Tp)
        if self.shrinkage is None:  # default: D pseudo-points towards the data covariance
            self.gmm.shrinkage = float(D)
        data = self.points[:, :: self.stride].reshape(-1, D)
        thinned = self.stride > 1
        self.gmm.fit(data, min(K, len(data)) if thinned else K, warm_start=self.warm_start,
                     weights=np.full(len(data), float(self.stride)) if thinned else None)
        return self

    # ------------------------------------------------------------------ priors
    def _require(self) -> None:
        if self.gmm.mu is None:
            raise ValueError("GMMPrior: no data yet (call update / update_points first)")

    def eval(self, points) -> NIW:
        """NIW prior for the points (N, D) of one time step."""
        self._require()
        return self.gmm.inference(points, self.strength)

    def eval_batch(self, points) -> NIW:
        """NIW priors for points (B, N, D) of B time steps at once (batched NIW)."""
        self._require()
        return self.gmm.inference_batch(points, self.strength)

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict:
        return {
            **self._buffer_state(),
            "max_clusters": self.max_clusters,
            "min_samples_per_cluster": self.min_samples_per_cluster,
            "warm_start": self.warm_start,
            "stride": self.stride,
            "shrinkage": np.nan if self.shrinkage is None else self.shrinkage,
            "gmm": self.gmm.state_dict(),
        }

    def load_state_dict(self, d: dict) -> "GMMPrior":
        self._load_buffer(d)
        self.max_clusters = int(d["max_clusters"])
        self.min_samples_per_cluster = int(d["min_samples_per_cluster"])
        self.warm_start = bool(d["warm_start"])
        self.stride = int(d.get("stride", 1))
        sh = float(d["shrinkage"])
        self.shrinkage = None if np.isnan(sh) else sh
        self.gmm.load_state_dict(d["gmm"])
        return self


class WindowPrior(TrajectoryBuffer):
    """Per-time-step background distribution from recent trajectories (OUR EXTENSION).

    Not in the paper, which uses a GMM over all time steps (``GMMPrior``, Section 3.2).  The
    prior of step t is the Gaussian of the buffered points y = [x_t', u_t', x_t'+1] of the last
    ``max_trajectories`` trajectories (current and previous iterations) at the steps
    t' = max(0, t-w)..min(Tp-1, t+w), as an NIW with mu0 = their mean,
    Phi = strength (S + min_var I) (S their biased covariance; the ridge keeps Phi positive
    definite with few points), m = n0 = strength (worth ``strength`` samples, as GMMPrior).

    Why: the GMM's state-space clusters pool points of many time steps; where the dynamics
    vary along the trajectory more than across the state space (the swimmer's gait phases) the
    slopes they give are biased for the per-step linearization, and with 5 samples the prior
    dominates.  Evidence (swimmer, T=400, dX=10, dU=2, samples=5): prior=gmm plateaus at
    ~1.5 m distance travelled (paper: >= 2 m); this prior (20 trajectories, w=3, strength 1)
    reached 2.0-2.8 m on 3/3 seeds within 100-200 samples (scripts/swim_oracle_prior.py).
    It assumes that the trajectories are time-aligned (same task, same T), which holds for the
    rollouts of one condition's controller.

    Interface as GMMPrior where ``algo=lqr`` uses it: ``update(X, U)``, ``eval_batch(points
    (Tp, N, D))`` (all steps in order) -> NIW batched (Tp,), ``eval(points, t)``,
    ``initial_state()``, ``state_dict()`` / ``load_state_dict()``.  ``update_points`` and
    ``set_points`` take point sets (n, Tp, D) directly (any input/output split).
    """

    def __init__(
        self,
        max_trajectories: int = _WINDOW.max_trajectories,
        window: int = _WINDOW.window,
        strength: float = _WINDOW.strength,
        min_var: float = 1e-6,
        initial_state_var: float = 1e-6,
        name: str = _WINDOW.name,
        rng=None,
    ):
        if not (np.isfinite(min_var) and min_var >= 0):
            raise ValueError(f"min_var: must be finite and >= 0, got {min_var!r}")
        super().__init__(max_trajectories, strength, initial_state_var)
        self.name = name
        self.window = check_window(window)
        self.min_var = float(min_var)
        self._mu: np.ndarray | None = None  # (Tp, D)
        self._S: np.ndarray | None = None  # (Tp, D, D), ridge included

    # ------------------------------------------------------------------ buffer
    def refit(self) -> "WindowPrior":
        """Windowed per-step moments of the buffer (O(Tp D^2), ``windowed_moments``)."""
        mu, S, _ = windowed_moments(self.points.transpose(1, 0, 2), self.window)
        S += self.min_var * np.eye(S.shape[-1])
        self._mu, self._S = mu, S
        return self

    # ------------------------------------------------------------------ priors
    def _require(self) -> None:
        if self.points is None:
            raise ValueError("WindowPrior: no data yet (call update / update_points first)")

    def eval_batch(self, points) -> NIW:
        """NIW priors for the points (Tp, N, D) of all Tp steps, in order (batched (Tp,))."""
        self._require()
        P = np.asarray(points)
        Tp, D = self._mu.shape
        if P.ndim != 3 or P.shape[0] != Tp or P.shape[2] != D:
            raise ValueError(
                f"WindowPrior.eval_batch: expected points of shape ({Tp}, N, {D}) (all time steps "
                f"in order), got {P.shape}"
            )
        s = self.strength
        return NIW(self._mu, s * self._S, np.full(Tp, s), np.full(Tp, s))

    def eval(self, points, t: int | None = None) -> NIW:
        """NIW prior of time step t (the points (N, D) only fix the dimension)."""
        self._require()
        Tp, D = self._mu.shape
        if t is None:
            raise ValueError(
                "WindowPrior.eval: the prior depends on the time step; pass t (0..Tp-1) or use "
                "eval_batch with the points of all steps"
            )
        if isinstance(t, bool) or int(t) != t or not 0 <= t < Tp:
            raise ValueError(f"WindowPrior.eval: t must be an integer in 0..{Tp - 1}, got {t!r}")
        P = np.asarray(points)
        if P.ndim != 2 or P.shape[1] != D:
            raise ValueError(f"WindowPrior.eval: expected points of shape (N, {D}), got {P.shape}")
        t = int(t)
        return NIW(self._mu[t], self.strength * self._S[t], self.strength, self.strength)

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict:
        return {**self._buffer_state(), "window": self.window, "min_var": self.min_var}

    def load_state_dict(self, d: dict) -> "WindowPrior":
        self._load_buffer(d)
        self.window = check_window(int(d["window"]))
        self.min_var = float(d["min_var"])
        self._mu = self._S = None
        if self.points is not None:
            self.refit()
        return self
