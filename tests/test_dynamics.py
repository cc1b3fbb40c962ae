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


def _direct_niw_fit(Y, a, prior, reg):
    """Loop over t with np.cov and explicit inverses: the NIW formula of gps_reference 4.1."""
    T, N, D = Y.shape
    Fm, fv, cov = [], [], []
    for t in range(T):
        mu = Y[t].mean(0)
        S = np.cov(Y[t].T, bias=True)
        d = mu - prior.mu0[t]
        Sig = (N * S + prior.Phi[t] + N * prior.m[t] / (N + prior.m[t]) * np.outer(d, d)) / (N + prior.n0[t])
        Sig[:a, :a] += reg * np.eye(a)
        F = Sig[a:, :a] @ np.linalg.inv(Sig[:a, :a])
        Fm.append(F)
        fv.append(mu[a:] - F @ mu[:a])
        cov.append(Sig[a:, a:] - F @ Sig[:a, :a] @ F.T)
    return np.array(Fm), np.array(fv), np.array(cov)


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
