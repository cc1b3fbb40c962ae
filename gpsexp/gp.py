"""Gaussian-process regression with the SE-ARD kernel and analytic moment matching (PILCO).

Pure torch math (float64), no MuJoCo: the dynamics model of ``algo=pilco`` (Deisenroth &
Rasmussen, ICML 2011; Deisenroth's thesis 2010, Sec. 2.3). One independent GP per output
dimension a = 1..D over inputs x~ in R^E, zero prior mean,

    k_a(x, x') = sf2_a exp(-1/2 (x - x')^T Lambda_a^-1 (x - x')),  Lambda_a = diag(ell_a^2),
    y_a = h_a(x~) + eps_a,  eps_a ~ N(0, sn2_a).

Shapes: X (n, E) training inputs, Y (n, D) targets; hyperparameters log_ell (D, E), log_sf2 (D,),
log_sn2 (D,). ``fit`` maximizes the marginal likelihood (scipy L-BFGS-B, torch gradients, box
bounds relative to the data's scale). ``moment_match`` gives the exact mean, covariance and
input-output covariance of the GP prediction at a Gaussian input x~ ~ N(mu, Sigma) (PILCO
eqs. 10-11 and 14-17 of the ICML paper / thesis eqs. 2.34-2.55). ``expected_saturating_cost``
is the closed form of E[1 - exp(-1/2 (x - z)^T W (x - z))] under x ~ N(m, S).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from scipy.optimize import minimize

__all__ = ["GPHyper", "GP", "se_ard", "neg_log_marginal_likelihood", "fit_hyperparameters",
           "moment_match", "expected_saturating_cost", "saturating_cost"]

DTYPE = torch.float64
JITTER = 1e-8  # relative to sf2, added to K's diagonal


def _t(a) -> torch.Tensor:
    return a if isinstance(a, torch.Tensor) else torch.as_tensor(np.asarray(a, dtype=np.float64), dtype=DTYPE)


@dataclass
class GPHyper:
    """Hyperparameters of D independent SE-ARD GPs: log_ell (D, E), log_sf2 (D,), log_sn2 (D,)."""

    log_ell: np.ndarray
    log_sf2: np.ndarray
    log_sn2: np.ndarray

    def __post_init__(self):
        self.log_ell = np.atleast_2d(np.asarray(self.log_ell, dtype=np.float64))
        self.log_sf2 = np.atleast_1d(np.asarray(self.log_sf2, dtype=np.float64))
        self.log_sn2 = np.atleast_1d(np.asarray(self.log_sn2, dtype=np.float64))
        D = self.log_ell.shape[0]
        if self.log_sf2.shape != (D,) or self.log_sn2.shape != (D,):
            raise ValueError(f"GPHyper: log_ell {self.log_ell.shape}, log_sf2 {self.log_sf2.shape} and "
                             f"log_sn2 {self.log_sn2.shape} disagree on the number of outputs")

    def state_dict(self) -> dict:
        return {"log_ell": self.log_ell, "log_sf2": self.log_sf2, "log_sn2": self.log_sn2}


def se_ard(X1: torch.Tensor, X2: torch.Tensor, log_ell: torch.Tensor, log_sf2: torch.Tensor) -> torch.Tensor:
    """SE-ARD kernel matrices (D, n1, n2) for X1 (n1, E), X2 (n2, E), log_ell (D, E), log_sf2 (D,)."""
    ell = torch.exp(log_ell)[:, None, :]
    A, B = X1[None] / ell, X2[None] / ell
    d2 = (A * A).sum(-1)[:, :, None] + (B * B).sum(-1)[:, None, :] - 2 * A @ B.transpose(-1, -2)
    return torch.exp(log_sf2)[:, None, None] * torch.exp(-0.5 * d2.clamp_min(0.0))


def neg_log_marginal_likelihood(X, Y, log_ell, log_sf2, log_sn2) -> torch.Tensor:
    """Sum over outputs of -log p(y_a | X) (D,) for X (n, E), Y (n, D) (GPML eq. 2.30)."""
    X, Y = _t(X), _t(Y)
    n = X.shape[0]
    K = se_ard(X, X, log_ell, log_sf2)
    eye = torch.eye(n, dtype=DTYPE)
    K = K + (torch.exp(log_sn2) + JITTER * torch.exp(log_sf2))[:, None, None] * eye
    L = torch.linalg.cholesky(K)
    y = Y.T[:, :, None]
    alpha = torch.cholesky_solve(y, L)
    return (0.5 * (y * alpha).sum((1, 2)) + torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1)
            + 0.5 * n * math.log(2 * math.pi))


def _bounds(X: np.ndarray, Y: np.ndarray):
    """Box bounds and the initial point of (log_ell, log_sf2, log_sn2) from the data's scales.

    ell_d in [1e-2, 1e3] x std(x_d); sf2 in [1e-4, 1e2] x var(y_a); sn2 in [1e-6, 1] x var(y_a)
    (the noise floor keeps K well conditioned: sf2 / sn2 <= 1e8). Start: ell = std, sf2 = var,
    sn2 = 1e-2 var.
    """
    sx = np.maximum(X.std(axis=0), 1e-6)
    vy = np.maximum(Y.var(axis=0), 1e-12)
    D, E = Y.shape[1], X.shape[1]
    lo = np.concatenate([np.tile(np.log(sx * 1e-2), D), np.log(vy * 1e-4), np.log(vy * 1e-6)])
    hi = np.concatenate([np.tile(np.log(sx * 1e3), D), np.log(vy * 1e2), np.log(vy)])
    x0 = np.concatenate([np.tile(np.log(sx), D), np.log(vy), np.log(vy * 1e-2)])
    assert x0.size == D * E + 2 * D
    return x0, list(zip(lo, hi))


def fit_hyperparameters(X, Y, maxiter: int = 100) -> tuple[GPHyper, float]:
    """Maximum marginal likelihood SE-ARD hyperparameters for D outputs at once.

    X (n, E), Y (n, D). scipy L-BFGS-B on the sum of the D negative log marginal likelihoods
    (independent parameters, so this is D separate fits) with torch gradients, within the box
    of ``_bounds``. Returns (GPHyper, final total NLML).
    """
    X = np.asarray(X, dtype=np.float64)
    Y = np.asarray(Y, dtype=np.float64)
    if X.ndim != 2 or Y.ndim != 2 or X.shape[0] != Y.shape[0] or X.shape[0] < 2:
        raise ValueError(f"fit_hyperparameters: need X (n, E), Y (n, D) with n >= 2, got {X.shape}, {Y.shape}")
    if int(maxiter) < 1:
        raise ValueError(f"fit_hyperparameters: maxiter must be >= 1, got {maxiter}")
    n, E = X.shape
    D = Y.shape[1]
    Xt, Yt = _t(X), _t(Y)
    x0, bounds = _bounds(X, Y)

    def split(th):
        return th[: D * E].reshape(D, E), th[D * E: D * E + D], th[D * E + D:]

    def fun(theta):
        th = torch.tensor(theta, dtype=DTYPE, requires_grad=True)
        try:
            f = neg_log_marginal_likelihood(Xt, Yt, *split(th)).sum()
        except torch.linalg.LinAlgError:  # not PD at this trial point: push the line search back
            return 1e25, np.zeros_like(theta)
        f.backward()
        return float(f.detach()), th.grad.numpy().copy()

    res = minimize(fun, x0, jac=True, method="L-BFGS-B", bounds=bounds, options={"maxiter": int(maxiter)})
    le, ls, ln = split(res.x)
    return GPHyper(le, ls, ln), float(res.fun)


class GP:
    """The posterior of D independent SE-ARD GPs given (X (n, E), Y (n, D)) and hyperparameters.

    Precomputes iK (D, n, n) = (K_a + sn2_a I)^-1 and beta (D, n) = iK_a y_a (torch float64).
    """

    def __init__(self, X, Y, hyp: GPHyper):
        self.X, self.Y = _t(X), _t(Y)
        n, E = self.X.shape
        if self.Y.shape[0] != n or hyp.log_ell.shape != (self.Y.shape[1], E):
            raise ValueError(f"GP: X {tuple(self.X.shape)}, Y {tuple(self.Y.shape)} and log_ell "
                             f"{hyp.log_ell.shape} do not fit together")
        self.hyp = hyp
        self.log_ell, self.log_sf2, self.log_sn2 = _t(hyp.log_ell), _t(hyp.log_sf2), _t(hyp.log_sn2)
        self.sf2, self.sn2 = torch.exp(self.log_sf2), torch.exp(self.log_sn2)
        K = se_ard(self.X, self.X, self.log_ell, self.log_sf2)
        K = K + (self.sn2 + JITTER * self.sf2)[:, None, None] * torch.eye(n, dtype=DTYPE)
        L = torch.linalg.cholesky(K)
        self.iK = torch.cholesky_inverse(L)
        self.iK = 0.5 * (self.iK + self.iK.transpose(-1, -2))
        self.beta = torch.cholesky_solve(self.Y.T[:, :, None], L)[..., 0]

    @property
    def D(self) -> int:
        return self.Y.shape[1]

    @property
    def E(self) -> int:
        return self.X.shape[1]

    def predict(self, Xs) -> tuple[torch.Tensor, torch.Tensor]:
        """Posterior mean (m, D) and latent variance (m, D) of h at test inputs Xs (m, E)."""
        Xs = _t(Xs)
        Ks = se_ard(Xs, self.X, self.log_ell, self.log_sf2)  # (D, m, n)
        mean = (Ks @ self.beta[:, :, None])[..., 0].T
        var = self.sf2[:, None] - torch.einsum("ami,aij,amj->am", Ks, self.iK, Ks)
        return mean, var.T


def moment_match(gp: GP, mu: torch.Tensor, Sigma: torch.Tensor, noise: bool = True, keep: bool = False):
    """Exact moments of the GP prediction y = h(x~) (+ eps) at a Gaussian input x~ ~ N(mu, Sigma).

    mu (E,), Sigma (E, E). Returns M (D,) = E[y], S (D, D) = Cov[y] (with the noise variances sn2
    on the diagonal when ``noise``) and C (E, D) = Cov[x~, y]. Equations (thesis 2.34-2.55), with
    nu_i = x_i - mu, beta_a = (K_a + sn2_a I)^-1 y_a:
      q_ai = sf2_a |Sigma Lambda_a^-1 + I|^-1/2 exp(-1/2 nu_i^T (Sigma + Lambda_a)^-1 nu_i),
      M_a = beta_a^T q_a,  C_a = Sigma (Sigma + Lambda_a)^-1 sum_i beta_ai q_ai nu_i,
      R_ab = Sigma (Lambda_a^-1 + Lambda_b^-1) + I,  z_ij = Lambda_a^-1 nu_i + Lambda_b^-1 nu_j,
      Q_ab,ij = k_a(x_i, mu) k_b(x_j, mu) |R_ab|^-1/2 exp(1/2 z_ij^T R_ab^-1 Sigma z_ij),
      S_ab = beta_a^T Q_ab beta_b - M_a M_b + delta_ab (sf2_a - tr(iK_a Q_aa)).
    Differentiable in mu and Sigma (torch autograd). ``keep``: the (p, n, n) matrices Q_ab of the
    covariance are kept for the backward pass instead of formed again (for a graph that is
    recomputed step by step under checkpointing, where only one step's are alive at a time).
    """
    X, E, D = gp.X, gp.E, gp.D
    eye = torch.eye(E, dtype=DTYPE)
    nu = X - mu  # (n, E)
    iL = torch.exp(-gp.log_ell)  # (D, E) = 1 / ell
    iL2 = iL * iL
    # mean and input-output covariance
    nut = nu[None] * iL[:, None, :]  # (D, n, E)
    B = iL[:, :, None] * Sigma[None] * iL[:, None, :] + eye  # (D, E, E)
    t = torch.linalg.solve(B, nut.transpose(-1, -2)).transpose(-1, -2)  # (D, n, E)
    l = torch.exp(-0.5 * (nut * t).sum(-1))  # (D, n)
    c = gp.sf2 / torch.sqrt(torch.linalg.det(B))
    q = c[:, None] * l
    bq = gp.beta * q  # (D, n)
    M = bq.sum(-1)
    C = (Sigma @ (bq[:, :, None] * t * iL[:, None, :]).sum(1).T)  # (E, D)
    # covariance, over the pairs a <= b only (S is symmetric); the exponent of Q_ab,ij is
    # u_i + v_j + zeta_a,i^T P zeta_b,j, formed by one batched matmul of augmented factors
    ia, ib = _pairs(D)
    zeta = nu[None] * iL2[:, None, :]  # (D, n, E) = Lambda_a^-1 nu_i
    logk = gp.log_sf2[:, None] - 0.5 * (nu[None] * zeta).sum(-1)  # (D, n): log k_a(x_i, mu)
    R = Sigma[None] * (iL2[ia] + iL2[ib])[:, None, :] + eye  # (p, E, E)
    P = torch.linalg.solve(R, Sigma.expand(len(ia), E, E))
    P = 0.5 * (P + P.transpose(-1, -2))  # R^-1 Sigma is symmetric
    za, zb = zeta[ia], zeta[ib]  # (p, n, E)
    zP = za @ P  # (p, n, E)
    u = logk[ia] + 0.5 * (zP * za).sum(-1) - 0.5 * torch.linalg.slogdet(R)[1][:, None]  # (p, n)
    v = logk[ib] + 0.5 * ((zb @ P) * zb).sum(-1)  # (p, n)
    one = torch.ones_like(u)[..., None]
    A = torch.cat([zP, u[..., None], one], -1)  # (p, n, E + 2)
    Bm = torch.cat([zb, one, v[..., None]], -1)
    # beta_a^T Q_ab beta_b (p,) and tr(iK_a Q_aa) (D,), Q = exp(A Bm^T), without keeping Q
    EHH, tr = _QuadraticForms.apply(A, Bm, gp.beta[ia], gp.beta[ib], gp.iK, _diagonal_pairs(D), keep)
    upper = torch.zeros(D, D, dtype=DTYPE)
    upper[ia, ib] = EHH
    S = upper + upper.T - torch.diag(torch.diagonal(upper))
    S = S - torch.outer(M, M) + torch.diag(gp.sf2 - tr)
    if noise:
        S = S + torch.diag(gp.sn2)
    S = 0.5 * (S + S.T)
    return M, S, C


class _QuadraticForms(torch.autograd.Function):
    """(E (p,), tr (D,)) with E_p = ba_p^T Q_p bb_p and tr_a = sum(iK_a * Q_{d_a}), where
    Q_p = exp(A_p Bm_p^T) (n, n) for A, Bm (p, n, r), ba, bb (p, n), iK (D, n, n) and d (D,) the
    indices of the pairs (a, a). The moment matching's O(p n^2) part. With ``keep`` the forward
    pass keeps Q for the backward pass (under per-step checkpointing only one step's Q is alive:
    10% less time than forming it again); without it the (p, n, n) Q is formed again in the
    backward pass instead of being kept. The gradients need no other (p, n, n) array: with
    g_p = gE_p ba_p, dA_p = g_p * (Q_p (bb_p * Bm_p)), dBm_p = bb_p * (Q_p^T (g_p * A_p)), plus for
    the pairs (a, a) the terms of G_a = gtr_a iK_a * Q: dA += G_a Bm, dBm += G_a^T A. ba, bb and
    iK are constants of the GP (no gradient). First derivatives only."""

    @staticmethod
    def forward(ctx, A, Bm, ba, bb, iK, d, keep=False):
        Q = torch.bmm(A, Bm.transpose(1, 2)).exp_()
        E = (ba * torch.bmm(Q, bb[..., None])[..., 0]).sum(-1)
        tr = (iK * Q[d]).sum((-1, -2))
        ctx.save_for_backward(A, Bm, ba, bb, iK, d, *((Q,) if keep else ()))
        return E, tr

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, gE, gtr):
        A, Bm, ba, bb, iK, d, *kept = ctx.saved_tensors
        Q = kept[0] if kept else torch.bmm(A, Bm.transpose(1, 2)).exp_()
        g = gE[:, None] * ba
        dA = g[..., None] * torch.bmm(Q, bb[..., None] * Bm)
        dB = bb[..., None] * torch.bmm(Q.transpose(1, 2), g[..., None] * A)
        G = Q[d].mul_(gtr[:, None, None] * iK)  # (D, n, n), a copy (advanced indexing)
        dA[d] += torch.bmm(G, Bm[d])
        dB[d] += torch.bmm(G.transpose(1, 2), A[d])
        return dA, dB, None, None, None, None, None


_PAIRS: dict = {}
_DIAG: dict = {}


def _diagonal_pairs(D: int) -> torch.Tensor:
    """Positions of the pairs (a, a), a = 0..D-1, in ``_pairs(D)``' order."""
    if D not in _DIAG:
        ia, ib = _pairs(D)
        _DIAG[D] = torch.nonzero(ia == ib)[:, 0]
    return _DIAG[D]


def _pairs(D: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Index pairs (a, b), a <= b, of D outputs (row-major upper triangle)."""
    if D not in _PAIRS:
        ia, ib = torch.triu_indices(D, D)
        _PAIRS[D] = (ia, ib)
    return _PAIRS[D]


def saturating_cost(X, target, W) -> np.ndarray:
    """c(x) = 1 - exp(-1/2 (x - z)^T W (x - z)) for states X (..., dX), target z (dX,), W (dX, dX)."""
    e = np.asarray(X, dtype=np.float64) - np.asarray(target, dtype=np.float64)
    return 1.0 - np.exp(-0.5 * np.einsum("...i,ij,...j->...", e, np.asarray(W), e))


def expected_saturating_cost(m: torch.Tensor, S: torch.Tensor, target: torch.Tensor, W: torch.Tensor):
    """E[c(x)] under x ~ N(m, S) (PILCO eq. 25): 1 - |I + S W|^-1/2 exp(-1/2 e^T W (I + S W)^-1 e),
    e = m - z. m (dX,), S (dX, dX), target (dX,), W (dX, dX) positive semidefinite."""
    n = m.shape[-1]
    A = torch.eye(n, dtype=DTYPE) + S @ W
    e = m - target
    Wt = W @ torch.linalg.inv(A)
    return 1.0 - torch.exp(-0.5 * e @ Wt @ e) / torch.sqrt(torch.linalg.det(A))
