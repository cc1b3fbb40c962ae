"""The E-step's normalization and the M-step's statistics of :class:`gpsexp.dynamics.gmm.GMM`, as
pure functions of the points and responsibilities, with the constants of their cost models.

Points are shifted (the mixture's mean subtracted) by the caller. ``normalize`` turns log joints
into log p(y) and responsibilities (flushing those below 1e-12); ``cluster_stats`` (and
``cluster_stats_features`` on the quadratic features ``quadratic_features``) give each cluster's
weight W_k, mean and scatter, by whichever way the cost models ``moments_cheaper`` /
``feature_moments_cheaper`` pick.
"""
from __future__ import annotations

import functools

import numpy as np

__all__ = ["CHUNK", "FLUSH_LOG", "FEATURE_BYTES", "FEATURE_MAX_D", "FEATURE_MAHA_TOL", "quadratic_features",
           "triu", "moments_cheaper", "feature_moments_cheaper", "normalize", "centred", "centred_stats",
           "stats_from_moments", "cluster_stats", "cluster_stats_features"]

# Responsibilities below 1e-12 are set to 0: the M-step then skips those (point, cluster)
# pairs (at D = 119 about 90% of them), and no subnormals arise.  A flushed pair changes a
# cluster's statistics by at most 1e-12 of that point's contribution.
FLUSH_LOG = float(np.log(1e-12))
# E-step chunk: at most this many floats (2 MiB) of (points x K D) products at once, so that the
# GEMM's output is still in cache when the einsum squares and sums it.  The GEMM's inner dimension
# is only D + 1, so with larger chunks the pass is bound by writing and re-reading the product:
# 2^18 against 2^23 floats is 1.7x faster at D = 30 (peg3d, K = 20, 16k points) and 1.4x at
# D = 119 (octopus), the best of 2^15 .. 2^23 at D = 26-119 (benchmarks/bench_tasks.py).
CHUNK = 1 << 18
# GEMM throughput relative to numpy's elementwise passes, in the M-step cost model below
GEMM_SPEEDUP = 15.0


# E- and M-steps on quadratic features (``quadratic_features``) when the (F, P) feature matrix
# is at most this many bytes and D at most FEATURE_MAX_D (above, the per-cluster factors are
# cheaper and the features' memory grows as D^2 / 2 per point: the octopus, D = 119, keeps the
# factor path).
FEATURE_BYTES = 1 << 27
FEATURE_MAX_D = 64
# The feature E-step expands (y - mu)^T P (y - mu); it is used only while the rounding bound
# sqrt(F) eps v_k^T |P_k| v_k, v_k = max_n |y_n| (per dimension) + |mu_k|, of every cluster is at
# most this, else that E-step takes the factor path.  On real buffers (peg3d, swimmer, walker:
# D = 30, 22, 42) the bound is 1e-7 .. 2e-6 and the measured error 1e-9 .. 3e-8.
FEATURE_MAHA_TOL = 1e-4
# the feature GEMM rw Phi^T (inner dimension P) relative to an elementwise pass over P floats
FEATURE_GEMM_SPEEDUP = 40.0


def quadratic_features(Yc: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Phi (F, P) of points Yc (P, D), F = D (D + 1) / 2 + D + 1: the rows are y_i y_j for
    i <= j (upper triangle, row by row), then y_i, then 1.  With them a log joint of every
    cluster is one GEMM (K, F) x (F, P), and an M-step's W_k, first and second moments one GEMM
    (K, P) x (P, F).  ``out``: an (F, P) array (or view) to write into."""
    P, D = Yc.shape
    F2 = D * (D + 1) // 2
    YT = np.ascontiguousarray(Yc.T)
    Phi = np.empty((F2 + D + 1, P)) if out is None else out
    o = 0
    for i in range(D):
        np.multiply(YT[i], YT[i:], out=Phi[o:o + D - i])
        o += D - i
    Phi[F2:F2 + D] = YT
    Phi[-1] = 1.0
    return Phi


@functools.lru_cache(maxsize=16)
def triu(D: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Row and column indices of the upper triangle (i <= j) of a D x D matrix, row by row: the
    order of ``quadratic_features``' product rows, and each product's coefficient in
    -1/2 y^T P y (-1/2 on the diagonal, -1 off it: P is symmetric). Computed once per D,
    read-only."""
    iu, ju = np.triu_indices(D)
    coef = np.where(iu == ju, -0.5, -1.0)
    for a in (iu, ju, coef):
        a.flags.writeable = False
    return iu, ju, coef


def feature_moments_cheaper(D: int, K: int, density: float) -> bool:
    """The M-step choice with the features at hand (``cluster_stats_features``): one GEMM
    of K x F per point (F = D (D + 1) / 2 + D + 1, at FEATURE_GEMM_SPEEDUP times an elementwise
    pass) against the centred per-cluster pass (cost as in ``moments_cheaper``).  Measured per
    M-step (feature GEMM / centred, ms): D = 9, density 0.62: 5.2 / 16.3; D = 15, 0.05: 5.8 / 10;
    D = 22, 0.25: 7.5 / 15.8; D = 30, 0.085: 22.8 / 21.4; D = 42, 0.06: 24.6 / 11.4."""
    F = D * (D + 1) // 2 + D + 1
    return K * F / FEATURE_GEMM_SPEEDUP < K + density * K * D * (3.0 + D / GEMM_SPEEDUP)


def moments_cheaper(D: int, K: int, density: float) -> bool:
    """The M-step cost model of ``cluster_stats``, in units of one pass over P floats:
    centred per cluster, K (flatnonzero) + density K D (3 + D / g) (index, centre, weight; the
    GEMM at g times the speed); raw moments, D^2 (outer products) + K D^2 / g.  Measured
    crossover on real buffers: moments 1.6x faster at D = 9, density 0.64; centred 1.2x faster
    at D = 15, density 0.05 (K = 20)."""
    g = GEMM_SPEEDUP
    return D * D + K * D * D / g < K + density * K * D * (3.0 + D / g)



def normalize(logj: np.ndarray, axis: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """(log p(y_n) (P,), responsibilities) from log joints (P, K) (``axis`` 1), or (K, P) with
    ``axis`` 0 (the feature E-step's layout, where the reductions over K run across contiguous
    rows); the responsibilities have the layout of logj."""
    mx = logj.max(axis=axis, keepdims=True)
    mx = np.where(np.isfinite(mx), mx, 0.0)
    logr = logj - mx
    r = np.exp(logr)
    s = r.sum(axis=axis, keepdims=True)
    logs = np.log(s)
    r /= s
    logr -= logs
    r[logr < FLUSH_LOG] = 0.0
    return (logs + mx).reshape(-1), r


def centred(Yc: np.ndarray, r: np.ndarray, W: float):
    """(mean, scatter) of one cluster's weights r (P,) over its points with r > 0, centred."""
    idx = np.flatnonzero(r)
    if idx.size > 0.8 * len(r):
        Yk, rk = Yc, r
    else:
        Yk, rk = Yc[idx], r[idx]
    m = (rk @ Yk) / W
    Dk = Yk - m
    return m, (Dk.T * rk) @ Dk


def centred_stats(Yc: np.ndarray, rw: np.ndarray):
    """(W_k, means, scatters) of every cluster centred, over its points with rw_nk > 0 only;
    rw (P, K), or the transposed view of a (K, P) array (its columns are then contiguous)."""
    K, D = rw.shape[1], Yc.shape[1]
    Wk = rw.sum(axis=0)
    means = np.zeros((K, D))
    scatter = np.zeros((K, D, D))
    for k in np.flatnonzero(Wk > 0):
        means[k], scatter[k] = centred(Yc, rw[:, k], Wk[k])
    return Wk, means, scatter


def stats_from_moments(Yc: np.ndarray, rw: np.ndarray, Wk: np.ndarray, S1: np.ndarray, S2: np.ndarray):
    """(W_k, means, scatters) from the weights W_k, first moments S1 (K, D) and raw second
    moments S2 (K, D, D) about the shifted origin: scatter_k = S2_k - W_k m_k m_k^T.  The
    rounding of S2 (~ eps S2_ii) against the centred diagonal must leave 8 digits, else that
    cluster is recomputed centred from rw (P, K) (``centred_stats``' layouts)."""
    K, D = S1.shape
    means = np.zeros((K, D))
    scatter = np.zeros((K, D, D))
    for k in np.flatnonzero(Wk > 0):
        m = S1[k] / Wk[k]
        sc = S2[k] - Wk[k] * np.outer(m, m)
        if np.all(np.diagonal(sc) > 1e-8 * np.diagonal(S2[k])):
            means[k], scatter[k] = m, sc
        else:
            means[k], scatter[k] = centred(Yc, rw[:, k], Wk[k])
    return Wk, means, scatter


def cluster_stats(Yc: np.ndarray, rw: np.ndarray):
    """M-step statistics of weighted responsibilities rw (P, K) at shifted points Yc:
    W_k = sum_n rw_nk, means m_k (K, D) and scatters sum_n rw_nk (y_n - m_k)(y_n - m_k)^T
    (K, D, D), each over the points with rw_nk > 0 only, centred at the cluster mean.

    Two ways, whichever the cost model ``moments_cheaper`` picks from D, K and the
    fraction of responsibilities that are not flushed: per cluster, centred, over its
    points only (cheap when the clusters are well separated: peg2d's dynamics points,
    D = 15, 5% of the pairs); or all clusters' raw second moments in one GEMM of rw^T with
    the points' outer products (P, D^2) (in chunks of points), then
    scatter_k = S_k - W_k m_k m_k^T (cheap when the clusters overlap: the policy prior's
    points, D = 9, 64% of the pairs, 1.6x faster EM there).  In the latter, a cluster whose
    mean is so far from the shifted origin (relative to its spread) that the subtraction
    would keep fewer than 8 digits is recomputed centred.
    """
    P, D = Yc.shape
    K = rw.shape[1]
    if not moments_cheaper(D, K, np.count_nonzero(rw) / max(rw.size, 1)):
        return centred_stats(Yc, rw)
    S1 = rw.T @ Yc
    S2 = np.zeros((K, D * D))
    step = max(1, CHUNK // (D * D))
    for s in range(0, P, step):
        Y = Yc[s:s + step]
        S2 += rw[s:s + step].T @ (Y[:, :, None] * Y[:, None, :]).reshape(len(Y), D * D)
    return stats_from_moments(Yc, rw, rw.sum(axis=0), S1, S2.reshape(K, D, D))


def cluster_stats_features(Yc: np.ndarray, Phi: np.ndarray, rw: np.ndarray):
    """``cluster_stats`` for weighted responsibilities rw (K, P) from the features Phi (F, P)
    of the shifted points Yc: W_k, the first and the raw second moments of all clusters in
    one GEMM rw Phi^T (K, F), then scatter_k = S_k - W_k m_k m_k^T; a cluster whose centred
    diagonal would keep fewer than 8 digits is recomputed centred (as ``cluster_stats``)."""
    P, D = Yc.shape
    K = rw.shape[0]
    F2 = D * (D + 1) // 2
    M = rw @ Phi.T
    S2 = np.empty((K, D, D))
    iu, ju, _ = triu(D)
    S2[:, iu, ju] = M[:, :F2]
    S2[:, ju, iu] = M[:, :F2]
    return stats_from_moments(Yc, rw.T, M[:, -1].copy(), M[:, F2:F2 + D], S2)
