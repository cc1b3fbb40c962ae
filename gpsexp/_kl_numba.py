"""Numba kernels of the KL step (used by :mod:`gpsexp.lqg` and :mod:`gpsexp.trajopt`): the
per-step KL between two linear-Gaussian controllers, -log p_prev(u|x) as a quadratic, and the
change to and from the previous controller's feedback coordinates (``trajopt._Problem``).

Shapes as in :mod:`gpsexp._lqg_numba`, whose small factorizations they share. All arrays float64,
C-contiguous; ``cache=True``, fastmath off.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from gpsexp._lqg_numba import _solve_lower

__all__ = ["kl_kernel", "neg_log_policy_kernel", "feedback_kernel", "original_kernel"]


@njit(cache=True)
def neg_log_policy_kernel(K, k, chol, M, v, c):
    """-log N(u; Kx + k, L L^T) = 1/2 z^T M z + z^T v + c, z = [x; u], without forming L^-1.

    With A = L^-1 [-K, I] (dU, n) and b = L^-1 k: the residual is L^-1 (u - Kx - k) = A z - b,
    so M = A^T A, v = -A^T b, c = 1/2 b^T b + sum log diag L (+ dU/2 log 2 pi, added by caller).
    K (T, dU, dX), k (T, dU), chol (T, dU, dU) lower; fills M (T, n, n), v (T, n), c (T,).
    """
    T, dU, dX = K.shape
    n = dX + dU
    A = np.empty((dU, n))
    b = np.empty((dU, 1))
    for t in range(T):
        L = chol[t]
        for i in range(dU):
            b[i, 0] = k[t, i]
            for j in range(dX):
                A[i, j] = -K[t, i, j]
            for j in range(dU):
                A[i, dX + j] = 1.0 if i == j else 0.0
        _solve_lower(L, A)
        _solve_lower(L, b)
        np.dot(A.T, A, M[t])
        s = 0.0
        for i in range(dU):
            s += 0.5 * b[i, 0] * b[i, 0] + np.log(L[i, i])
        c[t] = s
        for j in range(n):
            s = 0.0
            for i in range(dU):
                s -= A[i, j] * b[i, 0]
            v[t, j] = s


@njit(cache=True)
def kl_kernel(Kn, kn, Ln, Ko, ko, Lo, mu, sigma, out):
    """Per-step E_{x~N(mu_x, S)}[KL(N(Kn x + kn, Ln Ln^T) || N(Ko x + ko, Lo Lo^T))] into out (T,).

    With B = Lo^-1 (Kn - Ko), d = (Kn - Ko) mu_x + kn - ko, D = Lo^-1 Ln:
    KL_t = 1/2 [|D|_F^2 - dU + 2 sum log(diag Lo / diag Ln) + |Lo^-1 d|^2 + tr(B S B^T)].
    """
    T, dU, dX = Kn.shape
    B = np.empty((dU, dX))
    BS = np.empty((dU, dX))
    D = np.empty((dU, dU))
    d = np.empty((dU, 1))
    for t in range(T):
        for i in range(dU):
            s = kn[t, i] - ko[t, i]
            for j in range(dX):
                a = Kn[t, i, j] - Ko[t, i, j]
                B[i, j] = a
                s += a * mu[t, j]
            d[i, 0] = s
            for j in range(dU):
                D[i, j] = Ln[t, i, j]
        L = Lo[t]
        _solve_lower(L, B)
        _solve_lower(L, d)
        _solve_lower(L, D)
        S = sigma[t]  # its x-block, read in place: BS = B S_xx
        for i in range(dU):
            for j in range(dX):
                BS[i, j] = 0.0
            for p in range(dX):
                a = B[i, p]
                for j in range(dX):
                    BS[i, j] += a * S[p, j]
        acc = -dU
        for i in range(dU):
            acc += 2.0 * (np.log(L[i, i]) - np.log(Ln[t, i, i])) + d[i, 0] * d[i, 0]
            for j in range(dU):
                acc += D[i, j] * D[i, j]
            for j in range(dX):
                acc += BS[i, j] * B[i, j]
        out[t] = max(0.5 * acc, 0.0)


@njit(cache=True)
def feedback_kernel(Fm, Cm, cv, Kp, kp, chol, Fo, Co, co, Mo, vo):
    """The KL step's problem in the previous controller's feedback coordinates z' = (x, v),
    v = u - Kp x, i.e. z = S z' with S = [[I, 0], [Kp, I]], in one pass over t (trajopt._Problem):

    Fo = Fm S = [F_x + F_u Kp, F_u] (T-1, dX, n); Co = S^T Cm S, symmetrized (T, n, n): x-block
    C_xx + C'_xu Kp + Kp^T C_ux with C'_xu = C_xu + Kp^T C_uu, xu-block C'_xu, uu-block C_uu;
    co = S^T cv (T, n); -log prev(u|x) = 1/2 (v - kp)^T P (v - kp) + const has only a v-block,
    given as that block: Mo_t = P_t (T, dU, dU), vo_t = -P_t kp_t (T, dU) with P_t = (L_t L_t^T)^-1
    from the lower factors ``chol`` (T, dU, dU).
    """
    T, dU, dX = Kp.shape
    n = dX + dU
    Cxu = np.empty((dX, dU))
    A = np.empty((dX, dX))
    r = np.empty(dX)
    Linv = np.empty((dU, dU))
    # loops with the inner index contiguous, no BLAS calls or copies: the products are dX x dU x dX
    for t in range(T):
        K = Kp[t]
        if t < Fm.shape[0]:
            F = Fm[t]
            Ft = Fo[t]
            for i in range(dX):
                for j in range(dX):
                    r[j] = 0.0
                for p in range(dU):
                    a = F[i, dX + p]
                    Ft[i, dX + p] = a
                    for j in range(dX):
                        r[j] += a * K[p, j]
                for j in range(dX):
                    Ft[i, j] = F[i, j] + r[j]
        C = Cm[t]
        # C'_xu = C_xu + Kp^T C_uu; A = C_xx + C'_xu Kp + Kp^T C_ux (then symmetrized)
        for i in range(dX):
            for j in range(dU):
                Cxu[i, j] = C[i, dX + j]
            for p in range(dU):
                a = K[p, i]
                for j in range(dU):
                    Cxu[i, j] += a * C[dX + p, dX + j]
            for j in range(dX):
                A[i, j] = C[i, j]
            for p in range(dU):
                a = Cxu[i, p]
                b = K[p, i]
                for j in range(dX):
                    A[i, j] += a * K[p, j] + b * C[dX + p, j]
        Ct = Co[t]
        for i in range(dX):
            for j in range(i, dX):
                s = 0.5 * (A[i, j] + A[j, i])
                Ct[i, j] = s
                Ct[j, i] = s
            for j in range(dU):
                Ct[i, dX + j] = Cxu[i, j]
                Ct[dX + j, i] = Cxu[i, j]
        for i in range(dU):
            for j in range(i, dU):
                s = 0.5 * (C[dX + i, dX + j] + C[dX + j, dX + i])
                Ct[dX + i, dX + j] = s
                Ct[dX + j, dX + i] = s
        for i in range(dX):
            s = cv[t, i]
            for p in range(dU):
                s += K[p, i] * cv[t, dX + p]
            co[t, i] = s
        for j in range(dU):
            co[t, dX + j] = cv[t, dX + j]
        # P = L^-T L^-1 (as the backward kernel forms Quu^-1), vo = -P k
        L = chol[t]
        for i in range(dU):
            for j in range(dU):
                Linv[i, j] = 1.0 if i == j else 0.0
        _solve_lower(L, Linv)
        Mt = Mo[t]
        for i in range(dU):
            for j in range(i, dU):
                s = 0.0
                for p in range(j, dU):
                    s += Linv[p, i] * Linv[p, j]
                Mt[i, j] = s
                Mt[j, i] = s
        for i in range(dU):
            s = 0.0
            for j in range(dU):
                s -= Mt[i, j] * kp[t, j]
            vo[t, i] = s


@njit(cache=True)
def original_kernel(Kp, mu, sigma, mo, so):
    """Marginals in feedback coordinates (x, v), v = u - Kp x, back to (x, u): mo = S mu,
    so = S sigma S^T with S = [[I, 0], [Kp, I]], by blocks: Sigma_xu = Sigma_xx Kp^T + Sigma_xv,
    Sigma_uu = Kp Sigma_xu + Sigma_vx Kp^T + Sigma_vv (symmetrized). mu (T, n), sigma (T, n, n)."""
    T, dU, dX = Kp.shape
    n = dX + dU
    Sxx = np.empty((dX, dX))
    Sxu = np.empty((dX, dU))
    KS = np.empty((dU, dU))
    Kt = np.empty((dX, dU))
    for t in range(T):
        K = Kp[t]
        s = sigma[t]
        for i in range(dX):
            mo[t, i] = mu[t, i]
        for i in range(dU):
            a = mu[t, dX + i]
            for j in range(dX):
                a += K[i, j] * mu[t, j]
            mo[t, dX + i] = a
        for i in range(dX):
            for j in range(dX):
                Sxx[i, j] = s[i, j]
            for j in range(dU):
                Kt[i, j] = K[j, i]
        np.dot(Sxx, Kt, Sxu)
        for i in range(dX):
            for j in range(dU):
                Sxu[i, j] += s[i, dX + j]
        np.dot(K, Sxu, KS)
        o = so[t]
        for i in range(dX):
            for j in range(dX):
                o[i, j] = s[i, j]
            for j in range(dU):
                o[i, dX + j] = Sxu[i, j]
                o[dX + j, i] = Sxu[i, j]
        for i in range(dU):
            for j in range(i, dU):
                a = KS[i, j] + s[dX + i, dX + j]
                b = KS[j, i] + s[dX + j, dX + i]
                for p in range(dX):
                    a += s[dX + i, p] * K[j, p]
                    b += s[dX + j, p] * K[i, p]
                v = 0.5 * (a + b)
                o[dX + i, dX + j] = v
                o[dX + j, dX + i] = v
