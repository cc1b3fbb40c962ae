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


def test_no_prior_fewer_samples_than_dims_is_regularized():
    rng = np.random.default_rng(1)
    Fm, fv, cov = _random_lg_system(rng, T=5, dX=6, dU=3)
    X, U = _sample_lg(rng, Fm, fv, cov, 4, 3)  # N = 4 < dX + dU = 9
    d = dynamics.fit(X, U)
    assert np.isfinite(d.Fm).all() and np.isfinite(d.cov).all()
    # the training transitions are fitted (regression through N points in 9 dims)
    Z = np.concatenate([X[:, :-1], U[:, :-1]], axis=2)
    pred = np.einsum("tij,ntj->nti", d.Fm, Z) + d.fv
    np.testing.assert_allclose(pred, X[:, 1:], atol=1e-3)


def _direct_gauss_fit(P_steps, a, prior, reg):
    """Loop over t with np.cov and explicit inverses: the NIW formula of gps_reference 4.1.

    P_steps: the point set (n_t, D) of each step; prior: a batched NIW or None.
    """
    Fm, fv, cov = [], [], []
    for t, P in enumerate(P_steps):
        n, mu = P.shape[0], P.mean(0)
        Sig = np.cov(P.T, bias=True)
        if prior is not None:
            d = mu - prior.mu0[t]
            m, n0 = prior.m[t], prior.n0[t]
            Sig = (n * Sig + prior.Phi[t] + n * m / (n + m) * np.outer(d, d)) / (n + n0)
        Sig[:a, :a] += reg * np.eye(a)
        F = Sig[a:, :a] @ np.linalg.inv(Sig[:a, :a])
        Fm.append(F)
        fv.append(mu[a:] - F @ mu[:a])
        cov.append(Sig[a:, a:] - F @ Sig[:a, :a] @ F.T)
    return np.array(Fm), np.array(fv), np.array(cov)


def _direct_niw_fit(Y, a, prior, reg):
    """Per-step reference fit of Y (T, N, D)."""
    return _direct_gauss_fit(list(Y), a, prior, reg)


def test_niw_posterior_matches_direct_computation():
    rng = np.random.default_rng(2)
    T, N, a, b = 4, 6, 5, 3
    inp = rng.normal(size=(T, N, a))
    out = rng.normal(size=(T, N, b)) + inp[..., :b]
    D = a + b
    G = rng.normal(size=(T, D, D))
    prior = NIW(rng.normal(size=(T, D)), G @ np.swapaxes(G, 1, 2), np.array([0.5, 1, 2, 3.0]),
                np.array([1.0, 2, 0.5, 4]))
    Fm, fv, cov = dynamics.conditional_gaussian_fit(inp, out, prior, regularization=1e-3)
    Fm2, fv2, cov2 = _direct_niw_fit(np.concatenate([inp, out], 2), a, prior, 1e-3)
    np.testing.assert_allclose(Fm, Fm2, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(fv, fv2, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(cov, cov2, rtol=1e-8, atol=1e-10)
    # an object with eval() gives the same as the batched NIW
    class PerStep:
        def __init__(self):
            self.t = -1
        def eval(self, pts):
            self.t += 1
            return NIW(prior.mu0[self.t], prior.Phi[self.t], prior.m[self.t], prior.n0[self.t])
    Fm3, _, _ = dynamics.conditional_gaussian_fit(inp, out, PerStep(), regularization=1e-3)
    np.testing.assert_allclose(Fm3, Fm, rtol=1e-12)
    # posterior mean option: (N mu_bar + m mu0) / (N + m)
    _, fvp, _ = dynamics.conditional_gaussian_fit(inp, out, prior, 1e-3, posterior_mean=True)
    Y = np.concatenate([inp, out], 2)
    mup = (N * Y.mean(1) + prior.m[:, None] * prior.mu0) / (N + prior.m[:, None])
    np.testing.assert_allclose(fvp, mup[:, a:] - np.einsum("tba,ta->tb", Fm, mup[:, :a]), atol=1e-10)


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


def _direct_window_fit(X, U, w, prior=None, reg=1e-6):
    """Reference windowed fit: stack the points of steps max(0,t-w)..min(T-2,t+w) for step t."""
    Y = dynamics.dynamics_points(X, U)  # (N, T-1, D)
    Tm, a = Y.shape[1], X.shape[2] + U.shape[2]
    steps = [Y[:, max(0, t - w):min(Tm, t + w + 1)].reshape(-1, Y.shape[2]) for t in range(Tm)]
    return _direct_gauss_fit(steps, a, prior, reg)


def test_window_zero_is_the_per_step_fit():
    rng = np.random.default_rng(10)
    Fm, fv, cov = _drifting_system(rng, 12)
    X, U = _sample_lg(rng, Fm, fv, cov, 8, 2)
    d_default, d0 = dynamics.fit(X, U), dynamics.fit(X, U, window=0)
    for key in ("Fm", "fv", "cov", "x0mu", "x0cov"):
        np.testing.assert_array_equal(getattr(d0, key), getattr(d_default, key))
    Fm2, fv2, cov2 = _direct_window_fit(X, U, 0)
    np.testing.assert_allclose(d0.Fm, Fm2, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(d0.fv, fv2, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(d0.cov, cov2, rtol=1e-7, atol=1e-12)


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
    d = dynamics.fit(X, U, prior=prior, window=w)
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
    prior = dynamics.WindowPrior(max_samples=10, window=w, strength=2.0, min_var=1e-4)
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
    p1 = dynamics.WindowPrior(max_samples=1, window=0).update(*batches[0])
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
    p = dynamics.WindowPrior(max_samples=7, window=2, strength=0.5, min_var=1e-3)
    p.update(*_sample_lg(rng, *sysp, 5, 2))
    q = dynamics.WindowPrior().load_state_dict(p.state_dict())
    more = _sample_lg(rng, *sysp, 4, 2)
    p.update(*more)
    q.update(*more)
    pts = dynamics.dynamics_points(*more).transpose(1, 0, 2)
    a, b = p.eval_batch(pts), q.eval_batch(pts)
    assert (q.max_samples, q.window, q.strength, q.min_var) == (7, 2, 0.5, 1e-3)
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
    with pytest.raises(ValueError, match="max_samples: must be an integer >= 1, got 0"):
        dynamics.WindowPrior(max_samples=0)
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
    from gpsexp.algos.lqr import LQR, make_dynamics_prior

    assert make_dynamics_prior({"name": "none"}, None) == (None, 0)
    assert make_dynamics_prior({"name": "none", "window": 3}, None) == (None, 3)
    with pytest.raises(ValueError, match="prior=none: unknown parameters"):
        make_dynamics_prior({"name": "none", "strength": 1.0}, None)
    p, w = make_dynamics_prior({"name": "window", "max_samples": 6, "window": 1, "strength": 2.0}, None)
    assert w == 0
    assert isinstance(p, dynamics.WindowPrior) and (p.max_samples, p.window, p.strength) == (6, 1, 2.0)
    with pytest.raises(ValueError, match="allowed: gmm, none, window"):
        make_dynamics_prior({"name": "oracle"}, None)
    rng = np.random.default_rng(17)
    X, U = _sample_lg(rng, *_drifting_system(rng, 10, period=20.0), 3, 2)

    class Batch:
        pass

    class Task:
        conditions = [None]

        def cost_expansion(self, X, U, cond):
            return None

    batch = Batch()
    batch.X, batch.U = X, U
    alg = LQR.__new__(LQR)  # only what _fit needs
    alg.task, alg.cfg = Task(), {"regularization": 1e-6}
    alg.priors, alg.fit_window = [None], 2
    dyn, _ = alg._fit(0, batch)
    np.testing.assert_array_equal(dyn.Fm, dynamics.fit(X, U, window=2).Fm)
    alg.priors, alg.fit_window = [make_dynamics_prior({"name": "window", "window": 1}, None)[0]], 0
    dyn, _ = alg._fit(0, batch)
    assert alg.priors[0].n_trajectories == 3  # the batch joined the buffer before the fit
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
