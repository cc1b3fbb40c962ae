"""Per-step linear-Gaussian dynamics fits with and without the GMM prior (paper Sec. 3.2)."""
import numpy as np
import pytest


from gpsexp import dynamics
from gpsexp.dynamics import NIW, GMMPrior


def _random_lg_system(rng, T=6, dX=4, dU=2):
    A = rng.normal(scale=0.4, size=(T - 1, dX, dX)) + np.eye(dX)
    B = rng.normal(size=(T - 1, dX, dU))
    Fm = np.concatenate([A, B], axis=2)
    fv = rng.normal(size=(T - 1, dX))
    G = rng.normal(scale=0.3, size=(T - 1, dX, dX))
    cov = G @ np.swapaxes(G, 1, 2) + 0.05 * np.eye(dX)
    return Fm, fv, cov


def _sample_lg(rng, Fm, fv, cov, N, dU):
    Tm1, dX, _ = Fm.shape
    X = np.empty((N, Tm1 + 1, dX))
    U = rng.normal(size=(N, Tm1 + 1, dU))
    X[:, 0] = rng.normal(size=(N, dX)) + 1.0
    L = np.linalg.cholesky(cov)
    for t in range(Tm1):
        Z = np.concatenate([X[:, t], U[:, t]], axis=1)
        X[:, t + 1] = Z @ Fm[t].T + fv[t] + rng.normal(size=(N, dX)) @ L[t].T
    return X, U


def test_recovers_known_lg_system_at_root_n_rate():
    rng = np.random.default_rng(0)
    Fm, fv, cov = _random_lg_system(rng)
    errs = []
    for N in (400, 6400):
        X, U = _sample_lg(rng, Fm, fv, cov, N, 2)
        d = dynamics.fit(X, U)
        errs.append([np.abs(d.Fm - Fm).max(), np.abs(d.fv - fv).max(), np.abs(d.cov - cov).max()])
        assert d.x0mu.shape == (4,) and d.x0cov.shape == (4, 4)
    errs = np.array(errs)
    assert np.all(errs[1] < 0.05)
    ratio = errs[0] / errs[1]  # 16x the samples: errors shrink about 4x
    assert np.all((ratio > 2.0) & (ratio < 8.0)), ratio


def _ols(inp, out):
    """Maximum likelihood linear-Gaussian fit by ordinary least squares (numpy.linalg.lstsq) of
    out (N, b) on [inp, 1] (N, a+1): F (b, a), f (b,), residual covariance / N (b, b)."""
    Z = np.concatenate([inp, np.ones((inp.shape[0], 1))], axis=1)
    W = np.linalg.lstsq(Z, out, rcond=None)[0]
    R = out - Z @ W
    return W[:-1].T, W[-1], R.T @ R / inp.shape[0]


def _steps(X, U):
    """Per-step regression data: inputs (T-1, N, dX+dU), outputs (T-1, N, dX)."""
    inp = np.concatenate([X[:, :-1], U[:, :-1]], axis=2).transpose(1, 0, 2)
    return inp, X[:, 1:].transpose(1, 0, 2)


def test_no_prior_fit_is_ordinary_least_squares():
    """Without a prior or regularization the conditioned Gaussian is the ML fit: OLS of x_{t+1}
    on [x_t, u_t, 1], with the biased (1/N) residual covariance."""
    rng = np.random.default_rng(5)
    Fm, fv, cov = _random_lg_system(rng, T=6, dX=4, dU=2)
    X, U = _sample_lg(rng, Fm, fv, cov, 10, 2)  # N = 10 > dX + dU + 1: OLS is unique
    d = dynamics.fit(X, U, regularization=0.0)
    inp, out = _steps(X, U)
    for t in range(5):
        F, f, C = _ols(inp[t], out[t])
        np.testing.assert_allclose(d.Fm[t], F, rtol=1e-8, atol=1e-9)
        np.testing.assert_allclose(d.fv[t], f, rtol=1e-8, atol=1e-9)
        np.testing.assert_allclose(d.cov[t], C, rtol=1e-7, atol=1e-10)


def test_no_prior_fewer_samples_than_dims_is_regularized():
    """N = 4 < dX + dU = 9: the input covariance is singular, the ridge regularization makes the
    fit well defined: finite, PSD noise, a gain that ignores the directions the data do not span
    (-> the minimum-norm least-squares gain as the ridge -> 0), bounded by the true gain, passing through the data's mean, and predicting
    unseen transitions better than their mean does."""
    rng = np.random.default_rng(1)
    Fm, fv, cov = _random_lg_system(rng, T=5, dX=6, dU=3)
    X, U = _sample_lg(rng, Fm, fv, cov, 4, 3)
    with pytest.raises(ValueError, match="not positive definite at time step 0"):
        dynamics.fit(X, U, regularization=0.0)  # without it: singular
    d = dynamics.fit(X, U)
    assert np.isfinite(d.Fm).all() and np.isfinite(d.fv).all() and np.isfinite(d.cov).all()
    eig = np.linalg.eigvalsh(d.cov)
    assert eig.min() >= -1e-12 * max(eig.max(), 1.0)
    inp, out = _steps(X, U)
    for t in range(4):
        Zc = inp[t] - inp[t].mean(0)
        null = np.linalg.svd(Zc)[2][3:]  # directions orthogonal to the N - 1 = 3 centred samples
        assert np.abs(d.Fm[t] @ null.T).max() < 1e-6
        # small ridge -> the minimum-norm least-squares gain, pinv(Zc) Yc
        Yc = out[t] - out[t].mean(0)
        np.testing.assert_allclose(d.Fm[t], (np.linalg.pinv(Zc) @ Yc).T, rtol=1e-4, atol=1e-4)
        assert np.linalg.norm(d.Fm[t], 2) <= 1.5 * np.linalg.norm(Fm[t], 2)
        np.testing.assert_allclose(d.Fm[t] @ inp[t].mean(0) + d.fv[t], out[t].mean(0), atol=1e-9)
    Xh, Uh = _sample_lg(np.random.default_rng(2), Fm, fv, cov, 2000, 3)
    inp_h, out_h = _steps(Xh, Uh)
    err = ((np.einsum("tij,tnj->tni", d.Fm, inp_h) + d.fv[:, None] - out_h) ** 2).sum(-1).mean()
    err_mean = ((out.mean(1, keepdims=True) - out_h) ** 2).sum(-1).mean()
    assert err < 0.9 * err_mean, (err, err_mean)


def test_niw_posterior_hand_derived_scalar_case():
    """1-D input p, 1-D output q; points (p, q) = (0, 1), (1, 2), (2, 4); prior mu0 = (0, 1),
    Phi = [[2, 1], [1, 2]], m = 2, n0 = 3, no regularization.  On paper:
    pbar = 1, qbar = 7/3; scatter sums S_pp = 2, S_pq = 3, S_qq = 14/3; d = (1, 4/3);
    N m/(N+m) = 6/5; Psi = S + Phi + 6/5 d d^T = [[26/5, 28/5], [28/5, 44/5]];
    Sigma = Psi / (N + n0) = [[13/15, 14/15], [14/15, 22/15]];
    F = 14/13, fv = qbar - F pbar = 49/39, cov = 22/15 - (14/15)^2 / (13/15) = 6/13.
    Posterior mean (N ybar + m mu0)/(N + m) = (3/5, 9/5): fv = 9/5 - 14/13 * 3/5 = 15/13."""
    inp = np.array([[[0.0], [1.0], [2.0]]])
    out = np.array([[[1.0], [2.0], [4.0]]])
    prior = NIW(np.array([0.0, 1.0]), np.array([[2.0, 1.0], [1.0, 2.0]]), 2.0, 3.0)
    Fm, fv, cov = dynamics.conditional_gaussian_fit(inp, out, prior, regularization=0.0)
    np.testing.assert_allclose(Fm[0, 0, 0], 14 / 13, rtol=1e-13)
    np.testing.assert_allclose(fv[0, 0], 49 / 39, rtol=1e-13)
    np.testing.assert_allclose(cov[0, 0, 0], 6 / 13, rtol=1e-12)
    Fm2, fv2, cov2 = dynamics.conditional_gaussian_fit(inp, out, prior, regularization=0.0,
                                                       posterior_mean=True)
    np.testing.assert_allclose(Fm2, Fm, rtol=1e-14)
    np.testing.assert_allclose(fv2[0, 0], 15 / 13, rtol=1e-13)
    np.testing.assert_allclose(cov2, cov, rtol=1e-14)
    # regularization r enters the input variance only: F = (14/15) / (13/15 + r)
    r = 0.5
    Fm3, _, cov3 = dynamics.conditional_gaussian_fit(inp, out, prior, regularization=r)
    np.testing.assert_allclose(Fm3[0, 0, 0], (14 / 15) / (13 / 15 + r), rtol=1e-13)
    np.testing.assert_allclose(cov3[0, 0, 0], 22 / 15 - (14 / 15) ** 2 / (13 / 15 + r), rtol=1e-12)


def _random_niw(rng, D, count):
    G = rng.normal(size=(D, D))
    return NIW(rng.normal(size=D) + 2.0, count * (G @ G.T / D + 0.5 * np.eye(D)), count, count)


def _prior_conditional(niw, a):
    """Conditional of the prior's own Gaussian N(mu0, Phi / n0) on its first a coordinates."""
    S = niw.Phi / niw.n0
    F = np.linalg.solve(S[:a, :a], S[:a, a:]).T
    return F, niw.mu0[a:] - F @ niw.mu0[:a], S[a:, a:] - F @ S[:a, a:]


def test_niw_posterior_tends_to_maximum_likelihood_as_n_grows():
    """A fixed prior's weight vanishes as N -> inf: the posterior fit approaches OLS at rate 1/N."""
    rng = np.random.default_rng(6)
    Fm, fv, cov = _random_lg_system(rng, T=3, dX=3, dU=2)
    prior = _random_niw(rng, 8, 5.0)
    gaps = []
    for N in (400, 6400):
        X, U = _sample_lg(rng, Fm, fv, cov, N, 2)
        inp, out = _steps(X, U)
        for pm in (False, True):
            F, f, C = dynamics.conditional_gaussian_fit(inp, out, prior, 0.0, posterior_mean=pm)
            ref = [_ols(inp[t], out[t]) for t in range(2)]
            gaps.append(max(max(np.abs(F[t] - r[0]).max(), np.abs(f[t] - r[1]).max(),
                                np.abs(C[t] - r[2]).max()) for t, r in enumerate(ref)))
    gaps = np.array(gaps).reshape(2, 2)  # (N, posterior_mean)
    assert np.all(gaps[0] > 0.05), gaps  # the prior does pull the fit at N = 400
    assert np.all(gaps[1] < 0.1), gaps
    ratio = gaps[0] / gaps[1]  # 16x the samples: ~16x closer
    assert np.all((ratio > 8) & (ratio < 32)), ratio


def test_niw_posterior_tends_to_prior_conditional_as_strength_grows():
    """m = n0 = s, Phi = s Sigma_p with s -> inf: Fm and cov tend to the conditional of
    N(mu0, Sigma_p) at rate 1/s; fv to the prior's intercept with posterior_mean, and to the line
    through the data's mean with the prior's slope otherwise."""
    rng = np.random.default_rng(7)
    Fm, fv, cov = _random_lg_system(rng, T=2, dX=3, dU=2)
    X, U = _sample_lg(rng, Fm, fv, cov, 5, 2)
    inp, out = _steps(X, U)
    base = _random_niw(rng, 8, 1.0)
    Fp, fp, Cp = _prior_conditional(base, 5)
    gaps = []
    for s in (1e3, 1e6):
        prior = NIW(base.mu0, s * base.Phi, s, s)
        F, f, C = dynamics.conditional_gaussian_fit(inp, out, prior, 0.0)
        _, f_pm, _ = dynamics.conditional_gaussian_fit(inp, out, prior, 0.0, posterior_mean=True)
        f_emp = out[0].mean(0) - Fp @ inp[0].mean(0)
        gaps.append([np.abs(F[0] - Fp).max(), np.abs(C[0] - Cp).max(),
                     np.abs(f_pm[0] - fp).max(), np.abs(f[0] - f_emp).max()])
    gaps = np.array(gaps)
    assert np.all(gaps[1] < 1e-3), gaps
    assert np.all(gaps[0] / gaps[1] > 300), gaps


def test_prior_object_with_eval_equals_batched_niw():
    """A prior given as an object with eval(points) per step gives the batched NIW's fit."""
    rng = np.random.default_rng(2)
    T, N, a, b = 4, 6, 5, 3
    inp = rng.normal(size=(T, N, a))
    out = rng.normal(size=(T, N, b)) + inp[..., :b]
    D = a + b
    G = rng.normal(size=(T, D, D))
    prior = NIW(rng.normal(size=(T, D)), G @ np.swapaxes(G, 1, 2), np.array([0.5, 1, 2, 3.0]),
                np.array([1.0, 2, 0.5, 4]))
    Y = np.concatenate([inp, out], 2)
    seen = []

    class PerStep:
        def eval(self, pts):
            t = len(seen)
            seen.append(pts)
            return NIW(prior.mu0[t], prior.Phi[t], prior.m[t], prior.n0[t])

    for pm in (False, True):
        seen.clear()
        got = dynamics.conditional_gaussian_fit(inp, out, PerStep(), 1e-3, posterior_mean=pm)
        ref = dynamics.conditional_gaussian_fit(inp, out, prior, 1e-3, posterior_mean=pm)
        for g, r in zip(got, ref):
            np.testing.assert_allclose(g, r, rtol=1e-12, atol=1e-14)
        assert len(seen) == T and all(np.array_equal(p, Y[t]) for t, p in enumerate(seen))
    # and the per-step prior does matter: each step's fit differs from one with another step's
    other = NIW(prior.mu0[::-1], prior.Phi[::-1], prior.m[::-1], prior.n0[::-1])
    assert not np.allclose(dynamics.conditional_gaussian_fit(inp, out, other, 1e-3)[0], ref[0])


def test_initial_state_niw_update():
    rng = np.random.default_rng(3)
    x0 = rng.normal(size=(5, 3))
    mu, cov = dynamics.initial_state_fit(x0)
    np.testing.assert_allclose(cov, np.diag(np.maximum(x0.var(0), 1e-6)))
    p = NIW(np.ones(3), 6.0 * np.diag([1.0, 2.0, 3.0]), 6.0, 6.0)
    mu, cov = dynamics.initial_state_fit(x0, p)
    d = x0.mean(0) - 1.0
    expect = (5 * np.diag(x0.var(0)) + p.Phi + 5 * 6 / 11 * np.outer(d, d)) / 11
    np.testing.assert_allclose(mu, x0.mean(0))
    np.testing.assert_allclose(cov, expect, rtol=1e-12)


# ------------------------------------------------------ a realistic nonlinear system


def _chain(dX=20, dU=5, seed=0):
    n = dX // 2
    r = np.random.default_rng(seed)
    B = np.zeros((n, dU))
    B[(np.arange(dU) * n) // dU, np.arange(dU)] = 1.0
    return dict(n=n, B=B, a=r.uniform(2.0, 4.0, n), dU=dU)


def _chain_rollouts(s, N, T, phase, rng, dt=0.05):
    """Coupled nonlinear pendula q'' = -a sin q + 3 Lap(q) - 0.3 q' + B u, noisy actions."""
    n, B, dU = s["n"], s["B"], s["dU"]
    q = rng.normal(0.0, 0.05, (N, n)) + 0.3
    qd = rng.normal(0.0, 0.05, (N, n))
    X, U = np.empty((N, T, 2 * n)), np.empty((N, T, dU))
    w = 1.0 + 0.3 * np.arange(dU)
    for t in range(T):
        X[:, t] = np.concatenate([q, qd], axis=1)
        u = 3.0 * np.sin(w * t * dt + phase) - 0.5 * qd @ B + rng.normal(0.0, 0.5, (N, dU))
        U[:, t] = u
        lap = -2.0 * q
        lap[:, 1:] += q[:, :-1]
        lap[:, :-1] += q[:, 1:]
        qd = qd + dt * (-s["a"] * np.sin(q) + 3.0 * lap - 0.3 * qd + u @ B.T)
        qd += rng.normal(0.0, 1e-3, (N, n))
        q = q + dt * qd + rng.normal(0.0, 1e-3, (N, n))
    return X, U


def _mse(d, X, U):
    Z = np.concatenate([X[:, :-1], U[:, :-1]], axis=2)
    return np.mean(np.sum((np.einsum("tij,ntj->nti", d.Fm, Z) + d.fv - X[:, 1:]) ** 2, -1))


@pytest.fixture(scope="module")
def chain_prior():
    s = _chain()
    rng = np.random.default_rng(1)
    T = 40
    prior = GMMPrior(rng=np.random.default_rng(0))  # defaults: 20 clusters, 40/cluster, 20 traj
    for it in range(3):  # three previous iterations of 5 rollouts, drifting controller
        prior.update(*_chain_rollouts(s, 5, T, 0.15 * it, rng))
    X, U = _chain_rollouts(s, 5, T, 0.45, rng)
    Xh, Uh = _chain_rollouts(s, 100, T, 0.45, np.random.default_rng(99))
    return prior, X, U, Xh, Uh


def test_gmm_prior_beats_no_prior_3x(chain_prior):
    prior, X, U, Xh, Uh = chain_prior
    assert X.shape == (5, 40, 20) and U.shape[2] == 5
    err_plain = _mse(dynamics.fit(X, U), Xh, Uh)
    err_prior = _mse(dynamics.fit(X, U, prior), Xh, Uh)
    assert err_prior * 3 <= err_plain, (err_prior, err_plain)


def test_single_sample_with_prior(chain_prior):
    prior, X, U, Xh, Uh = chain_prior
    d1 = dynamics.fit(X[:1], U[:1], prior)
    assert np.isfinite(d1.Fm).all()
    assert np.linalg.eigvalsh(d1.cov).min() > 0
    # sensible: far better than 5 samples without a prior, within 5x of 5 samples with it
    err1 = _mse(d1, Xh, Uh)
    assert err1 < _mse(dynamics.fit(X, U), Xh, Uh)
    assert err1 < 5 * _mse(dynamics.fit(X, U, prior), Xh, Uh)
    # N = 1: S_emp = 0, so Sigma_t is the prior's (Phi + m/(1+m) d d^T)/(1+n0)
    Y = dynamics.dynamics_points(X[:1], U[:1]).transpose(1, 0, 2)
    niw = prior.eval(Y[7])
    dvec = Y[7, 0] - niw.mu0
    Sig = (niw.Phi + niw.m / (1 + niw.m) * np.outer(dvec, dvec)) / (1 + niw.n0)
    a = 25
    Sig[:a, :a] += 1e-6 * np.eye(a)
    np.testing.assert_allclose(d1.Fm[7], np.linalg.solve(Sig[:a, :a], Sig[:a, a:]).T, rtol=1e-6, atol=1e-8)


def test_fit_uses_prior_initial_state(chain_prior):
    prior, X, U, _, _ = chain_prior
    d = dynamics.fit(X, U, prior)
    mu, cov = dynamics.initial_state_fit(X[:, 0], prior.initial_state())
    np.testing.assert_allclose(d.x0cov, cov)
    assert not np.allclose(d.x0cov, np.diag(np.maximum(X[:, 0].var(0), 1e-6)))


def test_validation_errors():
    rng = np.random.default_rng(4)
    X = rng.normal(size=(3, 5, 2))
    U = rng.normal(size=(3, 5, 1))
    with pytest.raises(ValueError, match="X: expected a 3-d array"):
        dynamics.fit(X[0], U)
    with pytest.raises(ValueError, match="U: expected leading shape"):
        dynamics.fit(X, U[:2])
    with pytest.raises(ValueError, match="N >= 1"):
        dynamics.fit(X[:0], U[:0])
    with pytest.raises(ValueError, match="N = 1 sample cannot be fitted without a prior"):
        dynamics.fit(X[:1], U[:1])
    with pytest.raises(ValueError, match="T >= 2"):
        dynamics.fit(X[:, :1], U[:, :1])
    Ub = U.copy()
    Ub[1, 3, 0] = np.nan
    with pytest.raises(ValueError, match=r"U: non-finite value at index \(1, 3, 0\)"):
        dynamics.fit(X, Ub)
    with pytest.raises(ValueError, match="prior: expected None, an NIW"):
        dynamics.fit(X, U, prior="gmm")
    with pytest.raises(ValueError, match="prior: dimension 4"):
        dynamics.fit(X, U, prior=NIW(np.zeros(4), np.eye(4), 1.0, 1.0))
    with pytest.raises(ValueError, match="regularization"):
        dynamics.conditional_gaussian_fit(X, U, regularization=-1.0)
    with pytest.raises(ValueError, match="NIW.Phi"):
        NIW(np.zeros(3), np.eye(2), 1.0, 1.0)


# ------------------------------------------------ time window (our extension) and WindowPrior


def _drifting_system(rng, T, dX=4, dU=2, period=200.0):
    """Time-varying LG system Fm_t = Fm0 + sin(2 pi t / period) dF: slow for a long period."""
    Q = np.linalg.qr(rng.normal(size=(dX, dX)))[0]
    F0 = np.concatenate([0.8 * Q, rng.normal(size=(dX, dU))], axis=1)  # stable: |eig A| <= 0.95
    dF = np.concatenate([0.15 * np.linalg.qr(rng.normal(size=(dX, dX)))[0],
                         rng.normal(scale=0.5, size=(dX, dU))], axis=1)
    f0, df = rng.normal(size=dX), rng.normal(size=dX)
    s = np.sin(2 * np.pi * np.arange(T - 1) / period)
    Fm = F0 + s[:, None, None] * dF
    fv = f0 + s[:, None] * df
    cov = np.broadcast_to(0.01 * np.eye(dX), (T - 1, dX, dX)).copy()
    return Fm, fv, cov


def _param_err(d, Fm, fv):
    """Mean over t of the largest absolute error in [Fm_t, fv_t]."""
    return np.mean(np.maximum(np.abs(d.Fm - Fm).max(axis=(1, 2)), np.abs(d.fv - fv).max(axis=1)))


def _direct_window_fit(X, U, w, prior=None):
    """Reference windowed fit: stack the points of steps max(0,t-w)..min(T-2,t+w) for step t and
    fit them as one point set: OLS without a prior, else the (separately tested) single-set NIW
    fit with step t's prior. No regularization."""
    Y = dynamics.dynamics_points(X, U)  # (N, T-1, D)
    Tm, a = Y.shape[1], X.shape[2] + U.shape[2]
    Fm, fv, cov = [], [], []
    for t in range(Tm):
        P = Y[:, max(0, t - w):min(Tm, t + w + 1)].reshape(-1, Y.shape[2])
        if prior is None:
            F, f, C = _ols(P[:, :a], P[:, a:])
        else:
            niw = NIW(prior.mu0[t], prior.Phi[t], prior.m[t], prior.n0[t])
            F, f, C = (r[0] for r in dynamics.conditional_gaussian_fit(
                P[None, :, :a], P[None, :, a:], niw, regularization=0.0))
        Fm.append(F), fv.append(f), cov.append(C)
    return np.array(Fm), np.array(fv), np.array(cov)


def test_window_zero_is_the_per_step_fit():
    rng = np.random.default_rng(10)
    Fm, fv, cov = _drifting_system(rng, 12)
    X, U = _sample_lg(rng, Fm, fv, cov, 8, 2)
    d_default, d0 = dynamics.fit(X, U), dynamics.fit(X, U, window=0)
    for key in ("Fm", "fv", "cov", "x0mu", "x0cov"):
        np.testing.assert_array_equal(getattr(d0, key), getattr(d_default, key))
    d0 = dynamics.fit(X, U, window=0, regularization=0.0)
    Fm2, fv2, cov2 = _direct_window_fit(X, U, 0)  # per-step OLS
    np.testing.assert_allclose(d0.Fm, Fm2, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(d0.fv, fv2, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(d0.cov, cov2, rtol=1e-6, atol=1e-12)


@pytest.mark.parametrize("with_prior", [False, True])
def test_windowed_fit_matches_direct_pooling(with_prior):
    rng = np.random.default_rng(11)
    T, w = 9, 3  # windows truncated at both ends: steps 0..3 at t=0, 4..7 at t=7
    Fm, fv, cov = _drifting_system(rng, T, period=8.0)
    X, U = _sample_lg(rng, Fm, fv, cov, 4, 2)
    X += 50.0  # a large offset: the cumulative-sum moments must not cancel badly
    prior = None
    if with_prior:
        D = 10
        G = rng.normal(size=(T - 1, D, D))
        prior = NIW(rng.normal(size=(T - 1, D)) + 25.0, G @ np.swapaxes(G, 1, 2),
                    rng.uniform(0.5, 3.0, T - 1), rng.uniform(0.5, 3.0, T - 1))
    d = dynamics.fit(X, U, prior=prior, window=w, regularization=0.0)
    Fm2, fv2, cov2 = _direct_window_fit(X, U, w, prior)
    np.testing.assert_allclose(d.Fm, Fm2, rtol=1e-7, atol=1e-8)
    np.testing.assert_allclose(d.fv, fv2, rtol=1e-7, atol=1e-6)
    np.testing.assert_allclose(d.cov, cov2, rtol=1e-6, atol=1e-9)


def test_window_trades_variance_for_bias():
    rng = np.random.default_rng(12)
    T = 60
    slow = _drifting_system(rng, T, period=2000.0)
    # slowly varying, 5 samples per step (fewer than dX + dU + 1 = 7): pooling wins clearly
    X, U = _sample_lg(rng, *slow, 5, 2)
    e0 = _param_err(dynamics.fit(X, U), *slow[:2])
    e4 = _param_err(dynamics.fit(X, U, window=4), *slow[:2])
    assert e4 * 10 < e0, (e4, e0)
    # ... and recovers the system as N grows (bias small against the noise at these N)
    errs = []
    for N in (20, 1280):
        X, U = _sample_lg(rng, *slow, N, 2)
        errs.append(_param_err(dynamics.fit(X, U, window=4), *slow[:2]))
    assert errs[1] < 0.015 and errs[0] / errs[1] > 3.0, errs
    # fast-varying system (period 6 steps): a wide window is biased, the error does not vanish
    fast = _drifting_system(rng, T, period=6.0)
    X, U = _sample_lg(rng, *fast, 2000, 2)
    e_fast_w0 = _param_err(dynamics.fit(X, U), *fast[:2])
    e_fast_w5 = _param_err(dynamics.fit(X, U, window=5), *fast[:2])
    assert e_fast_w0 < 0.02 and e_fast_w5 > 0.2, (e_fast_w0, e_fast_w5)


def _buffer_windows(P, t, w):
    """Mean and biased covariance of the buffered points (n, Tp, D) at steps t-w..t+w."""
    Q = P[:, max(0, t - w):min(P.shape[1], t + w + 1)].reshape(-1, P.shape[2])
    return Q.mean(0), np.cov(Q.T, bias=True)


def test_window_prior_buffer_and_moments():
    rng = np.random.default_rng(13)
    T, w = 15, 3
    sysp = _drifting_system(rng, T, period=30.0)
    prior = dynamics.WindowPrior(max_trajectories=10, window=w, strength=2.0, min_var=1e-4)
    batches = [_sample_lg(rng, *sysp, 4, 2) for _ in range(3)]
    for X, U in batches:
        prior.update(X, U)
    Xall = np.concatenate([b[0] for b in batches])
    Uall = np.concatenate([b[1] for b in batches])
    assert prior.n_trajectories == 10  # 12 rollouts in, the newest 10 kept
    np.testing.assert_array_equal(prior.points, dynamics.dynamics_points(Xall, Uall)[-10:])
    np.testing.assert_array_equal(prior.x0, Xall[-10:, 0])
    pts = dynamics.dynamics_points(*batches[-1]).transpose(1, 0, 2)  # (T-1, N, D)
    niw = prior.eval_batch(pts)
    assert niw.batch_shape == (T - 1,)
    np.testing.assert_allclose(niw.m, 2.0)
    np.testing.assert_allclose(niw.n0, 2.0)
    for t in (0, 1, 7, T - 2):  # edges: t = 0 (steps 0..3) and t = T-2 (steps 10..13)
        mu, S = _buffer_windows(prior.points, t, w)
        np.testing.assert_allclose(niw.mu0[t], mu, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(niw.Phi[t], 2.0 * (S + 1e-4 * np.eye(10)), rtol=1e-9, atol=1e-11)
        one = prior.eval(pts[t], t=t)
        np.testing.assert_array_equal(one.mu0, niw.mu0[t])
        np.testing.assert_array_equal(one.Phi, niw.Phi[t])
    # with a single buffered trajectory and w = 0, Phi is the ridge only: still PD
    p1 = dynamics.WindowPrior(max_trajectories=1, window=0).update(*batches[0])
    assert p1.n_trajectories == 1
    assert np.linalg.eigvalsh(p1.eval_batch(pts).Phi).min() > 0


def test_window_prior_beats_no_prior_3x():
    rng = np.random.default_rng(14)
    T = 50
    sysp = _drifting_system(rng, T, period=100.0)
    prior = dynamics.WindowPrior()  # defaults: 20 trajectories, w = 3, strength 1
    for _ in range(3):  # previous iterations' rollouts of the same system
        prior.update(*_sample_lg(rng, *sysp, 5, 2))
    X, U = _sample_lg(rng, *sysp, 5, 2)
    prior.update(X, U)  # as algo=lqr: the current batch joins the buffer before the fit
    Xh, Uh = _sample_lg(np.random.default_rng(99), *sysp, 200, 2)
    err_plain = _mse(dynamics.fit(X, U), Xh, Uh)
    err_prior = _mse(dynamics.fit(X, U, prior), Xh, Uh)
    assert err_prior * 3 <= err_plain, (err_prior, err_plain)
    d = dynamics.fit(X, U, prior)
    np.testing.assert_allclose(d.x0cov, dynamics.initial_state_fit(X[:, 0], prior.initial_state())[1])


def test_window_prior_state_dict_round_trip():
    rng = np.random.default_rng(15)
    sysp = _drifting_system(rng, 10, period=20.0)
    p = dynamics.WindowPrior(max_trajectories=7, window=2, strength=0.5, min_var=1e-3)
    p.update(*_sample_lg(rng, *sysp, 5, 2))
    q = dynamics.WindowPrior().load_state_dict(p.state_dict())
    more = _sample_lg(rng, *sysp, 4, 2)
    p.update(*more)
    q.update(*more)
    pts = dynamics.dynamics_points(*more).transpose(1, 0, 2)
    a, b = p.eval_batch(pts), q.eval_batch(pts)
    assert (q.max_trajectories, q.window, q.strength, q.min_var) == (7, 2, 0.5, 1e-3)
    np.testing.assert_array_equal(a.mu0, b.mu0)
    np.testing.assert_array_equal(a.Phi, b.Phi)
    np.testing.assert_array_equal(p.x0, q.x0)
    empty = dynamics.WindowPrior().load_state_dict(dynamics.WindowPrior().state_dict())
    assert empty.points is None and empty.initial_state() is None


def test_window_validation_errors():
    rng = np.random.default_rng(16)
    X = rng.normal(size=(3, 6, 2))
    U = rng.normal(size=(3, 6, 1))
    for bad in (-1, 1.5, True, "2"):
        with pytest.raises(ValueError, match=r"window: must be an integer >= 0, got"):
            dynamics.fit(X, U, window=bad)
    with pytest.raises(ValueError, match="window: must be an integer >= 0, got -2"):
        dynamics.WindowPrior(window=-2)
    with pytest.raises(ValueError, match="max_trajectories: must be an integer >= 1, got 0"):
        dynamics.WindowPrior(max_trajectories=0)
    with pytest.raises(ValueError, match="strength: must be finite and > 0"):
        dynamics.WindowPrior(strength=0.0)
    with pytest.raises(ValueError, match="min_var: must be finite and >= 0"):
        dynamics.WindowPrior(min_var=-1.0)
    p = dynamics.WindowPrior(window=1)
    with pytest.raises(ValueError, match="WindowPrior: no data yet"):
        p.eval_batch(np.zeros((5, 3, 5)))
    with pytest.raises(ValueError, match=r"X, U: expected shapes \(N, T, dX\), \(N, T, dU\)"):
        p.update(X, U[:2])
    p.update(X, U)
    with pytest.raises(ValueError, match=r"expected points of shape \(5, N, 5\) \(all time steps"):
        p.eval_batch(np.zeros((4, 3, 5)))
    with pytest.raises(ValueError, match="pass t"):
        p.eval(np.zeros((3, 5)))
    with pytest.raises(ValueError, match=r"t must be an integer in 0\.\.4, got 5"):
        p.eval(np.zeros((3, 5)), t=5)
    with pytest.raises(ValueError, match=r"per-trajectory shape \(4, 5\) differs"):
        p.update(X[:, :5], U[:, :5])
    with pytest.raises(ValueError, match="prior: dimension"):  # fit checks the prior's D
        dynamics.fit(X, U, prior=NIW(np.zeros(4), np.eye(4), 1.0, 1.0), window=1)
    # one sample: impossible without a prior at w = 0, fine with a window
    with pytest.raises(ValueError, match="N = 1 sample cannot be fitted without a prior"):
        dynamics.fit(X[:1], U[:1])
    assert np.isfinite(dynamics.fit(X[:1], U[:1], window=2).Fm).all()


def test_lqr_builds_and_passes_the_priors():
    """Each prior option's config builds its object (hydra.utils.instantiate from _target_); a
    plain dict names its option by name; bad options and keys are one line naming the key."""
    from gpsexp.algos.base import prior_config
    from gpsexp.algos.local import LocalTrajectory, build_prior
    from gpsexp.checks import ConfigError
    from gpsexp.schema import LQRConfig
    from gpsexp.tasks import Task as TaskProtocol

    none = build_prior(prior_config({"name": "none"}), None)
    assert isinstance(none, dynamics.NoPrior) and none.window == 0
    assert build_prior(prior_config({"name": "none", "window": 3}), None).window == 3
    with pytest.raises(ConfigError, match=r"unknown config key 'prior.strength'; allowed: name, window"):
        prior_config({"name": "none", "strength": 1.0})
    p = build_prior(prior_config({"name": "window", "max_trajectories": 6, "window": 1, "strength": 2.0}), None)
    assert isinstance(p, dynamics.WindowPrior) and (p.max_trajectories, p.window, p.strength) == (6, 1, 2.0)
    with pytest.raises(ConfigError, match="allowed: none, gmm, window"):
        prior_config({"name": "oracle"})
    rng = np.random.default_rng(17)
    X, U = _sample_lg(rng, *_drifting_system(rng, 10, period=20.0), 3, 2)

    class Batch:
        pass

    class Task(TaskProtocol):
        conditions = [None]
        T, dU = 10, 2

        def init_controller(self, cond):
            return None

        def cost_expansion(self, X, U, cond):
            return None

    batch = Batch()
    batch.X, batch.U = X, U
    cfg = LQRConfig(regularization=1e-6)
    lt = LocalTrajectory(Task(), 0, cfg, prior_config({"name": "none", "window": 2}), np.random.default_rng(0))
    dyn, _ = lt.fit(batch)
    np.testing.assert_array_equal(dyn.Fm, dynamics.fit(X, U, window=2).Fm)
    lt = LocalTrajectory(Task(), 0, cfg, prior_config({"name": "window", "window": 1}), np.random.default_rng(0))
    dyn, _ = lt.fit(batch)
    assert lt.prior.n_trajectories == 3  # the batch joined the buffer before the fit
    ref = dynamics.WindowPrior(window=1).update(X, U)
    np.testing.assert_array_equal(dyn.Fm, dynamics.fit(X, U, prior=ref).Fm)


def test_posterior_mean_with_a_window():
    """posterior_mean pulls the fitted centre towards mu0 by the pooled counts (window > 0)."""
    rng = np.random.default_rng(21)
    T, N, a, b, w = 6, 3, 3, 2, 1
    inp, out = rng.normal(size=(T, N, a)), rng.normal(size=(T, N, b))
    prior = NIW(np.full(a + b, 5.0), np.eye(a + b), 2.0, 2.0)
    Fm, fv, _ = dynamics.conditional_gaussian_fit(inp, out, prior, window=w, posterior_mean=True)
    Y = np.concatenate([inp, out], axis=2)
    for t in (0, 3, T - 1):  # edge and interior windows: 2N or 3N pooled points
        P = Y[max(0, t - w):t + w + 1].reshape(-1, a + b)
        n = P.shape[0]
        mu = (n * P.mean(0) + 2.0 * 5.0) / (n + 2.0)
        np.testing.assert_allclose(fv[t], mu[a:] - Fm[t] @ mu[:a], rtol=1e-10, atol=1e-12)
