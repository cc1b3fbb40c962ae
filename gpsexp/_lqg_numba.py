"""Numba kernels for the LQG backward and forward recursions (used by :mod:`gpsexp.lqg`).

The recursions are sequential in t, so a numpy per-step loop pays microseconds of call
overhead per small matrix product; these kernels run the whole loop in compiled code.
Large products use ``np.dot`` (BLAS); the small dU x dU Cholesky factorizations and
triangular solves are written out, so a non-PD Quu is reported as a time step, not an
exception. ``cache=True`` keeps the compiled code between processes; fastmath is off.

Shapes: T steps, dX state, dU action, n = dX + dU. All arrays float64, C-contiguous.
"""
from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["backward_kernel", "forward_kernel"]


@njit(cache=True)
def _chol_lower(A, L):
    """Lower Cholesky factor of the symmetric (m, m) A into L. False if A is not PD (or NaN)."""
    m = A.shape[0]
    for j in range(m):
        s = A[j, j]
        for p in range(j):
            s -= L[j, p] * L[j, p]
        if not s > 0.0:  # also catches NaN
            return False
        d = np.sqrt(s)
        L[j, j] = d
        for i in range(j + 1, m):
            s = A[i, j]
            for p in range(j):
                s -= L[i, p] * L[j, p]
            L[i, j] = s / d
        for i in range(j):
            L[i, j] = 0.0
    return True


@njit(cache=True)
def _solve_lower(L, B):
    """B <- L^-1 B in place; L (m, m) lower triangular, B (m, r). Row updates (contiguous)."""
    m, r = B.shape
    for i in range(m):
        for p in range(i):
            a = L[i, p]
            for c in range(r):
                B[i, c] -= a * B[p, c]
        d = 1.0 / L[i, i]
        for c in range(r):
            B[i, c] *= d


@njit(cache=True)
def _solve_lower_t(L, B):
    """B <- L^-T B in place; L (m, m) lower triangular, B (m, r). Row updates (contiguous)."""
    m, r = B.shape
    for i in range(m - 1, -1, -1):
        for p in range(i + 1, m):
            a = L[p, i]
            for c in range(r):
                B[i, c] -= a * B[p, c]
        d = 1.0 / L[i, i]
        for c in range(r):
            B[i, c] *= d


@njit(cache=True)
def _mm(A, B, out):
    """out = A @ B for small dense matrices, plain loops (no BLAS call)."""
    m, r = A.shape
    c = B.shape[1]
    for i in range(m):
        for j in range(c):
            s = 0.0
            for p in range(r):
                s += A[i, p] * B[p, j]
            out[i, j] = s


@njit(cache=True)
def _sandwich(W, y, A, T1, T2, out, inverse):
    """out = A (W diag(y) W^T) A (or diag(1 / y) with ``inverse``); T1, T2 work, all (m, m)."""
    m = W.shape[0]
    for i in range(m):
        for j in range(m):
            s = 0.0
            for p in range(m):
                s += W[i, p] * W[j, p] * (1.0 / y[p] if inverse else y[p])
            T1[i, j] = s
    _mm(A, T1, T2)
    _mm(T2, A, out)


# largest matrix that _eigh decomposes by Jacobi rotations (LAPACK's dsyevd above: numba's
# np.linalg.eigh costs 5-10 us even at 3 x 3 in its wrapper, cyclic Jacobi well under 1 us)
_JACOBI_MAX = 8


@njit(cache=True)
def _eigh(A, g, V, B):
    """Symmetric eigen-decomposition A = V diag(g) V^T of the (m, m) A (g (m,), V (m, m) out; B
    (m, m) work; A is not modified). m <= _JACOBI_MAX: cyclic Jacobi rotations (Golub and Van
    Loan 8.5) until the off-diagonal part is below 1e-16 of the diagonal in norm; larger: LAPACK.
    The eigenvalues are not sorted."""
    m = A.shape[0]
    if m > _JACOBI_MAX:
        gg, VV = np.linalg.eigh(A)
        g[:] = gg
        V[:, :] = VV
        return
    for i in range(m):
        for j in range(m):
            B[i, j] = 0.5 * (A[i, j] + A[j, i])
            V[i, j] = 1.0 if i == j else 0.0
    for _ in range(60):
        off = 0.0
        dia = 0.0
        for p in range(m):
            dia += B[p, p] * B[p, p]
            for q in range(p + 1, m):
                off += B[p, q] * B[p, q]
        if off <= 1e-32 * dia:
            break
        for p in range(m - 1):
            for q in range(p + 1, m):
                apq = B[p, q]
                if apq == 0.0:
                    continue
                tau = (B[q, q] - B[p, p]) / (2.0 * apq)
                t = 1.0 / (abs(tau) + np.sqrt(1.0 + tau * tau))
                if tau < 0.0:
                    t = -t
                c = 1.0 / np.sqrt(1.0 + t * t)
                s = t * c
                for k in range(m):  # B <- B J
                    bp, bq = B[k, p], B[k, q]
                    B[k, p] = c * bp - s * bq
                    B[k, q] = s * bp + c * bq
                for k in range(m):  # B <- J^T B
                    bp, bq = B[p, k], B[q, k]
                    B[p, k] = c * bp - s * bq
                    B[q, k] = s * bp + c * bq
                for k in range(m):  # V <- V J
                    vp, vq = V[k, p], V[k, q]
                    V[k, p] = c * vp - s * vq
                    V[k, q] = s * vp + c * vq
    for i in range(m):
        g[i] = B[i, i]


@njit(cache=True)
def _add_policy_quadratic(Q, q, w, P, Kp, kp, dX, PK, Pk):
    """Q, q += w * quadratic of 1/2 (u - Kp x - kp)^T P (u - Kp x - kp) in z = [x; u] (in place).

    Q_uu += w P, Q_ux += -w P Kp (and its transpose), Q_xx += w Kp^T P Kp (symmetrized),
    q_u += -w P kp, q_x += w Kp^T P kp.  PK (dU, dX), Pk (dU,): work arrays.
    """
    _mm(P, Kp, PK)
    dU = P.shape[0]
    for i in range(dU):
        s = 0.0
        for j in range(dU):
            s += P[i, j] * kp[j]
        Pk[i] = s
    for i in range(dU):
        q[dX + i] -= w * Pk[i]
        for j in range(dU):
            Q[dX + i, dX + j] += w * P[i, j]
        for j in range(dX):
            Q[dX + i, j] -= w * PK[i, j]
            Q[j, dX + i] -= w * PK[i, j]
    for i in range(dX):
        s = 0.0
        for p in range(dU):
            s += Kp[p, i] * Pk[p]
        q[i] += w * s
        for j in range(i, dX):
            a = 0.0
            b = 0.0
            for p in range(dU):
                a += Kp[p, i] * PK[p, j]
                b += Kp[p, j] * PK[p, i]
            s = w * 0.5 * (a + b)
            Q[i, j] += s
            if j != i:
                Q[j, i] += s


@njit(cache=True)
def _spd_inverse(A):
    """Inverse of the symmetric positive definite A (symmetrized)."""
    B = np.linalg.inv(A)
    return 0.5 * (B + B.T)


# paper_cov's work arrays: slots of one (_PAPER_SLOTS, dU, max(dU, dX + 1)) array, allocated
# once per backward pass (per-step allocations and numba's BLAS wrappers cost more than the
# dU x dU arithmetic: 25 of the 30 us of a step at dU = 3, dX = 6)
_PAPER_SLOTS = 23


@njit(cache=True)
def _paper_workspace(dX, dU):
    """:func:`paper_workspace` inside the kernels (compiled code only: a cached numba function
    that returns an array to Python can lose its dtype descriptor on a cache load, numba #6130)."""
    return np.empty((_PAPER_SLOTS, dU, max(dU, dX + 1)))


def paper_workspace(dX: int, dU: int) -> np.ndarray:
    """Work array for :func:`paper_cov_ws` at these dimensions (from Python: the Python body of
    the compiled ``_paper_workspace``)."""
    return _paper_workspace.py_func(dX, dU)


@njit(cache=True)
def paper_cov(Q, q, dX, w, Kp, kp, Sp, mux, Sx, n_inner, tol, C, Pc, warm=False):
    """Appendix A's controller covariance at one step (policy term KL(pi || p)); C (dU, dU) and
    its inverse Pc out (with ``warm``, also in: the iteration starts from them instead of Quu^-1).

    Q (n, n), q (n,): the step's Q-function; w = lambda_t / eta; policy linearization
    N(Kp x + kp, Sp); x_t ~ N(mux, Sx). For a fixed C the mean u(x) = K x + k minimizes
    Q(x, u) + w/2 (u - Kp x - kp)^T C^-1 (.); for fixed means C is stationary for
    1/2 tr(Quu C) - 1/2 (1 - w) log|C| + w/2 tr(C^-1 M), M = Sp + E_x[(u(x) - Kp x - kp)(.)^T]:
    C Quu C - (1 - w) C - w M = 0, so C = A^-1 Y A^-1 with A = Quu^(1/2),
    Y = (1-w)/2 I + (((1-w)/2)^2 I + w A M A)^(1/2). The two conditions are iterated from
    C = Quu^-1, or from the given C (``warm``: a previous pass's solution at this step), at most
    n_inner times, until the relative change of C is below tol.
    y is formed without cancellation (for w > 1, h < 0: y = w g / (s - h), s = sqrt(h^2 + w g)),
    and C^-1 = A W diag(1/y) W^T A from the same factors, so no matrix is inverted.
    Returns False if Quu is not positive definite (the objective is then unbounded below) or if
    some y is not positive in floating point (C numerically singular: eta is then raised).
    """
    return paper_cov_ws(Q, q, dX, w, Kp, kp, Sp, mux, Sx, n_inner, tol, C, Pc, warm,
                        _paper_workspace(dX, Q.shape[0] - dX))


@njit(cache=True)
def paper_cov_ws(Q, q, dX, w, Kp, kp, Sp, mux, Sx, n_inner, tol, C, Pc, warm, ws):
    """:func:`paper_cov` with its work arrays in ``ws`` (from :func:`paper_workspace`): no
    allocation and no BLAS call per step."""
    n = Q.shape[0]
    dU = n - dX
    Quu, E, work, A, Ainv = ws[0, :dU, :dU], ws[1, :dU, :dU], ws[2, :dU, :dU], ws[3, :dU, :dU], ws[4, :dU, :dU]
    P, H, L, W, M = ws[5, :dU, :dU], ws[6, :dU, :dU], ws[7, :dU, :dU], ws[8, :dU, :dU], ws[9, :dU, :dU]
    T1, G, Cn, Pn = ws[10, :dU, :dU], ws[11, :dU, :dU], ws[12, :dU, :dU], ws[13, :dU, :dU]
    S, PK, D, DS = ws[14, :dU, :dX + 1], ws[15, :dU, :dX], ws[16, :dU, :dX], ws[17, :dU, :dX]
    lam, sq, g, y, d = ws[18, 0, :dU], ws[19, 0, :dU], ws[20, 0, :dU], ws[21, 0, :dU], ws[22, 0, :dU]
    for i in range(dU):
        for j in range(dU):
            Quu[i, j] = Q[dX + i, dX + j]
    _eigh(Quu, lam, E, work)
    if not lam.min() > 0.0:
        return False
    for i in range(dU):
        sq[i] = np.sqrt(lam[i])
    # A = Quu^(1/2), Ainv = Quu^(-1/2) and (unless warm) C = Quu^-1, from the eigenvectors
    for i in range(dU):
        for j in range(dU):
            a = 0.0
            b = 0.0
            c_ = 0.0
            for p in range(dU):
                e = E[i, p] * E[j, p]
                a += e * sq[p]
                b += e / sq[p]
                c_ += e / lam[p]
            A[i, j] = a
            Ainv[i, j] = b
            if not warm:
                C[i, j] = c_
    for i in range(dU):  # C^-1: the given Pc (warm), else Quu (symmetrized)
        for j in range(dU):
            P[i, j] = Pc[i, j] if warm else 0.5 * (Quu[i, j] + Quu[j, i])
    h = 0.5 * (1.0 - w)  # (L needs no clearing: _chol_lower writes every entry)
    for _ in range(n_inner):
        # [K | k] = -H^-1 [Qux - w P Kp | qu - w P kp], H = Quu + w P (positive definite: a
        # Cholesky solve)
        _mm(P, Kp, PK)
        for i in range(dU):
            pk = 0.0
            for j in range(dU):
                H[i, j] = Quu[i, j] + w * P[i, j]
                pk += P[i, j] * kp[j]
            for j in range(dX):
                S[i, j] = Q[dX + i, j] - w * PK[i, j]
            S[i, dX] = q[dX + i] - w * pk
        if not _chol_lower(H, L):
            return False
        _solve_lower(L, S)
        _solve_lower_t(L, S)
        # D = K - Kp, d = D mux + k - kp, M = Sp + D Sx D^T + d d^T
        for i in range(dU):
            s_ = -S[i, dX] - kp[i]
            for j in range(dX):
                D[i, j] = -S[i, j] - Kp[i, j]
                s_ += D[i, j] * mux[j]
            d[i] = s_
        _mm(D, Sx, DS)
        for i in range(dU):
            for j in range(dU):
                s_ = Sp[i, j] + d[i] * d[j]
                for p in range(dX):
                    s_ += DS[i, p] * D[j, p]
                M[i, j] = s_
        _mm(A, M, T1)
        _mm(T1, A, G)
        _eigh(G, g, W, work)
        for i in range(dU):
            wg = w * max(g[i], 0.0)
            sq_ = np.sqrt(h * h + wg)
            y[i] = h + sq_ if h >= 0.0 else wg / (sq_ - h)
        if not y.min() > 0.0:
            return False
        # C = A^-1 (W diag(y) W^T) A^-1, C^-1 = A (W diag(1/y) W^T) A, both symmetrized
        _sandwich(W, y, Ainv, T1, G, Cn, False)
        _sandwich(W, y, A, T1, G, Pn, True)
        num = 0.0
        den = 0.0
        for i in range(dU):
            for j in range(dU):
                c_ = 0.5 * (Cn[i, j] + Cn[j, i])
                num += (c_ - C[i, j]) ** 2
                den += C[i, j] ** 2
                Cn[i, j] = c_
        for i in range(dU):
            for j in range(dU):
                C[i, j] = Cn[i, j]
                P[i, j] = 0.5 * (Pn[i, j] + Pn[j, i])
        if num <= tol * tol * den:
            break
    for i in range(dU):
        for j in range(dU):
            Pc[i, j] = P[i, j]
    return True


@njit(cache=True)
def backward_kernel(Fm, fv, Cm, cv, scale, Mp, vp, lam, pK, pk, pS, pmu, psigma, form, n_inner,
                    tol, Cw, Pw, warm, K, k, cov, chol, Vxx, Vx):
    """Max-entropy LQG backward pass, eq. (1). Returns -1, or the first (largest) t with Quu_t not PD.

    Cost at step t: scale * (Cm_t, cv_t) + (Mp_t, vp_t); pass Mp, vp with a leading dimension
    of 0 for no additive term, or as the u-block only, (T, dU, dU) and (T, dU) (trajopt passes
    prev's -log p(u|x) in its feedback coordinates, which has nothing else, and scale = 1/eta).
    Policy term (Appendix A; lam with a leading dimension of 0 for none): at steps with
    w = scale * lam_t > 0 the objective gains w KL between the policy linearization
    N(pK_t x + pk_t, pS_t) and the controller. form 0 (the paper's KL(pi || p)): the covariance
    from :func:`paper_cov` (x_t ~ N(pmu_t[:dX], psigma_t[:dX, :dX]), the marginals of a previous
    forward pass) and the mean from Q + w/2 (u - pK x - pk)^T C^-1 (.), with Cw, Pw (T, dU, dU)
    receiving each step's C and C^-1 (and, if ``warm``, holding where its fixed point starts:
    the previous pass's; leading dimension 0: neither); form 1 (the reference's
    KL(p || pi)): the max-entropy solution of (Q - w log pi) / (1 + w), value times (1 + w).
    Inputs Fm (T-1, dX, n), fv (T-1, dX), Cm (T, n, n), cv (T, n), Mp (T|0, n|dU, n|dU), vp (T|0, n|dU).
    Outputs (filled for t >= the returned step only): K (T, dU, dX), k (T, dU),
    cov = Quu^-1 (T, dU, dU), chol = its lower factor, Vxx (T, dX, dX), Vx (T, dX) (or both with
    a leading dimension of 0: the value function is not kept).
    With Y = L^-1 Qux and y = L^-1 qu (Quu = L L^T): K = -L^-T Y, k = -L^-T y,
    V = Qxx + Qxu K = Qxx - Y^T Y, v = qx + Qxu k = qx - Y^T y.
    """
    T, n = cv.shape
    dX = Fm.shape[1]
    keep_value = Vxx.shape[0] > 0  # Vxx, Vx with a leading dimension of 0: not stored
    dU = n - dX
    add = Mp.shape[0] > 0
    off = n - Mp.shape[1] if add else 0  # where the additive term starts: 0 ([x, u]) or dX (u only)
    V = np.zeros((dX, dX))
    v = np.zeros(dX)
    W = np.empty((dX, n))
    YtY = np.empty((dX, dX))
    yv = np.empty(dX)
    Q = np.empty((n, n))
    q = np.empty(n)
    Quu = np.empty((dU, dU))
    Cp = np.empty((dU, dU))
    Pp = np.empty((dU, dU))
    pol = lam.shape[0] > 0
    L = np.zeros((dU, dU))
    Linv = np.empty((dU, dU))
    # the policy term's work arrays (allocated once, not per step)
    PKw = np.empty((dU, dX))
    Pkw = np.empty(dU)
    ws = _paper_workspace(dX, dU)
    Y = np.empty((dU, dX))
    y = np.empty((dU, 1))
    Kt = np.empty((dU, dX))
    kt = np.empty((dU, 1))
    for t in range(T - 1, -1, -1):
        # Q_t = l_t + Fm^T V_{t+1} Fm,  q_t = l_t + Fm^T (V_{t+1} fv + v_{t+1})
        if t < T - 1:
            F = Fm[t]
            np.dot(V, F, W)
            np.dot(F.T, W, Q)
            for i in range(dX):
                s = v[i]
                for j in range(dX):
                    s += V[i, j] * fv[t, j]
                yv[i] = s
            q[:] = 0.0
            for p in range(dX):
                a = yv[p]
                for i in range(n):
                    q[i] += F[p, i] * a
        else:
            Q[:, :] = 0.0
            q[:] = 0.0
        # add the step cost and symmetrize, one pass over the upper triangle
        for i in range(n):
            q[i] += scale * cv[t, i]
            a = add and i >= off
            if a:
                q[i] += vp[t, i - off]
            for j in range(i, n):
                s = 0.5 * (Q[i, j] + Q[j, i] + scale * (Cm[t, i, j] + Cm[t, j, i]))
                if a:  # j >= i >= off
                    s += 0.5 * (Mp[t, i - off, j - off] + Mp[t, j - off, i - off])
                Q[i, j] = s
                Q[j, i] = s
        w = scale * lam[t] if pol else 0.0
        if w > 0.0:
            if form == 0:
                keep = Cw.shape[0] > 0
                if keep and warm:
                    Cp[:, :] = Cw[t]
                    Pp[:, :] = Pw[t]
                # the state marginal x_t ~ N(pmu_t[:dX], psigma_t[:dX, :dX]): views, no copy
                if not paper_cov_ws(Q, q, dX, w, pK[t], pk[t], pS[t], pmu[t, :dX], psigma[t, :dX, :dX],
                                    n_inner, tol, Cp, Pp, keep and warm, ws):
                    return t
                if keep:
                    Cw[t] = Cp
                    Pw[t] = Pp
                _add_policy_quadratic(Q, q, w, Pp, pK[t], pk[t], dX, PKw, Pkw)
            else:
                _add_policy_quadratic(Q, q, w, _spd_inverse(pS[t]), pK[t], pk[t], dX, PKw, Pkw)
                Q /= 1.0 + w
                q /= 1.0 + w
        for i in range(dU):
            for j in range(dU):
                Quu[i, j] = Q[dX + i, dX + j]
        if not _chol_lower(Quu, L):
            return t
        for i in range(dU):
            y[i, 0] = q[dX + i]
            for j in range(dX):
                Y[i, j] = Q[dX + i, j]
        _solve_lower(L, Y)
        _solve_lower(L, y)
        Kt[:, :] = Y
        kt[:, :] = y
        _solve_lower_t(L, Kt)
        _solve_lower_t(L, kt)
        for i in range(dU):
            k[t, i] = -kt[i, 0]
            for j in range(dX):
                K[t, i, j] = -Kt[i, j]
        # cov = Quu^-1 = L^-T L^-1, formed from the factor; then its own lower factor
        Linv[:, :] = 0.0
        for i in range(dU):
            Linv[i, i] = 1.0
        _solve_lower(L, Linv)
        for i in range(dU):
            for j in range(i, dU):
                s = 0.0
                for p in range(j, dU):
                    s += Linv[p, i] * Linv[p, j]
                cov[t, i, j] = s
                cov[t, j, i] = s
        if w > 0.0 and form == 0:
            cov[t] = Cp
        if not _chol_lower(cov[t], chol[t]):
            return t
        # V_t = Qxx - Y^T Y (symmetrized), v_t = qx - Y^T y
        np.dot(Y.T, Y, YtY)
        for i in range(dX):
            s = q[i]
            for p in range(dU):
                s -= Y[p, i] * y[p, 0]
            v[i] = s
            for j in range(i, dX):
                s = 0.5 * (Q[i, j] + Q[j, i]) - 0.5 * (YtY[i, j] + YtY[j, i])
                V[i, j] = s
                V[j, i] = s
        if w > 0.0 and form == 1:
            V *= 1.0 + w
            v *= 1.0 + w
        if keep_value:
            Vxx[t] = V
            Vx[t] = v
    return -1


@njit(cache=True)
def forward_kernel(Fm, fv, dyn_cov, x0mu, x0cov, K, k, cov, mu, sigma):
    """State-action marginals of x ~ dynamics, u ~ N(Kx + k, cov) (Section 2).

    Fm (T-1, dX, n), fv (T-1, dX), dyn_cov (T-1, dX, dX), x0mu (dX,), x0cov (dX, dX),
    K (T, dU, dX), k (T, dU), cov (T, dU, dU); fills mu (T, n) and sigma (T, n, n):
    sigma_t = [[S, S K^T], [K S, K S K^T + cov]], S_{t+1} = Fm sigma_t Fm^T + dyn_cov.
    """
    T, dU, dX = K.shape
    n = dX + dU
    S = np.empty((dX, dX))
    S[:, :] = x0cov
    m = x0mu.copy()
    KS = np.empty((dU, dX))
    KSK = np.empty((dU, dU))
    G = np.empty((dX, n))
    for t in range(T):
        Kt = K[t]
        St = sigma[t]
        np.dot(Kt, S, KS)
        np.dot(KS, Kt.T, KSK)
        for i in range(dX):
            mu[t, i] = m[i]
            for j in range(dX):
                St[i, j] = S[i, j]
        for i in range(dU):
            s = k[t, i]
            for j in range(dX):
                s += Kt[i, j] * m[j]
                St[dX + i, j] = KS[i, j]
                St[j, dX + i] = KS[i, j]
            mu[t, dX + i] = s
            for j in range(dU):
                St[dX + i, dX + j] = 0.5 * (KSK[i, j] + KSK[j, i]) + cov[t, i, j]
        if t < T - 1:
            F = Fm[t]
            np.dot(F, St, G)
            np.dot(G, F.T, S)
            for i in range(dX):
                s = fv[t, i]
                for j in range(n):
                    s += F[i, j] * mu[t, j]
                m[i] = s
                for j in range(i, dX):
                    s = 0.5 * (S[i, j] + S[j, i])
                    S[i, j] = s + dyn_cov[t, i, j]
                    S[j, i] = s + dyn_cov[t, j, i]
