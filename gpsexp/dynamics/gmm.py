"""Full-covariance Gaussian mixture fitted by EM (the background distribution of Sec. 3.2).

Model: p(y) = sum_k pi_k N(y; mu_k, Sigma_k), y (D,).  EM maximizes the weighted, regularized
objective (a MAP fit with an inverse-Wishart-type prior on each Sigma_k)

    F = sum_n w_n log p(y_n) - sum_k [ tr(Psi Sigma_k^-1) + nu log|Sigma_k| ] / 2,
    Psi = nu S_data + c I,   c = regularization * W / K,

with W = sum_n w_n, S_data the weighted data covariance and nu = ``shrinkage`` (pseudo-points,
default 0).  Its M-step is Sigma_k = (W_k S_k + Psi) / (W_k + nu) (W_k the cluster's weight):
with nu = 0, ``regularization`` on the diagonal of a cluster of average size; nu > 0 also
shrinks small clusters towards the data covariance.  Unlike "S_k + reg I" this is a fixed
objective, so EM increases F monotonically.  ``ll_history`` holds the mean per-weight
log-likelihood sum_n w_n log p(y_n) / W after each M-step (index 0: the initialization),
``objective_history`` F / W.

Speed: an EM iteration is one E-step and one M-step, both with BLAS-3 calls and O(P D^2)
work per cluster (P points): the E-step multiplies the shifted points by the K inverse
Cholesky factors side by side (per chunk of points one GEMM per column block of the factors, each
with only the rows above the block's end, where the upper-triangular factors are not zero: at
D = 119 60% of a full (P, D) x (D, K D) GEMM; K separate GEMMs are 2.5-9x slower in OpenBLAS at
D = 26-119, triangular solves slower still), the
M-step forms each cluster's centred scatter from only the points whose
responsibility is not flushed (< 1e-12 -> 0; at D = 119 about 90% of the pairs), so its cost
falls with the overlap of the clusters.

At small D (up to 64, and at most 128 MiB of features) EM works instead on the points'
quadratic features Phi (F, P), F = D (D + 1) / 2 + D + 1 (the products y_i y_j, y, 1), formed
once per fit into a buffer kept between fits: an E-step is then one GEMM (K, F) x (F, P) that
gives every cluster's log joint (the expansion of (y - mu)^T P (y - mu), used only while its
rounding bound is below 1e-4, else that E-step takes the factors), normalized in the (K, P)
layout, and an M-step one GEMM (K, P) x (P, F) for all clusters' weights and moments, unless
the centred pass is cheaper (``gmm_stats.feature_moments_cheaper``: sparse responsibilities at D >= 30).
EM per iteration on captured buffers: 1.5-3x faster at D = 9-30, parameters equal to ~1e-9.

Stopping: |F_i - F_{i-1}| <= tol * max(1, |F_i|) on the per-weight objective (works for either
sign), or ``max_iterations`` M-steps.  Clusters whose weight falls below
``min_mass_fraction * W / K`` (or whose parameters become non-finite) are re-seeded at the
worst-explained points (lowest log p(y)), with the mixture's average covariance; those
iterations are listed in ``reseed_iterations`` (F may drop there).  At most
``max_reseeds_per_cluster * K`` re-seeds per fit (so EM cannot cycle); a cluster that dies
after that keeps pi_k = 0.

Initialization (cold): k-means++ seeding on per-dimension standardized data, a few Lloyd steps,
then one M-step from the hard assignment.  Warm start: the previous parameters if K and D are
unchanged; if K grows, the old clusters are kept and the new ones seeded k-means++-style away
from the old means; if K shrinks, the heaviest clusters are kept.
"""
from __future__ import annotations

import numpy as np
from scipy.linalg.lapack import dpotrf as _potrf
from scipy.linalg.lapack import dpotri as _potri
from scipy.linalg.lapack import dtrtri as _trtri

from gpsexp.dynamics import gmm_stats as st
from gpsexp.dynamics.regression import NIW
from gpsexp.lingauss import as_finite_array

__all__ = ["GMM"]

_LOG2PI = np.log(2.0 * np.pi)


def _standardize(Y: np.ndarray, w: np.ndarray):
    """Per-dimension weighted standardization: (Z, mean, scale) with Z = (Y - mean) / scale."""
    mean = (w @ Y) / w.sum()
    scale = np.sqrt((w @ (Y - mean) ** 2) / w.sum())
    scale = np.where(scale > 0, scale, 1.0)
    return (Y - mean) / scale, mean, scale


# column blocks of the inverse Cholesky factors in the E-step: about this wide (the zeros below
# each block's last row are left out of its GEMM: at D = 119, 5 blocks do 60% of the flops)
_BLOCK_WIDTH = 24


_E_STEP_DTYPES = {"float64": np.float64, "float32": np.float32}


def _column_blocks(D: int) -> list[tuple[int, int]]:
    """[(a, b), ...]: D columns in about D / _BLOCK_WIDTH contiguous blocks of near-equal width."""
    B = max(1, round(D / _BLOCK_WIDTH))
    edges = np.linspace(0, D, B + 1).round().astype(int)
    return [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:]) if b > a]


def _as_rng(rng) -> np.random.Generator:
    if isinstance(rng, np.random.Generator):
        return rng
    return np.random.default_rng(rng)


class GMM:
    """EM Gaussian mixture with data weights, reseeding and warm starts.

    Parameters after ``fit``: ``mu`` (K, D), ``sigma`` (K, D, D), ``pi`` (K,).
    ``rng``: an np.random.Generator (or a seed) used by the initialization only.
    ``e_step``: "float64", or "float32": where D > ``gmm_stats.FEATURE_MAX_D`` (the E-step by the
    factors, not the quadratic features), the GEMM of the points with the inverse factors
    (``_log_joint``) in single precision inside EM and ``inference`` (the responsibilities to about
    1e-5); ``logpdf`` and ``responsibilities`` stay in double precision.
    """

    def __init__(
        self,
        rng=None,
        regularization: float = 1e-6,
        max_iterations: int = 100,
        tol: float = 1e-5,
        min_mass_fraction: float = 1e-4,
        kmeans_iterations: int = 3,
        shrinkage: float = 0.0,
        init: str = "kmeans++",
        e_step: str = "float64",
    ):
        if e_step not in _E_STEP_DTYPES:
            raise ValueError(f"e_step: unknown precision {e_step!r}; allowed: {', '.join(_E_STEP_DTYPES)}")
        if not (np.isfinite(regularization) and regularization > 0):
            raise ValueError(f"regularization: must be finite and > 0, got {regularization}")
        if int(max_iterations) < 0:
            raise ValueError(f"max_iterations: must be >= 0, got {max_iterations}")
        if not (np.isfinite(tol) and tol >= 0):
            raise ValueError(f"tol: must be finite and >= 0, got {tol}")
        self.rng = _as_rng(rng)
        self.regularization = float(regularization)
        self.max_iterations = int(max_iterations)
        self.tol = float(tol)
        self.min_mass_fraction = float(min_mass_fraction)
        self.kmeans_iterations = int(kmeans_iterations)
        if not (np.isfinite(shrinkage) and shrinkage >= 0):
            raise ValueError(f"shrinkage: must be finite and >= 0, got {shrinkage}")
        if init not in ("kmeans++", "random"):
            raise ValueError(f"init: expected 'kmeans++' or 'random', got {init!r}")
        self.shrinkage = float(shrinkage)
        self.init = init
        self.e_step = e_step
        self._e_dtype = _E_STEP_DTYPES[e_step]
        self.mu: np.ndarray | None = None
        self.sigma: np.ndarray | None = None
        self.pi: np.ndarray | None = None
        self.n_data = 0  # points in the last fit
        self.ll_history: list[float] = []
        self.objective_history: list[float] = []
        self.reseed_iterations: list[int] = []
        self.n_iterations = 0
        self.converged = False
        self.warm_started = False
        self.max_reseeds_per_cluster = 1
        self._prec = None  # (K, D, D) Sigma_k^-1, computed when needed (_precisions)
        self._cinv = None  # (K, D, D) inverse Cholesky factors c_k^-1 (Sigma_k = c_k^T c_k, c_k upper)
        self._blocks = None  # their column blocks for the E-step (_factor)
        self._logdet = None
        self._shift = None
        self._phi_buffer = None  # features of the last fit (``gmm_stats.quadratic_features``), reused

    # ------------------------------------------------------------------ parameters
    @property
    def K(self) -> int:
        return 0 if self.mu is None else self.mu.shape[0]

    @property
    def D(self) -> int:
        return 0 if self.mu is None else self.mu.shape[1]

    def set_params(self, mu, sigma, pi) -> "GMM":
        """Set mu (K, D), sigma (K, D, D) SPD, pi (K,) (normalized here)."""
        mu = np.array(mu, dtype=np.float64)
        sigma = np.array(sigma, dtype=np.float64)
        pi = np.array(pi, dtype=np.float64)
        if mu.ndim != 2:
            raise ValueError(f"mu: expected shape (K, D), got {mu.shape}")
        K, D = mu.shape
        if sigma.shape != (K, D, D):
            raise ValueError(f"sigma: expected shape {(K, D, D)}, got {sigma.shape}")
        if pi.shape != (K,) or np.any(pi < 0) or not np.isfinite(pi).all() or pi.sum() <= 0:
            raise ValueError(f"pi: expected {K} finite non-negative weights, got {pi}")
        if not (np.isfinite(mu).all() and np.isfinite(sigma).all()):
            raise ValueError("mu/sigma: non-finite values")
        self.mu, self.sigma, self.pi = mu, 0.5 * (sigma + np.swapaxes(sigma, 1, 2)), pi / pi.sum()
        self._factor()
        return self

    def _factor(self) -> None:
        """Cholesky factor and log-determinant of every cluster (LAPACK per cluster), and the
        inverse factors by column blocks for the E-step (``_log_joint``); the precisions
        Sigma_k^-1 = c_k^-1 c_k^-T only when asked for (``_precisions``)."""
        K, D = self.mu.shape
        logdet = np.empty(K)
        cinv = np.empty((K, D, D))
        for k in range(K):
            c, info = _potrf(self.sigma[k], lower=0, clean=1)  # Sigma_k = c^T c, c upper (Fortran)
            if info != 0:
                raise ValueError(f"sigma: covariance of cluster {k} is not positive definite")
            logdet[k] = 2.0 * np.log(np.diagonal(c)).sum()
            u, info = _trtri(c, lower=0)
            if info != 0:  # pragma: no cover
                raise ValueError(f"sigma: covariance of cluster {k} is singular")
            cinv[k] = u  # upper; its lower triangle is c's, zeroed by potrf's clean
        self._cinv = cinv
        self._prec = None
        self._logdet = logdet
        # column block b of every c_k^-1 is zero below row e_b: its rows 0 .. e_b - 1 only, the K
        # clusters side by side, (e_b, K w_b)
        self._blocks = [(a, b, np.ascontiguousarray(cinv[:, :b, a:b].transpose(1, 0, 2)).reshape(b, -1))
                        for a, b in _column_blocks(D)]

    def _precisions(self) -> np.ndarray:
        """Sigma_k^-1 (K, D, D) from the inverse factors (computed once per ``_factor``)."""
        if self._prec is None:
            prec = self._cinv @ np.swapaxes(self._cinv, 1, 2)
            self._prec = 0.5 * (prec + np.swapaxes(prec, 1, 2))
        return self._prec

    def _penalty_trace(self, Psi: np.ndarray) -> float:
        """sum_k tr(Psi Sigma_k^-1) = sum_k <c_k^-1, Psi c_k^-1> (Frobenius), no precisions: by the
        column blocks of the upper-triangular c_k^-1 (``_factor``), whose rows below a block's end
        are zero, so only Psi's leading (b, b) block meets it; Psi = c I (nu = 0): c sum |c_k^-1|_F^2."""
        U = self._cinv
        if self.shrinkage == 0:
            return float(Psi[0, 0] * np.einsum("kij,kij->", U, U))
        return float(sum(np.einsum("ij,ij->", C, Psi[:b, :b] @ C) for _, b, C in self._blocks))

    def _require_fitted(self) -> None:
        if self.mu is None:
            raise ValueError("GMM: not fitted yet (call fit first)")

    # ------------------------------------------------------------------ densities
    def _log_joint(self, Yc: np.ndarray, dtype=np.float64) -> np.ndarray:
        """log pi_k + log N(y; mu_k, Sigma_k) (P, K) at shifted points Yc (P, D).

        With the inverse Cholesky factors (Sigma_k = c_k^T c_k, c_k upper):
        maha_nk = |y_n^T c_k^-1 - mu_k^T c_k^-1|^2.  All K clusters in one GEMM of the points
        with the factors side by side, (P, D) x (D, K D), in chunks of points of at most
        ``gmm_stats.CHUNK`` floats of output: 2.5-3x faster than K separate (P, D) x (D, D) GEMMs in
        OpenBLAS at D = 59-119 (and 5-10x faster than triangular solves); O(P K D^2), no
        (P, D^2) arrays.  The coordinates are shifted to the mixture's mean, so the
        subtraction after the product loses little to cancellation. ``dtype``: of the GEMM and the
        squared norms (float32: 1.8x faster at D = 119, log-densities to about 1e-3 absolute); the
        sum over blocks and the constants stay in float64.
        """
        P, D = Yc.shape
        K = self.K
        muc = self.mu - self._shift
        with np.errstate(divide="ignore"):
            logpi = np.log(self.pi)
        const = logpi - 0.5 * (D * _LOG2PI + self._logdet)
        # per column block: [-mu_k^T c_k^-1; c_k^-1 rows 0 .. b-1] side by side (b + 1, K w): the
        # product with the points led by a 1 gives that block of y^T c_k^-1 - mu_k^T c_k^-1
        blocks = []
        for a, b, C in self._blocks:
            Ca = np.empty((b + 1, C.shape[1]), dtype=dtype)
            Ca[1:] = C
            Ca[0] = -np.einsum("kd,dkw->kw", muc[:, :b], C.reshape(b, K, b - a)).reshape(-1)
            blocks.append((a, b, Ca))
        logj = np.zeros((P, K))
        step = max(1, st.CHUNK // (K * D))
        Ya = np.ones((min(step, P), D + 1), dtype=dtype)
        for s in range(0, P, step):
            n = min(step, P - s)
            Ya[:n, 1:] = Yc[s:s + n]
            for a, b, Ca in blocks:
                Z = (Ya[:n, :b + 1] @ Ca).reshape(n, K, b - a)
                logj[s:s + n] += np.einsum("pkd,pkd->pk", Z, Z)
        logj *= -0.5
        logj += const
        return logj

    def _log_joint_features(self, Phi: np.ndarray, ymax: np.ndarray) -> np.ndarray | None:
        """log pi_k + log N(y_n; mu_k, Sigma_k) (K, P) from the features Phi (F, P) of the
        shifted points (``gmm_stats.quadratic_features``), one GEMM: with P_k = Sigma_k^-1,
        log N = const_k - y^T P_k y / 2 + y^T P_k mu_k - mu_k^T P_k mu_k / 2.  None when the
        expansion could lose more than ``gmm_stats.FEATURE_MAHA_TOL`` to rounding (``ymax`` (D,) =
        max_n |y_n,i|, the bound ``gmm_stats.FEATURE_MAHA_TOL`` describes).
        """
        K, D = self.mu.shape
        F = Phi.shape[0]
        muc = self.mu - self._shift
        prec = self._precisions()
        v = ymax + np.abs(muc)
        bound = np.sqrt(F) * np.finfo(float).eps * np.einsum("ki,kij,kj->k", v, np.abs(prec), v)
        if not np.all(bound <= st.FEATURE_MAHA_TOL):
            return None
        iu, ju, coef = st.triu(D)
        dead = self.pi <= 0  # log pi = -inf stays out of the GEMM (its kernels may multiply by 0)
        Pm = np.einsum("kij,kj->ki", prec, muc)
        Wt = np.empty((K, F))
        Wt[:, :len(iu)] = prec[:, iu, ju] * coef
        Wt[:, len(iu):len(iu) + D] = Pm
        Wt[:, -1] = (np.log(np.where(dead, 1.0, self.pi)) - 0.5 * (D * _LOG2PI + self._logdet)
                     - 0.5 * np.einsum("ki,ki->k", muc, Pm))
        L = Wt @ Phi
        L[dead] = -np.inf
        return L

    def _e_step_features(self, Yc: np.ndarray, Phi: np.ndarray, ymax: np.ndarray):
        """E-step on the features of the shifted points: (log p(y) (P,), responsibilities (K, P));
        it falls back to the factors when the expansion's rounding bound is exceeded
        (``_log_joint_features``)."""
        L = self._log_joint_features(Phi, ymax)
        if L is None:
            L = np.ascontiguousarray(self._log_joint(Yc).T)
        return st.normalize(L, axis=0)

    def _stats_features(self, Yc: np.ndarray, Phi: np.ndarray, R: np.ndarray, w=None):
        """M-step statistics (W_k, means, scatters) from the responsibilities R (K, P) of
        ``_e_step_features``: on the features or centred, whichever is cheaper."""
        rw = R if w is None else R * w
        K, D = self.mu.shape
        if st.feature_moments_cheaper(D, K, np.count_nonzero(rw) / max(rw.size, 1)):
            return st.cluster_stats_features(Yc, Phi, rw)
        return st.centred_stats(Yc, rw.T)

    def _pass(self, Yc: np.ndarray, w=None, rw=None, stats=True, resp=False, dtype=np.float64):
        """E-step and/or M-step statistics at shifted points Yc (P, D) (coordinates minus
        self._shift).

        E-step (unless ``rw`` (P, K) is given): log p(y) and responsibilities for the current
        parameters (``_log_joint`` in ``dtype``).  M-step statistics (``stats``) of the responsibilities times
        the data weights w (or of ``rw``): ``gmm_stats.cluster_stats``.  Returns (log p(y) (P,) or None,
        resp (P, K) or None, (W_k, means, scatters) or None).
        """
        logp = R = None
        if rw is None:
            logp, R = st.normalize(self._log_joint(Yc, dtype))
            rw = R if w is None else R * w[:, None]
        moments = st.cluster_stats(Yc, rw) if stats else None
        return logp, (R if resp else None), moments

    def _e_dtype_for(self, D: int):
        """The E-step's GEMM precision inside EM and ``inference`` at dimension D (``e_step``)."""
        return self._e_dtype if D > st.FEATURE_MAX_D else np.float64

    def _query(self, points, dtype=np.float64):
        Y = self._check_query(points)
        self._shift = self.pi @ self.mu
        return self._pass(Y - self._shift, stats=False, resp=True, dtype=dtype)

    def _check_query(self, points) -> np.ndarray:
        self._require_fitted()
        Y = np.asarray(points, dtype=np.float64)
        if Y.ndim != 2 or Y.shape[1] != self.D:
            raise ValueError(f"points: expected shape (P, {self.D}), got {Y.shape}")
        if not np.isfinite(Y).all():
            raise ValueError("points: non-finite value")
        return Y

    def logpdf(self, points) -> np.ndarray:
        """log p(y) of the mixture at points (P, D): (P,)."""
        return self._query(points)[0]

    def responsibilities(self, points) -> np.ndarray:
        """Posterior cluster probabilities p(k | y) at points (P, D): (P, K), rows sum to 1."""
        return self._query(points)[1]

    def moment_match(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Single Gaussian matching the mixture reweighted by w (B, K) (rows sum to 1).

        mu0 = sum_k w_k mu_k, Sigma = sum_k w_k (Sigma_k + (mu_k - mu0)(mu_k - mu0)^T);
        returns mu0 (B, D), Sigma (B, D, D).  Computed about the clusters' mean to avoid
        cancellation.
        """
        K, D = self.mu.shape
        c = self.pi @ self.mu
        muc = self.mu - c
        second = (self.sigma + muc[:, :, None] * muc[:, None, :]).reshape(K, D * D)
        m0c = w @ muc
        S = (w @ second).reshape(-1, D, D)
        for b in range(S.shape[0]):  # in cache, step by step (a broadcast (B, D, D) outer costs 4x)
            S[b] -= np.outer(m0c[b], m0c[b])
        return m0c + c, S

    def inference(self, points, strength: float = 1.0) -> NIW:
        """NIW prior for query points (N, D) (gps_reference 4.2).

        The clusters are weighted by the *average* responsibility of the points; the prior is
        the moment-matched Gaussian (mu0, Sigma_mix) with pseudo-counts m = n0 = strength and
        Phi = strength * Sigma_mix (worth ``strength`` samples).
        """
        r = self._query(points, self._e_dtype_for(self.D))[1]
        mu0, S = self.moment_match(r.mean(axis=0)[None])
        return NIW(mu0[0], strength * S[0], strength, strength)

    def inference_batch(self, points, strength: float = 1.0) -> NIW:
        """``inference`` for B point sets at once: points (B, N, D) -> NIW batched (B,)."""
        Y = np.asarray(points, dtype=np.float64)
        if Y.ndim != 3:
            raise ValueError(f"points: expected shape (B, N, D), got {Y.shape}")
        B, N, D = Y.shape
        r = self._query(Y.reshape(B * N, D), self._e_dtype_for(D))[1].reshape(B, N, -1)
        mu0, S = self.moment_match(r.mean(axis=1))
        s = np.full(B, float(strength))
        return NIW(mu0, strength * S, s, s)

    # ------------------------------------------------------------------ EM
    def _m_step(self, stats, Psi: np.ndarray) -> None:
        """Parameters from the statistics (W_k, means, scatters) of ``_pass``.

        Sigma_k = (scatter_k + Psi) / (W_k + nu), Psi = nu Sigma_data + c I.  A cluster with no
        weight (and nu = 0) keeps its previous parameters with pi_k = 0.
        """
        Wk, muc, scatter = stats
        K, D = muc.shape
        live = Wk > 0
        denom = Wk + self.shrinkage
        ok = denom > 0
        new_sigma = (scatter + Psi) / np.where(ok, denom, 1.0)[:, None, None]
        if self.sigma is not None and self.sigma.shape == (K, D, D) and not ok.all():
            new_sigma[~ok] = self.sigma[~ok]
        mu = muc + self._shift
        if self.mu is not None and self.mu.shape == mu.shape:
            mu[~live] = self.mu[~live]
        self.mu = mu
        self.sigma = 0.5 * (new_sigma + np.swapaxes(new_sigma, 1, 2))
        self.pi = Wk / Wk.sum()

    def _reseed(self, Y, w, logp, Psi, bad: np.ndarray) -> None:
        """Move clusters ``bad`` to the worst-explained points (lowest log p(y), weight > 0)."""
        K = self.K
        good = np.setdiff1d(np.arange(K), bad)
        if good.size:
            pg = self.pi[good] / self.pi[good].sum()
            avg_cov = np.einsum("k,kij->ij", pg, self.sigma[good])
        else:
            avg_cov = Psi * (K / w.sum())
        order = np.argsort(np.where(w > 0, logp, np.inf))
        for j, k in enumerate(bad):
            self.mu[k] = Y[order[j % len(order)]]
            self.sigma[k] = avg_cov
            self.pi[k] = 1.0 / K
        self.pi = self.pi / self.pi.sum()

    def _kmeanspp(self, Z: np.ndarray, w: np.ndarray, K: int, centers=None) -> np.ndarray:
        """k-means++ centers (K, D) in standardized coordinates Z, extending ``centers``."""
        P = Z.shape[0]
        chosen = [] if centers is None else list(centers)
        if chosen:
            C = np.asarray(chosen)
            d2 = (Z * Z).sum(1)[:, None] - 2.0 * Z @ C.T + (C * C).sum(1)[None]
            d2 = np.maximum(d2.min(axis=1), 0.0)
        else:
            i = self.rng.choice(P, p=w / w.sum())
            chosen.append(Z[i])
            d2 = ((Z - Z[i]) ** 2).sum(axis=1)
        while len(chosen) < K:
            p = w * d2
            tot = p.sum()
            i = self.rng.choice(P, p=p / tot) if tot > 0 else self.rng.choice(P, p=w / w.sum())
            chosen.append(Z[i])
            d2 = np.minimum(d2, ((Z - Z[i]) ** 2).sum(axis=1))
        return np.asarray(chosen)

    def _cold_init(self, Y, Yc, w, K, Psi) -> None:
        P, D = Y.shape
        Z, mean, scale = _standardize(Y, w)
        C = self._kmeanspp(Z, w, K)
        for _ in range(self.kmeans_iterations + 1):
            d2 = (Z * Z).sum(1)[:, None] - 2.0 * Z @ C.T + (C * C).sum(1)[None]
            idx = np.argmin(d2, axis=1)
            R = np.zeros((P, K))
            R[np.arange(P), idx] = 1.0
            rw = R * w[:, None]
            Wk = rw.sum(axis=0)
            nonempty = Wk > 0
            C[nonempty] = (rw.T @ Z)[nonempty] / Wk[nonempty, None]
        self.mu = self.sigma = None
        self._m_step(self._pass(Yc, rw=rw)[2], Psi)
        empty = np.flatnonzero(~nonempty)
        if empty.size:  # duplicate centers: reseed at the k-means++ center itself
            self.mu[empty] = C[empty] * scale + mean
            good = np.flatnonzero(nonempty)
            self.sigma[empty] = np.einsum(
                "k,kij->ij", self.pi[good] / self.pi[good].sum(), self.sigma[good]
            )
            self.pi[empty] = 1.0 / K
            self.pi /= self.pi.sum()

    def _random_init(self, Y, Yc, w, K, Psi) -> None:
        """Random hard assignment (the reference's scheme), then an M-step; empty clusters
        are re-seeded."""
        P = Y.shape[0]
        idx = self.rng.integers(0, K, P)
        R = np.zeros((P, K))
        R[np.arange(P), idx] = 1.0
        rw = R * w[:, None]
        self.mu = self.sigma = None
        self._m_step(self._pass(Yc, rw=rw)[2], Psi)
        empty = np.flatnonzero(rw.sum(axis=0) <= 0)
        if empty.size:
            self._reseed(Y, w, np.zeros(P), Psi, empty)

    def _resize(self, Y, w, K) -> None:
        """Warm start with a different K: keep old clusters, add or drop some."""
        Kold = self.K
        if K < Kold:
            keep = np.sort(np.argsort(self.pi)[::-1][:K])
            self.mu, self.sigma, self.pi = self.mu[keep], self.sigma[keep], self.pi[keep]
            self.pi = self.pi / self.pi.sum()
            return
        Z, mean, scale = _standardize(Y, w)
        C = self._kmeanspp(Z, w, K, centers=(self.mu - mean) / scale)
        avg_cov = np.einsum("k,kij->ij", self.pi, self.sigma)
        new_mu = C[Kold:] * scale + mean
        self.mu = np.concatenate([self.mu, new_mu])
        self.sigma = np.concatenate([self.sigma, np.broadcast_to(avg_cov, (K - Kold,) + avg_cov.shape)])
        self.pi = np.concatenate([self.pi * Kold / K, np.full(K - Kold, 1.0 / K)])

    def fit(
        self,
        data,
        K: int,
        weights=None,
        max_iterations: int | None = None,
        tol: float | None = None,
        warm_start: bool = True,
    ) -> "GMM":
        """EM on data (P, D) with K clusters and optional data weights (P,) >= 0."""
        Y = np.asarray(data, dtype=np.float64)
        if Y.ndim != 2 or Y.shape[0] < 1 or Y.shape[1] < 1:
            raise ValueError(f"data: expected shape (P, D) with P, D >= 1, got {Y.shape}")
        as_finite_array("data", Y)
        P, D = Y.shape
        if int(K) != K or K < 1:
            raise ValueError(f"K: must be a positive integer, got {K}")
        K = int(K)
        if weights is None:
            w = np.ones(P)
        else:
            w = np.asarray(weights, dtype=np.float64)
            if w.shape != (P,) or not np.isfinite(w).all() or np.any(w < 0) or w.sum() <= 0:
                raise ValueError(
                    f"weights: expected {P} finite non-negative values with a positive sum"
                )
        if K > np.count_nonzero(w):
            raise ValueError(f"K: {K} clusters need at least {K} points of positive weight")
        max_it = self.max_iterations if max_iterations is None else int(max_iterations)
        tol = self.tol if tol is None else float(tol)
        Y = np.ascontiguousarray(Y)
        Wtot = float(w.sum())
        c = self.regularization * Wtot / K
        self._shift = (w @ Y) / Wtot
        Yc = Y - self._shift
        S_data = (Yc.T * w) @ Yc / Wtot
        nu = self.shrinkage
        Psi = nu * S_data + c * np.eye(D)

        self.warm_started = bool(warm_start and self.mu is not None and self.D == D)
        if self.warm_started:
            if self.K != K:
                self._resize(Y, w, K)
        else:
            if self.init == "random":
                self._random_init(Y, Yc, w, K, Psi)
            else:
                self._cold_init(Y, Yc, w, K, Psi)
        self.n_data = P
        self.ll_history, self.objective_history, self.reseed_iterations = [], [], []
        self.converged = False
        it = 0
        n_reseeded = 0
        wv = None if weights is None else w
        Phi = None
        F = D * (D + 1) // 2 + D + 1
        if D <= st.FEATURE_MAX_D and 8 * F * P <= st.FEATURE_BYTES:
            # kept between fits (as long as F and P allow): a fresh 10-60 MB array costs more in
            # page faults than filling it
            buf = self._phi_buffer
            if buf is None or buf.shape[0] != F or buf.shape[1] < P:
                buf = self._phi_buffer = np.empty((F, P))
            Phi = st.quadratic_features(Yc, out=buf[:, :P])
            ymax = np.abs(Yc).max(axis=0)
        while True:
            # the E-step and the objective; the M-step's statistics only if EM goes on
            self._factor()
            if Phi is None:
                logp, R, _ = self._pass(Yc, stats=False, resp=True, dtype=self._e_dtype_for(D))
            else:
                logp, R = self._e_step_features(Yc, Phi, ymax)
            ll = float(w @ logp) / Wtot
            trace = self._penalty_trace(Psi)
            pen = 0.5 * (trace + nu * float(self._logdet.sum())) / Wtot
            F = ll - pen
            self.ll_history.append(ll)
            self.objective_history.append(F)
            if it > 0 and abs(F - self.objective_history[-2]) <= tol * max(1.0, abs(F)):
                self.converged = True
                break
            if it >= max_it:
                break
            if Phi is None:
                stats = self._pass(Yc, rw=R if wv is None else R * wv[:, None])[2]
            else:
                stats = self._stats_features(Yc, Phi, R, w=wv)
            self._m_step(stats, Psi)
            Wk = stats[0]
            bad = np.flatnonzero(
                (Wk < self.min_mass_fraction * Wtot / K)
                | ~np.isfinite(self.mu).all(axis=1)
                | ~np.isfinite(self.sigma).all(axis=(1, 2))
            )
            if bad.size and n_reseeded + bad.size <= self.max_reseeds_per_cluster * K:
                self._reseed(Y, w, logp, Psi, bad)
                self.reseed_iterations.append(it + 1)
                n_reseeded += bad.size
            it += 1
        self.n_iterations = it
        return self

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict:
        d = {
            "regularization": self.regularization,
            "max_iterations": self.max_iterations,
            "tol": self.tol,
            "min_mass_fraction": self.min_mass_fraction,
            "kmeans_iterations": self.kmeans_iterations,
            "shrinkage": self.shrinkage,
            "init": self.init,
            "n_data": self.n_data,
            "rng_state": self.rng.bit_generator.state,
            "ll_history": np.asarray(self.ll_history),
        }
        if self.mu is not None:
            d.update(mu=self.mu.copy(), sigma=self.sigma.copy(), pi=self.pi.copy())
        return d

    def load_state_dict(self, d: dict) -> "GMM":
        self.regularization = float(d["regularization"])
        self.max_iterations = int(d["max_iterations"])
        self.tol = float(d["tol"])
        self.min_mass_fraction = float(d["min_mass_fraction"])
        self.kmeans_iterations = int(d["kmeans_iterations"])
        self.shrinkage = float(d["shrinkage"])
        self.init = str(d["init"])
        self.n_data = int(d["n_data"])
        self.rng.bit_generator.state = d["rng_state"]
        self.ll_history = [float(v) for v in np.asarray(d["ll_history"])]
        if "mu" in d:  # exactly as saved (set_params would re-symmetrize and re-normalize)
            self.mu, self.sigma, self.pi = (np.array(d[k], dtype=np.float64) for k in ("mu", "sigma", "pi"))
            self._factor()
        else:
            self.mu = self.sigma = self.pi = None
        return self
