"""Per-time-step conditional Gaussian fits with an optional normal-inverse-Wishart prior.

Paper Section 3.2: at each time step t a Gaussian is fitted to the points
y = [x_t, u_t, x_{t+1}] and conditioned on (x_t, u_t), giving linear-Gaussian dynamics
x_{t+1} ~ N(Fm_t [x_t; u_t] + fv_t, cov_t).  The same machinery (an "input" block and an
"output" block) serves the policy linearization of Appendix A (points [x_t, pi(x_t)]).

Prior convention (``NIW``): mean mu0, scale matrix Phi, mean pseudo-count m, covariance
pseudo-count n0.  With N points of empirical mean mu_bar and biased covariance S_emp, the
covariance used is (gps_reference.md 4.1)

    Sigma = (N S_emp + Phi + N m / (N + m) (mu_bar - mu0)(mu_bar - mu0)^T) / (N + n0),

so with Phi = n0 Sigma_prior the prior counts as n0 extra samples.

Mean: by default the *empirical* mean mu_bar is used (as the reference does), not the NIW
posterior mean (N mu_bar + m mu0)/(N + m).  Reason: the fitted model is a local
linearization used at the current samples; pulling its centre towards the mixture mean of the
prior (a point that may lie in another linear regime) biases fv there, while the prior's
information about the *slopes* already enters through Sigma.  ``posterior_mean=True`` selects
the NIW posterior mean instead.

Time window (``window`` w >= 0, our extension, not in the paper): the Gaussian of step t is
fitted to the pooled points of steps max(0, t-w)..min(T-1, t+w) (T point sets), all with
equal weight, so with N samples per step the fit of an interior step sees (2w+1) N points.
This trades bias (the dynamics change within the window) for variance; w = 0 is the paper's
per-step fit, computed exactly as without the option.  With a prior, the pooled points count
as (2w+1) N samples against the prior's pseudo-counts.

numpy and LAPACK (scipy); batched over time steps, except the solve with the input block's factor.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg.lapack import dpotrs as _potrs

from gpsexp.lingauss import LinearGaussianDynamics, as_finite_array, symmetrize

__all__ = [
    "NIW",
    "check_window",
    "empirical_moments",
    "windowed_moments",
    "window_bounds",
    "niw_covariance",
    "condition_gaussian",
    "conditional_gaussian_fit",
    "initial_state_fit",
    "fit",
]


@dataclass(frozen=True, eq=False)
class NIW:
    """Normal-inverse-Wishart parameters over points y (D,), optionally batched.

    mu0 (..., D), Phi (..., D, D) symmetric PSD, m and n0 >= 0: floats or arrays of the batch
    shape ``mu0.shape[:-1]``.
    """

    mu0: np.ndarray
    Phi: np.ndarray
    m: float | np.ndarray
    n0: float | np.ndarray

    def __post_init__(self):
        mu0 = np.asarray(self.mu0, dtype=np.float64)
        Phi = np.asarray(self.Phi, dtype=np.float64)
        if mu0.ndim < 1:
            raise ValueError(f"NIW.mu0: expected shape (..., D), got {mu0.shape}")
        if Phi.shape != mu0.shape + mu0.shape[-1:]:
            raise ValueError(
                f"NIW.Phi: expected shape {mu0.shape + mu0.shape[-1:]} to match mu0, got {Phi.shape}"
            )
        batch = mu0.shape[:-1]
        vals = {}
        for name in ("m", "n0"):
            v = np.asarray(getattr(self, name), dtype=np.float64)
            try:
                np.broadcast_to(v, batch)
            except ValueError:
                raise ValueError(
                    f"NIW.{name}: shape {v.shape} does not broadcast to batch shape {batch}"
                ) from None
            if not np.all(np.isfinite(v)) or np.any(v < 0):
                raise ValueError(f"NIW.{name}: must be finite and >= 0, got {v}")
            vals[name] = float(v) if v.ndim == 0 else v
        for name, a in (("mu0", mu0), ("Phi", Phi)):
            if not np.all(np.isfinite(a)):
                raise ValueError(f"NIW.{name}: non-finite value")
        object.__setattr__(self, "mu0", mu0)
        object.__setattr__(self, "Phi", Phi)
        object.__setattr__(self, "m", vals["m"])
        object.__setattr__(self, "n0", vals["n0"])

    @property
    def D(self) -> int:
        return self.mu0.shape[-1]

    @property
    def batch_shape(self) -> tuple:
        return self.mu0.shape[:-1]

    def broadcast(self, B: int) -> "NIW":
        """This (unbatched or (B,)-batched) prior as a (B,)-batched one."""
        D = self.D
        if self.batch_shape not in ((), (B,)):
            raise ValueError(f"NIW: batch shape {self.batch_shape} incompatible with {B} time steps")
        return NIW(
            np.broadcast_to(self.mu0, (B, D)),
            np.broadcast_to(self.Phi, (B, D, D)),
            np.broadcast_to(self.m, (B,)),
            np.broadcast_to(self.n0, (B,)),
        )


def empirical_moments(Y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean (T, D) and biased (1/N) covariance (T, D, D) of points Y (T, N, D)."""
    N = Y.shape[1]
    mu = Y.mean(axis=1)
    Yc = Y - mu[:, None, :]
    S = np.matmul(np.swapaxes(Yc, 1, 2), Yc)
    S /= N
    return mu, S


def check_window(window) -> int:
    """``window`` as an int >= 0, else ValueError."""
    if isinstance(window, (bool, np.bool_)) or not isinstance(window, (int, np.integer, float)):
        raise ValueError(f"window: must be an integer >= 0, got {window!r}")
    if not np.isfinite(window) or int(window) != window or window < 0:
        raise ValueError(f"window: must be an integer >= 0, got {window!r}")
    return int(window)


def window_bounds(T: int, window: int) -> tuple[np.ndarray, np.ndarray]:
    """Half-open step ranges [lo_t, hi_t) = [max(0, t-w), min(T, t+w+1)) for t = 0..T-1."""
    t = np.arange(T)
    return np.maximum(t - window, 0), np.minimum(t + window + 1, T)


def windowed_moments(Y: np.ndarray, window: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Equal-weight moments of the points of steps max(0,t-w)..min(T-1,t+w), for each t.

    Y (T, N, D) -> mean (T, D), biased covariance (T, D, D), point counts (T,) (ints).
    w = 0 is ``empirical_moments`` (same code path).  Pooled from the per-step means mu_t and
    covariances S_t: mu = avg mu_t', Sigma = avg (S_t' + (mu_t' - mu)(mu_t' - mu)^T) over the
    window, accumulated over the 2w+1 offsets (O(w T D^2), vectorized over t).  No cumulative
    sums over t: their differences lose the small windows of trajectories whose spread changes
    by orders of magnitude along t.
    """
    window = check_window(window)
    T, N, D = Y.shape
    if window == 0:
        mu, S = empirical_moments(Y)
        return mu, S, np.full(T, N)
    mu_t, S_t = empirical_moments(Y)
    w = min(window, T - 1)  # wider windows are the same
    lo, hi = window_bounds(T, w)
    steps = (hi - lo).astype(np.float64)
    offsets = range(-w, w + 1)

    def span(k):  # steps t with t + k inside 0..T-1
        return slice(max(0, -k), min(T, T - k))

    mu = np.zeros((T, D))
    for k in offsets:
        a = span(k)
        mu[a] += mu_t[a.start + k:a.stop + k]
    mu /= steps[:, None]
    S = np.zeros((T, D, D))
    for k in offsets:
        a = span(k)
        d = mu_t[a.start + k:a.stop + k] - mu[a]
        S[a] += S_t[a.start + k:a.stop + k] + d[:, :, None] * d[:, None, :]
    S /= steps[:, None, None]
    return mu, symmetrize(S), (hi - lo) * N


def niw_covariance(mu_bar: np.ndarray, S_emp: np.ndarray, N, prior: NIW) -> np.ndarray:
    """NIW covariance (gps_reference 4.1), batched over T.

    mu_bar (T, D), S_emp (T, D, D), N the point count (scalar or (T,)), prior batched (T,):
    Sigma = (N S_emp + Phi + N m/(N+m) d d^T) / (N + n0), d = mu_bar - mu0.
    """
    m = np.asarray(prior.m, dtype=np.float64).reshape(-1)
    n0 = np.asarray(prior.n0, dtype=np.float64).reshape(-1)
    N = np.asarray(N, dtype=np.float64)
    T = S_emp.shape[0]
    d = mu_bar - prior.mu0
    d *= np.sqrt(N * m / (N + m))[:, None]
    Nt = np.broadcast_to(N, (T,))
    half = np.broadcast_to(0.5 / (N + n0), (T,))
    Phi = np.broadcast_to(prior.Phi, S_emp.shape)
    # step by step: each step's (D, D) terms stay in cache (broadcast (T, D, D) temporaries of the
    # outer products cost 2-3x more at the octopus's D = 119)
    Sigma = np.empty(S_emp.shape)
    for t in range(T):
        o = Sigma[t]
        np.multiply(S_emp[t], Nt[t], out=o)
        o += Phi[t]
        o += np.outer(d[t], d[t])
        o += o.T.copy()  # symmetrized
        o *= half[t]
    return Sigma


def condition_gaussian(
    mu: np.ndarray, Sigma: np.ndarray, a: int, regularization=0.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Condition N(mu, Sigma) over y = [p (a), q (b)] on p, batched over T.

    mu (T, D), Sigma (T, D, D); ``regularization`` (scalar or (T,)) is added to the diagonal of
    the p-block only.  Returns Fm (T, b, a), fv (T, b), cov (T, b, b) with
    q | p ~ N(Fm p + fv, cov):  Fm = Sigma_qp Sigma_pp^-1 (via a Cholesky factor L of Sigma_pp),
    cov = Sigma_qq - W^T W with W = L^-1 Sigma_pq (negative rounding eigenvalues set to 0).
    """
    T, D = mu.shape
    reg = np.broadcast_to(np.asarray(regularization, dtype=np.float64), (T,))
    Spp = Sigma[:, :a, :a] + reg[:, None, None] * np.eye(a)
    Spq = Sigma[:, :a, a:]
    Sqq = Sigma[:, a:, a:]
    try:
        L = np.linalg.cholesky(Spp)
    except np.linalg.LinAlgError:
        for t in range(T):
            try:
                np.linalg.cholesky(Spp[t])
            except np.linalg.LinAlgError:
                eig = np.linalg.eigvalsh(Spp[t]).min()
                raise ValueError(
                    f"input-block covariance not positive definite at time step {t} "
                    f"(smallest eigenvalue {eig:.3g}); increase regularization"
                ) from None
        raise  # pragma: no cover
    # Sigma_pp^-1 Sigma_pq from the factor, step by step (LAPACK potrs: half the flops of a batched
    # LU solve, which would factor Sigma_pp again)
    Fm = np.empty((T, D - a, a))
    for t in range(T):
        x, info = _potrs(L[t], Spq[t], lower=1)
        if info != 0:  # pragma: no cover (L is a valid factor)
            raise ValueError(f"input-block solve failed at time step {t} (LAPACK info {info})")
        Fm[t] = x.T
    FmT = np.swapaxes(Fm, 1, 2)
    fv = mu[:, a:] - np.einsum("tba,ta->tb", Fm, mu[:, :a])
    cov = _clip_psd(symmetrize(Sqq - np.matmul(np.swapaxes(Spq, 1, 2), FmT)))
    return Fm, fv, cov


def _clip_psd(C: np.ndarray) -> np.ndarray:
    """Set negative eigenvalues of C (T, b, b) to 0 (rounding when a fit is (near-)exact)."""
    try:
        np.linalg.cholesky(C)  # the usual case: positive definite, nothing to do
        return C
    except np.linalg.LinAlgError:
        pass
    w, V = np.linalg.eigh(C)
    bad = np.flatnonzero(w.min(axis=1) < 0)
    if bad.size:
        C = C.copy()
        Vb = V[bad]
        C[bad] = symmetrize((Vb * np.maximum(w[bad], 0.0)[:, None, :]) @ np.swapaxes(Vb, 1, 2))
    return C


def _resolve_prior(prior, Y: np.ndarray) -> NIW | None:
    """The prior for each of the T point sets Y (T, N, D), batched (T,), or None."""
    if prior is None:
        return None
    T, _, D = Y.shape
    if isinstance(prior, NIW):
        niw = prior
    elif hasattr(prior, "eval_batch"):
        niw = prior.eval_batch(Y)
    elif hasattr(prior, "eval"):
        parts = [prior.eval(Y[t]) for t in range(T)]
        niw = NIW(
            np.stack([p.mu0 for p in parts]),
            np.stack([p.Phi for p in parts]),
            np.array([p.m for p in parts], dtype=np.float64),
            np.array([p.n0 for p in parts], dtype=np.float64),
        )
    else:
        raise ValueError(
            f"prior: expected None, an NIW or an object with eval(points)/eval_batch(points), "
            f"got {type(prior).__name__}"
        )
    if niw.D != D:
        raise ValueError(f"prior: dimension {niw.D} does not match the points' dimension {D}")
    return niw.broadcast(T)


def conditional_gaussian_fit(
    inp: np.ndarray,
    out: np.ndarray,
    prior=None,
    regularization=1e-6,
    posterior_mean: bool = False,
    window: int = 0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fit out | inp ~ N(Fm inp + fv, cov) per step from inp (T, N, a), out (T, N, b).

    ``prior``: None (maximum likelihood), an NIW (unbatched or batched (T,)), or an object with
    ``eval(points (N, a+b)) -> NIW`` and optionally ``eval_batch(points (T, N, a+b)) -> NIW``
    (called with the points of each step itself, not the window's).
    ``regularization`` (scalar or (T,)) is added to the input block's diagonal only.
    ``window`` w: pool steps max(0,t-w)..min(T-1,t+w) into step t's Gaussian (module doc).
    Without a prior every step needs >= 2 pooled points.
    Returns Fm (T, b, a), fv (T, b), cov (T, b, b).
    """
    window = check_window(window)
    inp = as_finite_array("inp", inp, 3)
    out = as_finite_array("out", out, 3)
    T, N, a = inp.shape
    if out.shape[:2] != (T, N):
        raise ValueError(
            f"out: expected leading shape (T, N) = {(T, N)} to match inp, got {out.shape}"
        )
    if N < 1 or T < 1 or a < 1 or out.shape[2] < 1:
        raise ValueError(f"inp/out: need T, N, a, b >= 1, got inp {inp.shape}, out {out.shape}")
    reg = np.asarray(regularization, dtype=np.float64)
    if reg.ndim > 1 or (reg.ndim == 1 and reg.shape != (T,)):
        raise ValueError(f"regularization: expected a scalar or shape ({T},), got {reg.shape}")
    if not np.all(np.isfinite(reg)) or np.any(reg < 0):
        raise ValueError(f"regularization: must be finite and >= 0, got {regularization}")
    Y = np.concatenate([inp, out], axis=2)
    niw = _resolve_prior(prior, Y)
    if niw is None and N * (min(window, T - 1) + 1) < 2:
        raise ValueError("N = 1 sample cannot be fitted without a prior; pass a prior or N >= 2")
    mu, S, n = windowed_moments(Y, window)
    if niw is None:
        Sigma = S
    else:
        Sigma = niw_covariance(mu, S, n, niw)
        if posterior_mean:
            m = np.asarray(niw.m, dtype=np.float64).reshape(-1)
            mu = (n[:, None] * mu + m[:, None] * niw.mu0) / (n + m)[:, None]
    return condition_gaussian(mu, Sigma, a, reg)


def initial_state_fit(
    x0: np.ndarray, prior: NIW | None = None, var_floor: float = 1e-6
) -> tuple[np.ndarray, np.ndarray]:
    """Initial-state Gaussian (gps_reference 3.2) from x0 (N, dX).

    Without a prior: x0mu = mean, x0cov = diag(max(var, var_floor)).  With an NIW prior over x0
    (mu0 (dX,), Phi0, m0, n0) the NIW covariance is used with that floored diagonal as S_emp:
    x0cov = (N S0 + Phi0 + N m0/(N+m0) d d^T)/(N + n0).  (The reference adds Phi0 undivided by
    (N + n0) on top of diag(var); we divide, as the NIW update requires.)  x0mu stays the
    empirical mean.
    """
    x0 = as_finite_array("x0", x0, 2)
    N, dX = x0.shape
    if N < 1:
        raise ValueError("x0: need at least one sample")
    mu = x0.mean(axis=0)
    S0 = np.diag(np.maximum(x0.var(axis=0), var_floor))
    if prior is None:
        return mu, S0
    if prior.batch_shape != () or prior.D != dX:
        raise ValueError(
            f"initial-state prior: expected an unbatched NIW over {dX} dims, "
            f"got batch {prior.batch_shape}, D = {prior.D}"
        )
    cov = niw_covariance(mu[None], S0[None], N, prior.broadcast(1))[0]
    return mu, cov


def fit(
    X: np.ndarray,
    U: np.ndarray,
    prior=None,
    regularization: float = 1e-6,
    initial_state_var: float = 1e-6,
    posterior_mean: bool = False,
    window: int = 0,
) -> LinearGaussianDynamics:
    """Time-varying linear-Gaussian dynamics from X (N, T, dX), U (N, T, dU) (paper Sec. 3.2).

    For t = 0..T-2 a Gaussian over [x_t, u_t, x_{t+1}] (NIW posterior if ``prior`` is given,
    see ``conditional_gaussian_fit``) is conditioned on (x_t, u_t).  ``regularization`` goes
    on the [x, u] block.  If the prior has ``initial_state() -> NIW | None`` it also informs
    x0cov (``initial_state_fit``).  ``window`` w >= 0 (our extension): the Gaussian of step t
    pools the transitions of steps max(0,t-w)..min(T-2,t+w) with equal weights; w = 0 (the
    default) is the paper's per-step fit.  N = 1 requires a prior or w >= 1.
    """
    window = check_window(window)
    X = as_finite_array("X", X, 3)
    U = as_finite_array("U", U, 3)
    N, T, dX = X.shape
    if U.shape[:2] != (N, T):
        raise ValueError(f"U: expected leading shape (N, T) = {(N, T)} to match X, got {U.shape}")
    if N < 1:
        raise ValueError(f"X: need N >= 1 samples, got shape {X.shape}")
    if T < 2:
        raise ValueError(f"X: need T >= 2 time steps, got shape {X.shape}")
    if dX < 1 or U.shape[2] < 1:
        raise ValueError(f"X/U: need dX, dU >= 1, got X {X.shape}, U {U.shape}")
    inp = np.concatenate([X[:, :-1], U[:, :-1]], axis=2).transpose(1, 0, 2)  # (T-1, N, dX+dU)
    out = X[:, 1:].transpose(1, 0, 2)  # (T-1, N, dX)
    Fm, fv, cov = conditional_gaussian_fit(
        inp, out, prior, regularization=regularization, posterior_mean=posterior_mean,
        window=window,
    )
    x0_prior = None
    if prior is not None and hasattr(prior, "initial_state"):
        x0_prior = prior.initial_state()
    x0mu, x0cov = initial_state_fit(X[:, 0], x0_prior, var_floor=initial_state_var)
    return LinearGaussianDynamics(Fm, fv, cov, x0mu, x0cov)
