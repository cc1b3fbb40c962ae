"""EM Gaussian mixture and the GMM prior buffer (gpsexp.dynamics.gmm / prior)."""
import numpy as np
import pytest

from scipy.stats import multivariate_normal

from gpsexp.dynamics import GMM, GMMPrior, dynamics_points


def _clusters(rng, n=(300, 180, 120), D=3, sep=12.0):
    means = np.array([np.full(D, sep * i) * (-1) ** i for i in range(len(n))])
    A = [rng.normal(size=(D, D)) * 0.7 + np.eye(D) for _ in n]
    pts = np.concatenate([rng.normal(size=(m, D)) @ A[i].T + means[i] for i, m in enumerate(n)])
    return pts, means, np.array(n) / sum(n)


def _assert_monotone(hist, rtol=1e-10):
    h = np.asarray(hist)
    assert len(h) >= 2
    assert np.all(np.diff(h) >= -rtol * np.maximum(1.0, np.abs(h[1:])))


@pytest.mark.parametrize("init", ["kmeans++", "random"])
def test_loglik_never_decreases(init):
    rng = np.random.default_rng(0)
    Y, _, _ = _clusters(rng, n=(200, 150, 100, 80), D=4, sep=2.0)  # overlapping: many EM steps
    g = GMM(np.random.default_rng(1), tol=0.0, max_iterations=60, init=init).fit(Y, 4)
    assert not g.reseed_iterations
    assert g.n_iterations >= 5
    _assert_monotone(g.objective_history)
    _assert_monotone(g.ll_history)


def test_monotone_with_shrinkage_objective():
    rng = np.random.default_rng(2)
    Y, _, _ = _clusters(rng, n=(100, 100, 60), D=6, sep=1.5)
    g = GMM(np.random.default_rng(0), tol=0.0, max_iterations=40, shrinkage=6.0).fit(Y, 5)
    _assert_monotone(g.objective_history)


def test_recovers_separated_clusters():
    rng = np.random.default_rng(3)
    Y, means, weights = _clusters(rng)
    g = GMM(np.random.default_rng(4)).fit(Y, 3)
    order = np.argsort(g.mu[:, 0])
    true_order = np.argsort(means[:, 0])
    np.testing.assert_allclose(g.mu[order], means[true_order], atol=0.3)
    np.testing.assert_allclose(g.pi[order], weights[true_order], atol=1e-9)
    assert g.converged


def test_logpdf_and_responsibilities_match_direct():
    rng = np.random.default_rng(5)
    Y, _, _ = _clusters(rng, D=3, sep=3.0)
    g = GMM(np.random.default_rng(0)).fit(Y, 3)
    Q = Y[::37]
    comp = np.stack(
        [g.pi[k] * multivariate_normal(g.mu[k], g.sigma[k]).pdf(Q) for k in range(3)], axis=1
    )
    np.testing.assert_allclose(g.logpdf(Q), np.log(comp.sum(1)), rtol=1e-10)
    np.testing.assert_allclose(g.responsibilities(Q), comp / comp.sum(1, keepdims=True), atol=1e-10)


@pytest.mark.parametrize("D", [40, 119])
def test_chunked_stacked_estep_matches_direct(monkeypatch, D):
    """The E-step's GEMMs over all clusters (by column blocks of the triangular factors: 2 at D =
    40, 5 at the octopus's D = 119), split into several point chunks, equal the per-cluster
    density of scipy with clusters far from the mixture's mean."""
    import gpsexp.dynamics.gmm_stats as gmm_mod
    from gpsexp.dynamics.gmm import _column_blocks

    assert len(_column_blocks(D)) == {40: 2, 119: 5}[D]
    rng = np.random.default_rng(11)
    K = 4
    mu = rng.normal(size=(K, D)) * 5.0
    A = rng.normal(size=(K, D, D)) / np.sqrt(D)
    sigma = A @ np.swapaxes(A, 1, 2) + 0.05 * np.eye(D)
    pi = np.array([0.1, 0.2, 0.3, 0.4])
    g = GMM().set_params(mu, sigma, pi)
    Q = mu[rng.integers(0, K, 103)] + rng.normal(size=(103, D)) * 0.3
    logc = np.stack([np.log(pi[k]) + multivariate_normal(mu[k], sigma[k]).logpdf(Q) for k in range(K)], 1)
    lse = np.logaddexp.reduce(logc, axis=1)
    monkeypatch.setattr(gmm_mod, "CHUNK", 7 * K * D)  # 15 chunks of 7 points
    np.testing.assert_allclose(g.logpdf(Q), lse, rtol=1e-10, atol=1e-9)
    R = np.exp(logc - lse[:, None])
    R[R < 1e-12] = 0.0
    np.testing.assert_allclose(g.responsibilities(Q), R, atol=1e-10)


def test_moment_m_step_matches_centred_statistics(monkeypatch):
    """The small-D M-step (raw second moments of all clusters in one GEMM, in chunks of points)
    equals the centred per-cluster statistics, also for a tight cluster far from the origin,
    where S_k - W_k m_k m_k^T would cancel (it is recomputed centred)."""
    import gpsexp.dynamics.gmm_stats as gmm_mod

    rng = np.random.default_rng(23)
    P, D, K = 500, 6, 4
    Y = rng.normal(size=(P, D))
    Y[:100] = 1e5 + 1e-3 * rng.normal(size=(100, D))  # cluster 0: spread 1e-8 of its distance
    rw = rng.dirichlet(np.ones(K), size=P)
    rw[:100] = [1.0, 0.0, 0.0, 0.0]
    rw[100:, 0] = 0.0
    rw[rng.random(P) < 0.2, 3] = 0.0  # zeros, as after the flush
    rw[:, 2] = 0.0  # an empty cluster
    ref_m = np.zeros((K, D))
    ref_s = np.zeros((K, D, D))
    for k in (0, 1, 3):
        r = rw[:, k]
        ref_m[k] = r @ Y / r.sum()
        Dk = Y - ref_m[k]
        ref_s[k] = np.einsum("n,ni,nj->ij", r, Dk, Dk)
    monkeypatch.setattr(gmm_mod, "CHUNK", 7 * D * D)  # 72 chunks of 7 points
    # the cost model's choices on the measured buffers (docstring), then the moments path forced
    assert gmm_mod.moments_cheaper(9, 20, 0.64) and not gmm_mod.moments_cheaper(15, 20, 0.05)
    monkeypatch.setattr(gmm_mod, "moments_cheaper", lambda D, K, density: True)
    Wk, m, sc = gmm_mod.cluster_stats(Y, rw)
    np.testing.assert_allclose(Wk, rw.sum(0), rtol=1e-14)
    np.testing.assert_allclose(m, ref_m, rtol=1e-13, atol=1e-13)
    for k in (0, 1, 3):
        np.testing.assert_allclose(sc[k], ref_s[k], rtol=1e-9, atol=1e-9 * np.abs(ref_s[k]).max())
    assert not sc[2].any() and not m[2].any()


def _feature_gmm(rng, K=4, D=7, tight=None):
    mu = rng.normal(size=(K, D)) * 3.0
    A = rng.normal(size=(K, D, D)) / np.sqrt(D)
    sigma = A @ np.swapaxes(A, 1, 2) + 0.05 * np.eye(D)
    if tight is not None:
        sigma[tight] = 1e-14 * np.eye(D)  # precision 1e14: the expansion would cancel
    pi = np.array([0.1, 0.2, 0.3, 0.4])[:K]
    g = GMM().set_params(mu, sigma, pi / pi.sum())
    Y = mu[rng.integers(0, K, 211)] + rng.normal(size=(211, D))
    g._shift = Y.mean(axis=0)
    return g, Y - g._shift


def test_feature_estep_matches_scipy_and_refuses_when_it_would_cancel():
    """The quadratic-feature E-step (one GEMM (K, F) x (F, P)) equals scipy's log densities;
    with a cluster of precision 1e14 its rounding bound exceeds the tolerance and it returns
    None (the factor path takes that E-step); a dead cluster (pi = 0) gives -inf, not NaN."""
    import gpsexp.dynamics.gmm_stats as gmm_mod

    rng = np.random.default_rng(31)
    g, Yc = _feature_gmm(rng)
    Phi = gmm_mod.quadratic_features(Yc)
    assert Phi.shape == (7 * 8 // 2 + 7 + 1, len(Yc))
    ymax = np.abs(Yc).max(axis=0)
    L = g._log_joint_features(Phi, ymax)
    Y = Yc + g._shift
    ref = np.stack([np.log(g.pi[k]) + multivariate_normal(g.mu[k], g.sigma[k]).logpdf(Y) for k in range(4)])
    np.testing.assert_allclose(L, ref, rtol=1e-10, atol=1e-8)
    np.testing.assert_allclose(L, g._log_joint(Yc).T, rtol=1e-10, atol=1e-8)
    g.pi = np.array([0.0, 0.3, 0.3, 0.4])
    L0 = g._log_joint_features(Phi, ymax)
    assert np.all(L0[0] == -np.inf) and np.isfinite(L0[1:]).all()
    gt, Yt = _feature_gmm(np.random.default_rng(31), tight=2)
    assert gt._log_joint_features(gmm_mod.quadratic_features(Yt), np.abs(Yt).max(axis=0)) is None


def test_feature_m_step_matches_centred_statistics():
    """The features' M-step (W_k, first and raw second moments of all clusters in one GEMM)
    equals the centred statistics, also for a tight cluster far from the origin (recomputed
    centred); ``_feature_moments_cheaper`` makes the measured choices (its docstring)."""
    import gpsexp.dynamics.gmm_stats as gmm_mod

    rng = np.random.default_rng(23)
    P, D, K = 500, 6, 4
    Y = rng.normal(size=(P, D))
    Y[:100] = 1e5 + 1e-3 * rng.normal(size=(100, D))
    rw = rng.dirichlet(np.ones(K), size=P)
    rw[:100] = [1.0, 0.0, 0.0, 0.0]
    rw[100:, 0] = 0.0
    rw[:, 2] = 0.0
    Wk, m, sc = gmm_mod.cluster_stats_features(Y, gmm_mod.quadratic_features(Y), np.ascontiguousarray(rw.T))
    for k in (0, 1, 3):
        r = rw[:, k]
        mk = r @ Y / r.sum()
        np.testing.assert_allclose(Wk[k], r.sum(), rtol=1e-13)
        np.testing.assert_allclose(m[k], mk, rtol=1e-12, atol=1e-12)
        ref = np.einsum("n,ni,nj->ij", r, Y - mk, Y - mk)
        np.testing.assert_allclose(sc[k], ref, rtol=1e-9, atol=1e-9 * np.abs(ref).max())
    assert Wk[2] == 0 and not sc[2].any()
    cheaper = gmm_mod.feature_moments_cheaper
    assert cheaper(9, 20, 0.62) and cheaper(15, 20, 0.05) and cheaper(22, 20, 0.25)
    assert not cheaper(42, 20, 0.06)


@pytest.mark.parametrize("weighted", [False, True])
def test_fit_on_features_equals_fit_on_factors(monkeypatch, weighted):
    """EM with the feature E/M-steps reaches the factor path's fit (same iterations, parameters
    to rounding), with and without data weights, and reuses its feature buffer between fits."""
    import gpsexp.dynamics.gmm_stats as gmm_mod

    rng = np.random.default_rng(8)
    Y, _, _ = _clusters(rng, n=(200, 150, 100, 80), D=5, sep=2.0)
    w = rng.uniform(0.5, 2.0, len(Y)) if weighted else None
    fits = {}
    for path, max_d in (("features", gmm_mod.FEATURE_MAX_D), ("factors", 0)):
        monkeypatch.setattr(gmm_mod, "FEATURE_MAX_D", max_d)
        fits[path] = GMM(np.random.default_rng(1), tol=1e-10).fit(Y, 4, weights=w)
    monkeypatch.undo()
    a, b = fits["factors"], fits["features"]
    assert a._phi_buffer is None and b._phi_buffer is not None
    assert a.n_iterations == b.n_iterations >= 5
    np.testing.assert_allclose(b.mu, a.mu, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(b.sigma, a.sigma, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(b.objective_history, a.objective_history, rtol=1e-11)
    buf = b._phi_buffer
    b.fit(Y[:400], 4)  # fewer points: the same buffer, a view of it
    assert b._phi_buffer is buf


def test_inference_moment_matching():
    rng = np.random.default_rng(6)
    Y, _, _ = _clusters(rng, D=3, sep=2.0)
    g = GMM(np.random.default_rng(0)).fit(Y, 3)
    Q = Y[:7]
    w = g.responsibilities(Q).mean(axis=0)
    mu0 = w @ g.mu
    S = sum(w[k] * (g.sigma[k] + np.outer(g.mu[k] - mu0, g.mu[k] - mu0)) for k in range(3))
    niw = g.inference(Q, strength=2.5)
    np.testing.assert_allclose(niw.mu0, mu0, atol=1e-10)
    np.testing.assert_allclose(niw.Phi, 2.5 * S, rtol=1e-9, atol=1e-9)
    assert niw.m == 2.5 and niw.n0 == 2.5
    nb = g.inference_batch(np.stack([Q, Y[10:17]]), strength=2.5)
    np.testing.assert_allclose(nb.Phi[0], niw.Phi, rtol=1e-10, atol=1e-10)


def test_weight_two_equals_duplicate():
    rng = np.random.default_rng(7)
    Y, _, _ = _clusters(rng, D=3, sep=2.0)
    dup = rng.random(len(Y)) < 0.3
    init = GMM(np.random.default_rng(0)).fit(Y, 3, max_iterations=1)
    p0 = (init.mu.copy(), init.sigma.copy(), init.pi.copy())
    a = GMM(tol=0.0, max_iterations=15).set_params(*p0)
    a.fit(Y, 3, weights=np.where(dup, 2.0, 1.0))
    b = GMM(tol=0.0, max_iterations=15).set_params(*p0)
    b.fit(np.concatenate([Y, Y[dup]]), 3)
    np.testing.assert_allclose(a.mu, b.mu, rtol=1e-9, atol=1e-9)
    # 15 EM iterations amplify the rounding of the two summation orders (~1e-16) to ~1e-8
    np.testing.assert_allclose(a.sigma, b.sigma, rtol=1e-7, atol=1e-10)
    np.testing.assert_allclose(a.pi, b.pi, rtol=1e-9)
    n = min(len(a.ll_history), len(b.ll_history))  # tol=0 may stop one exact-F step apart
    assert n >= 10
    np.testing.assert_allclose(a.ll_history[:n], b.ll_history[:n], rtol=1e-10)


def test_warm_start_needs_fewer_iterations():
    rng = np.random.default_rng(8)
    Y, _, _ = _clusters(rng, n=(200, 150, 100, 80), D=4, sep=2.0)
    g = GMM(np.random.default_rng(0), tol=1e-7, init="random").fit(Y, 4)
    Y2 = Y + rng.normal(scale=1e-2, size=Y.shape)
    cold = GMM(np.random.default_rng(0), tol=1e-7, init="random").fit(Y2, 4)
    g.fit(Y2, 4, warm_start=True)
    assert g.warm_started and not cold.warm_started
    assert g.n_iterations < cold.n_iterations / 2


def test_warm_start_with_changed_K():
    rng = np.random.default_rng(9)
    Y, _, _ = _clusters(rng, D=3)
    g = GMM(np.random.default_rng(0)).fit(Y, 2)
    g.fit(Y, 4)
    assert g.K == 4 and g.warm_started and np.isfinite(g.mu).all()
    g.fit(Y, 3)
    assert g.K == 3 and np.isfinite(g.sigma).all() and np.isclose(g.pi.sum(), 1.0)


def test_empty_cluster_reseeding_no_nan():
    rng = np.random.default_rng(10)
    Y, _, _ = _clusters(rng, D=3)
    g = GMM(np.random.default_rng(0))
    mu = np.array([Y[0], Y[400], Y[-1], np.full(3, 1e6)])  # the last cluster explains nothing
    g.set_params(mu, np.broadcast_to(np.eye(3), (4, 3, 3)), np.full(4, 0.25))
    g.fit(Y, 4, warm_start=True)
    assert g.reseed_iterations and g.reseed_iterations[0] == 1
    assert np.isfinite(g.mu).all() and np.isfinite(g.sigma).all() and np.all(g.pi > 0)
    assert np.abs(g.mu).max() < 100
    # cold initialization with duplicated points never produces NaN means
    Yd = np.repeat(Y[:3], 50, axis=0)
    g2 = GMM(np.random.default_rng(1)).fit(Yd, 5)
    assert np.isfinite(g2.mu).all() and np.isfinite(g2.ll_history).all()


@pytest.mark.parametrize("scale", [1e-3, 1e3])
def test_convergence_for_positive_and_negative_loglik(scale):
    rng = np.random.default_rng(11)
    Y, _, _ = _clusters(rng, D=5, sep=6.0)
    g = GMM(np.random.default_rng(0), tol=1e-6, max_iterations=500).fit(Y * scale, 3)
    F = np.asarray(g.objective_history)
    assert (F[-1] > 0) == (scale < 1)
    assert g.converged and g.n_iterations < 500
    assert abs(F[-1] - F[-2]) <= 1e-6 * max(1.0, abs(F[-1]))


def test_gmm_validation_errors():
    g = GMM(np.random.default_rng(0))
    with pytest.raises(ValueError, match="data: non-finite value at index \\(1, 0\\)"):
        g.fit(np.array([[0.0, 1.0], [np.nan, 2.0], [3.0, 4.0]]), 2)
    with pytest.raises(ValueError, match="K: 5 clusters"):
        g.fit(np.zeros((3, 2)), 5)
    with pytest.raises(ValueError, match="weights"):
        g.fit(np.random.default_rng(0).normal(size=(10, 2)), 2, weights=-np.ones(10))
    with pytest.raises(ValueError, match="not fitted"):
        g.logpdf(np.zeros((2, 2)))


def test_gmm_deterministic_and_state_dict():
    Y, _, _ = _clusters(np.random.default_rng(12), D=3, sep=2.0)
    a = GMM(np.random.default_rng(3)).fit(Y, 3)
    b = GMM(np.random.default_rng(3)).fit(Y, 3)
    np.testing.assert_array_equal(a.mu, b.mu)
    c = GMM().load_state_dict(a.state_dict())
    np.testing.assert_allclose(c.logpdf(Y[:20]), a.logpdf(Y[:20]), rtol=1e-12)


# ---------------------------------------------------------------- GMMPrior


def _rollouts(rng, N, T=12, dX=3, dU=2):
    X = np.cumsum(rng.normal(size=(N, T, dX)), axis=1)
    U = rng.normal(size=(N, T, dU))
    return X, U


def test_prior_buffer_keeps_exactly_max_trajectories():
    rng = np.random.default_rng(13)
    prior = GMMPrior(max_trajectories=7, min_samples_per_cluster=10, rng=np.random.default_rng(0))
    batches = [_rollouts(rng, 3) for _ in range(4)]
    for i, (X, U) in enumerate(batches):
        prior.update(X, U)
        assert prior.n_trajectories == min(7, 3 * (i + 1))
    allX = np.concatenate([b[0] for b in batches])
    allU = np.concatenate([b[1] for b in batches])
    np.testing.assert_array_equal(prior.points, dynamics_points(allX, allU)[-7:])
    np.testing.assert_array_equal(prior.x0, allX[-7:, 0])


@pytest.mark.parametrize("N, expected", [(1, 2), (8, 8), (30, 20)])
def test_prior_K_from_data_size(N, expected):
    # P = N * (T-1) = 11 N points, K = clip(floor(P / 10), 2, 20)
    rng = np.random.default_rng(14)
    prior = GMMPrior(max_clusters=20, min_samples_per_cluster=10, max_trajectories=50,
                     rng=np.random.default_rng(0))
    X, U = _rollouts(rng, N)
    prior.update(X, U)
    assert prior.K == expected == int(np.clip((11 * N) // 10, 2, 20))


def test_prior_eval_initial_state_and_state_dict():
    rng = np.random.default_rng(15)
    prior = GMMPrior(min_samples_per_cluster=10, rng=np.random.default_rng(0), strength=2.0)
    X, U = _rollouts(rng, 6)
    prior.update(X, U)
    pts = dynamics_points(X, U).transpose(1, 0, 2)  # (T-1, N, D)
    nb = prior.eval_batch(pts)
    for t in (0, 5):
        n1 = prior.eval(pts[t])
        np.testing.assert_allclose(nb.mu0[t], n1.mu0, atol=1e-10)
        np.testing.assert_allclose(nb.Phi[t], n1.Phi, rtol=1e-9, atol=1e-10)
        assert n1.m == n1.n0 == 2.0
    x0 = prior.initial_state()
    dX = X.shape[2]
    np.testing.assert_allclose(x0.mu0, X[:, 0].mean(0))
    np.testing.assert_allclose(x0.Phi, 2.0 * dX * np.diag(np.maximum(X[:, 0].var(0), 1e-6)))
    assert x0.m == x0.n0 == 2.0 * dX
    clone = GMMPrior().load_state_dict(prior.state_dict())
    np.testing.assert_allclose(clone.eval(pts[3]).Phi, prior.eval(pts[3]).Phi, rtol=1e-12)
    X2, U2 = _rollouts(rng, 2)
    prior.update(X2, U2)
    clone.update(X2, U2)
    np.testing.assert_allclose(clone.gmm.mu, prior.gmm.mu, rtol=1e-12)


def test_prior_generic_points_and_errors():
    rng = np.random.default_rng(16)
    prior = GMMPrior(min_samples_per_cluster=5, rng=np.random.default_rng(0))
    with pytest.raises(ValueError, match="no data yet"):
        prior.eval(np.zeros((3, 4)))
    pts = rng.normal(size=(4, 10, 4))  # e.g. policy points [x_t, pi(x_t)]
    prior.update_points(pts)
    assert prior.initial_state() is None and prior.K == 8
    with pytest.raises(ValueError, match="per-trajectory shape"):
        prior.update_points(rng.normal(size=(2, 10, 5)))
    prior.set_points(pts[:1])
    assert prior.n_trajectories == 1 and prior.K == 2


@pytest.mark.parametrize("bad", [-1.0, float("nan"), float("inf"), "D", True])
def test_prior_shrinkage_validated(bad):
    with pytest.raises(ValueError, match=r"^shrinkage: must be null .* got "):
        GMMPrior(shrinkage=bad)


@pytest.mark.parametrize("shrinkage, nu", [(None, 5.0), (0, 0.0), (2.5, 2.5)])
def test_prior_shrinkage_option(shrinkage, nu):
    # None -> D pseudo-points (D = 2 dX + dU = 5 here), a number -> that many; the GMM's clusters
    # are then the closed-form M-step (scatter_k + nu S_data + c I) / (W_k + nu) of its own
    # responsibilities at the final parameters.
    rng = np.random.default_rng(18)
    X, U = _rollouts(rng, 20, dX=2, dU=1)
    prior = GMMPrior(min_samples_per_cluster=60, shrinkage=shrinkage, tol=1e-12,
                     max_iterations=500, rng=np.random.default_rng(0))
    prior.update(X, U)
    g = prior.gmm
    assert g.shrinkage == nu and g.converged
    Y = prior.points.reshape(-1, 5)
    r = g.responsibilities(Y)
    S_data = np.cov(Y.T, bias=True)
    c = g.regularization * len(Y) / g.K
    for k in range(g.K):
        W = r[:, k].sum()
        m = r[:, k] @ Y / W
        scatter = (Y - m).T @ ((Y - m) * r[:, k, None])
        expect = (scatter + nu * S_data + c * np.eye(5)) / (W + nu)
        np.testing.assert_allclose(g.mu[k], m, rtol=1e-4, atol=1e-6)
        np.testing.assert_allclose(g.sigma[k], expect, rtol=1e-4, atol=1e-6)


def _dense_em(Y, mu, sigma, pi, iters, nu=0.0, reg=1e-6):
    """Independent EM (the math of the GMM docstring, dense, via scipy densities): returns the
    parameters after ``iters`` M-steps and the per-point log-likelihoods before each."""
    P, D = Y.shape
    K = len(pi)
    S_data = np.cov(Y.T, bias=True)
    Psi = nu * S_data + reg * P / K * np.eye(D)
    lls = []
    for _ in range(iters + 1):
        comp = np.stack([pi[k] * multivariate_normal(mu[k], sigma[k]).pdf(Y) for k in range(K)], 1)
        lls.append(np.log(comp.sum(1)).mean())
        if len(lls) > iters:
            break
        r = comp / comp.sum(1, keepdims=True)
        W = r.sum(0)
        mu = (r.T @ Y) / W[:, None]
        sigma = np.stack([((Y - mu[k]).T * r[:, k]) @ (Y - mu[k]) for k in range(K)])
        sigma = (sigma + Psi) / (W + nu)[:, None, None]
        pi = W / W.sum()
    return mu, sigma, pi, np.array(lls)


@pytest.mark.parametrize("nu", [0.0, 4.0])
def test_em_equals_dense_reference(nu):
    # overlapping clusters: every responsibility is far above the 1e-12 flush threshold
    rng = np.random.default_rng(19)
    Y, _, _ = _clusters(rng, n=(150, 120, 90), D=4, sep=1.0)
    K = 3
    mu0 = Y[rng.choice(len(Y), K, replace=False)]
    sig0 = np.broadcast_to(np.cov(Y.T), (K, 4, 4)).copy()
    pi0 = np.full(K, 1.0 / K)
    g = GMM(tol=0.0, max_iterations=8, shrinkage=nu).set_params(mu0, sig0, pi0)
    g.fit(Y, K, warm_start=True)
    assert g.n_iterations == 8 and not g.reseed_iterations
    mu, sigma, pi, lls = _dense_em(Y, mu0, sig0, pi0, 8, nu=nu)
    np.testing.assert_allclose(g.mu, mu, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(g.sigma, sigma, rtol=1e-9, atol=1e-11)
    np.testing.assert_allclose(g.pi, pi, rtol=1e-9)
    np.testing.assert_allclose(g.ll_history, lls, rtol=1e-11)
    _assert_monotone(g.objective_history)


@pytest.mark.parametrize("nu", [0.0, 3.0])
def test_objective_equals_its_definition_at_the_final_parameters(nu):
    """objective_history[-1] = sum_n log p(y_n) / W - [sum_k tr(Psi Sigma_k^-1) + nu log|Sigma_k|] / 2W
    at the fitted parameters, the trace from explicit inverses (the fit takes it from the inverse
    factors without forming a precision)."""
    rng = np.random.default_rng(23)
    Y, _, _ = _clusters(rng, n=(150, 120, 100), D=50, sep=1.5)
    g = GMM(np.random.default_rng(0), shrinkage=nu, max_iterations=6).fit(Y, 4)
    P, D = Y.shape
    Psi = nu * np.cov(Y.T, bias=True) + g.regularization * P / g.K * np.eye(D)
    trace = sum(np.trace(Psi @ np.linalg.inv(g.sigma[k])) for k in range(g.K))
    logdet = sum(np.linalg.slogdet(g.sigma[k])[1] for k in range(g.K))
    F = g.logpdf(Y).mean() - 0.5 * (trace + nu * logdet) / P
    assert g.objective_history[-1] == pytest.approx(F, rel=1e-10)


def test_high_dimensional_em_monotone_and_sparse_responsibilities():
    # D = 40 with well separated clusters: most responsibilities are flushed to exactly 0, the
    # sparse M-step must still give a monotone objective and finite, symmetric covariances.
    rng = np.random.default_rng(20)
    Y, _, _ = _clusters(rng, n=(120, 100, 90, 80), D=40, sep=1.2)
    g = GMM(np.random.default_rng(0), tol=0.0, max_iterations=25).fit(Y, 6)
    r = g.responsibilities(Y)
    assert (r == 0).mean() > 0.3
    assert not g.reseed_iterations
    _assert_monotone(g.objective_history)
    np.testing.assert_array_equal(g.sigma, np.swapaxes(g.sigma, 1, 2))
    assert np.isfinite(g.sigma).all() and np.all(np.linalg.eigvalsh(g.sigma) > 0)


def test_prior_stride_equals_full_fit_of_held_points():
    """stride s: EM on every s-th point of each trajectory, weighted s. On trajectories whose
    points are constant over blocks of s steps, that is exactly the full fit (weights = duplicates),
    from the same starting parameters; K comes from the full buffer."""
    rng = np.random.default_rng(21)
    s, n, blocks, D = 3, 4, 40, 5
    base = rng.normal(size=(n, blocks, D)) + 4.0 * (rng.random((n, blocks, 1)) < 0.5)
    pts = np.repeat(base, s, axis=1)  # (n, blocks * s, D): each point held for s steps
    init = GMM(np.random.default_rng(0)).fit(pts.reshape(-1, D), 3, max_iterations=1)
    p0 = (init.mu.copy(), init.sigma.copy(), init.pi.copy())
    fits = []
    for stride in (1, s):
        prior = GMMPrior(max_clusters=3, min_samples_per_cluster=40, shrinkage=2.0, tol=0.0,
                         max_iterations=12, stride=stride)
        prior.gmm.set_params(*p0)
        prior.update_points(pts)
        assert prior.K == 3 and prior.gmm.n_data == n * blocks * s // stride
        fits.append(prior.gmm)
    a, b = fits
    np.testing.assert_allclose(b.mu, a.mu, rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(b.sigma, a.sigma, rtol=1e-7, atol=1e-10)
    np.testing.assert_allclose(b.pi, a.pi, rtol=1e-8)
    np.testing.assert_allclose(b.ll_history, a.ll_history, rtol=1e-10)


def test_prior_stride_validated_and_checkpointed():
    for bad in (0, -2, 1.5, True, "2"):
        with pytest.raises(ValueError, match=r"^stride: must be an integer >= 1, got "):
            GMMPrior(stride=bad)
    rng = np.random.default_rng(22)
    prior = GMMPrior(min_samples_per_cluster=10, stride=4, rng=np.random.default_rng(0))
    prior.update(*_rollouts(rng, 3, dX=2, dU=1))
    back = GMMPrior().load_state_dict(prior.state_dict())
    assert back.stride == 4
    np.testing.assert_array_equal(back.gmm.mu, prior.gmm.mu)


def test_the_single_precision_e_step_fits_the_double_precision_mixture():
    """e_step="float32" (above FEATURE_MAX_D, the octopus's factor path): the same EM from the same
    start ends at the double-precision mixture to about 1e-6, its responsibilities within 1e-4 of
    the exact ones (scipy); logpdf stays in double precision (scipy to 1e-10); the prior's NIW
    from a float32 inference matches the float64 one; other values are refused by name."""
    from gpsexp.dynamics import gmm_stats as st

    rng = np.random.default_rng(21)
    D = st.FEATURE_MAX_D + 6
    means = 0.15 * rng.normal(size=(3, D))  # overlapping: responsibilities away from 0 and 1
    Y = np.concatenate([m + rng.normal(size=(200, D)) @ np.diag(rng.uniform(0.5, 1.5, D)) for m in means])
    fits = {p: GMM(rng=0, e_step=p, tol=0.0, max_iterations=8).fit(Y, 3) for p in ("float64", "float32")}
    g64, g32 = fits["float64"], fits["float32"]
    assert not np.array_equal(g32.mu, g64.mu)  # the single-precision GEMM did run
    np.testing.assert_allclose(g32.mu, g64.mu, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(g32.sigma, g64.sigma, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(g32.pi, g64.pi, atol=1e-6)
    exact = np.stack([g64.pi[k] * multivariate_normal(g64.mu[k], g64.sigma[k]).pdf(Y[:50]) for k in range(3)], 1)
    exact /= exact.sum(1, keepdims=True)
    g64._shift = g64.pi @ g64.mu
    r32 = GMM._query(g64, Y[:50], np.float32)[1]
    np.testing.assert_allclose(r32, exact, atol=1e-4)
    ref = np.log(sum(g32.pi[k] * multivariate_normal(g32.mu[k], g32.sigma[k]).pdf(Y[:20]) for k in range(3)))
    np.testing.assert_allclose(g32.logpdf(Y[:20]), ref, rtol=1e-10)
    a, b = g32.inference(Y[:40]), g64.inference(Y[:40])
    np.testing.assert_allclose(a.Phi, b.Phi, rtol=1e-5, atol=1e-8)
    with pytest.raises(ValueError, match=r"e_step: unknown precision 'float16'; allowed: float64, float32"):
        GMM(e_step="float16")
