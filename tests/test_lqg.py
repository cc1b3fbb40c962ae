"""gpsexp.lqg against independent truths: textbook Riccati, Monte Carlo, joint-Gaussian KL."""
import numpy as np
import pytest
from scipy.stats import multivariate_normal

from gpsexp import lqg
from gpsexp.lingauss import LinearGaussianController, LinearGaussianDynamics, QuadraticCost


# ----------------------------------------------------------------------------- generators
def random_dynamics(rng, T, dX, dU, noise=0.1):
    """Time-varying linear-Gaussian dynamics, state matrix of spectral norm 0.95, PD noise."""
    n = dX + dU
    Fm = rng.standard_normal((T - 1, dX, n)) * 0.5
    Fm[:, :, :dX] *= 0.95 / np.linalg.norm(Fm[:, :, :dX], ord=2, axis=(1, 2))[:, None, None]
    fv = rng.standard_normal((T - 1, dX)) * 0.3
    A = rng.standard_normal((T - 1, dX, dX))
    cov = noise * (A @ A.transpose(0, 2, 1) / dX + 0.5 * np.eye(dX))
    B = rng.standard_normal((dX, dX))
    x0cov = 0.2 * (B @ B.T / dX + 0.5 * np.eye(dX))
    return LinearGaussianDynamics(Fm, fv, cov, rng.standard_normal(dX), x0cov)


def random_cost(rng, T, n, shift=0.5):
    """PD Cm with cross terms, linear and constant terms."""
    A = rng.standard_normal((T, n, n))
    Cm = A @ A.transpose(0, 2, 1) / n + shift * np.eye(n)
    return QuadraticCost(Cm, rng.standard_normal((T, n)), rng.standard_normal(T))


def random_controller(rng, T, dX, dU, scale=0.3):
    A = rng.standard_normal((T, dU, dU))
    cov = scale * (A @ A.transpose(0, 2, 1) / dU + 0.5 * np.eye(dU))
    return LinearGaussianController(rng.standard_normal((T, dU, dX)) * 0.3,
                                    rng.standard_normal((T, dU)), cov)


def rollout(rng, dyn, ctrl, N):
    """N trajectories: X (N, T, dX), U (N, T, dU)."""
    T, dX, dU = dyn.T, dyn.dX, dyn.dU
    X = np.empty((N, T, dX))
    U = np.empty((N, T, dU))
    X[:, 0] = rng.multivariate_normal(dyn.x0mu, dyn.x0cov, size=N)
    for t in range(T):
        U[:, t] = X[:, t] @ ctrl.K[t].T + ctrl.k[t] + rng.standard_normal((N, dU)) @ ctrl.chol[t].T
        if t < T - 1:
            Z = np.concatenate([X[:, t], U[:, t]], axis=1)
            X[:, t + 1] = (Z @ dyn.Fm[t].T + dyn.fv[t]
                           + rng.multivariate_normal(np.zeros(dX), dyn.cov[t], size=N))
    return X, U


def riccati(dyn, cost):
    """Textbook finite-horizon LQR in (A, B, Q, R, N, q, r, c) form, V_T = 0, np.linalg.solve.

    l = 1/2 x'Qx + 1/2 u'Ru + x'Nu + q'x + r'u (+const), x' = A x + B u + c.
    Returns K, k, H^-1 (the max-ent covariance), P (Vxx), p (Vx).
    """
    T, dX, dU = dyn.T, dyn.dX, dyn.dU
    P, p = np.zeros((dX, dX)), np.zeros(dX)
    Ks, ks, covs, Ps, ps = [], [], [], [], []
    for t in range(T - 1, -1, -1):
        C, c = cost.Cm[t], cost.cv[t]
        Q, R, N = C[:dX, :dX], C[dX:, dX:], C[:dX, dX:]
        q, r = c[:dX], c[dX:]
        if t < T - 1:
            A, B, f = dyn.Fm[t][:, :dX], dyn.Fm[t][:, dX:], dyn.fv[t]
        else:
            A, B, f = np.zeros((dX, dX)), np.zeros((dX, dU)), np.zeros(dX)
        H = R + B.T @ P @ B
        G = N.T + B.T @ P @ A
        h = r + B.T @ (P @ f + p)
        K = -np.linalg.solve(H, G)
        k = -np.linalg.solve(H, h)
        P, p = Q + A.T @ P @ A + G.T @ K, q + A.T @ (P @ f + p) + G.T @ k
        Ks.append(K), ks.append(k), covs.append(np.linalg.inv(H)), Ps.append(P), ps.append(p)
    return tuple(np.array(a[::-1]) for a in (Ks, ks, covs, Ps, ps))


# ----------------------------------------------------------------------------- backward
@pytest.mark.parametrize("T,dX,dU,seed", [(1, 3, 2, 0), (2, 2, 1, 1), (12, 5, 3, 2), (30, 8, 4, 3)])
def test_backward_equals_textbook_riccati(T, dX, dU, seed):
    rng = np.random.default_rng(seed)
    dyn = random_dynamics(rng, T, dX, dU)
    cost = random_cost(rng, T, dX + dU)
    ctrl, value = lqg.backward_with_value(dyn, cost)
    K, k, cov, P, p = riccati(dyn, cost)
    np.testing.assert_allclose(ctrl.K, K, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(ctrl.k, k, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(ctrl.cov, cov, rtol=1e-9, atol=1e-12)  # cov = Quu^-1
    np.testing.assert_allclose(value.Vxx, P, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(value.Vx, p, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(ctrl.chol @ np.swapaxes(ctrl.chol, 1, 2), ctrl.cov, atol=1e-12)
    assert isinstance(lqg.backward(dyn, cost), LinearGaussianController)


def test_backward_controller_minimizes_max_entropy_objective():
    """Eq. (2): backward's controller minimizes E[l] - H(p); perturbations of K, k, cov do worse."""
    rng = np.random.default_rng(4)
    T, dX, dU = 6, 3, 2
    dyn = random_dynamics(rng, T, dX, dU)
    cost = random_cost(rng, T, dX + dU)

    def objective(c):
        mu, sigma = lqg.forward(dyn, c)
        return lqg.expected_cost(cost, mu, sigma).sum() - 0.5 * c.logdet.sum()

    ctrl = lqg.backward(dyn, cost)
    J = objective(ctrl)
    for _ in range(20):
        A = np.eye(dU) + 0.05 * rng.standard_normal((T, dU, dU))
        other = LinearGaussianController(ctrl.K + 0.05 * rng.standard_normal(ctrl.K.shape),
                                         ctrl.k + 0.05 * rng.standard_normal(ctrl.k.shape),
                                         A @ ctrl.cov @ np.swapaxes(A, 1, 2))
        assert objective(other) > J


def test_backward_not_positive_definite_reports_time_step():
    rng = np.random.default_rng(5)
    T, dX, dU = 8, 3, 2
    dyn = random_dynamics(rng, T, dX, dU)
    cost = random_cost(rng, T, dX + dU)
    Cm = cost.Cm.copy()
    Cm[5, dX:, dX:] = -10.0 * np.eye(dU)
    bad = QuadraticCost(Cm, cost.cv, cost.cc)
    with pytest.raises(lqg.NotPositiveDefinite, match="time step 5") as info:
        lqg.backward(dyn, bad)
    assert info.value.t == 5
    assert isinstance(info.value, ValueError)


def test_backward_rejects_incompatible_cost():
    rng = np.random.default_rng(6)
    dyn = random_dynamics(rng, 5, 3, 2)
    with pytest.raises(ValueError, match=r"cost: expected T=5, dX\+dU=5"):
        lqg.backward(dyn, random_cost(rng, 4, 5))
    with pytest.raises(ValueError, match=r"cost: expected T=5, dX\+dU=5"):
        lqg.backward(dyn, random_cost(rng, 5, 6))


# ----------------------------------------------------------------------------- forward / cost
def _assert_moments(X, mu, sigma, z=5.0):
    """Sample mean/cov of X (N, d) match (mu, sigma) within z standard errors."""
    N = X.shape[0]
    sd = np.sqrt(np.diag(sigma))
    assert np.all(np.abs(X.mean(0) - mu) <= z * sd / np.sqrt(N))
    se_cov = np.sqrt((np.outer(sd, sd) ** 2 + sigma ** 2) / N)
    assert np.all(np.abs(np.cov(X.T) - sigma) <= z * se_cov)


def test_forward_marginals_match_monte_carlo():
    rng = np.random.default_rng(7)
    T, dX, dU, N = 6, 3, 2, 40000
    dyn = random_dynamics(rng, T, dX, dU)
    ctrl = random_controller(rng, T, dX, dU)
    mu, sigma = lqg.forward(dyn, ctrl)
    assert mu.shape == (T, dX + dU) and sigma.shape == (T, dX + dU, dX + dU)
    X, U = rollout(rng, dyn, ctrl, N)
    Z = np.concatenate([X, U], axis=2)
    for t in range(T):
        _assert_moments(Z[:, t], mu[t], sigma[t])


def test_forward_exact_recursion_small_case():
    """T=2 by hand: x1 = Fm [x0; K0 x0 + k0] + fv."""
    rng = np.random.default_rng(8)
    dyn = random_dynamics(rng, 2, 2, 1)
    ctrl = random_controller(rng, 2, 2, 1)
    mu, sigma = lqg.forward(dyn, ctrl)
    G = np.vstack([np.eye(2), ctrl.K[0]])  # z0 = G x0 + [0; k0] + [0; noise]
    Sz0 = G @ dyn.x0cov @ G.T
    Sz0[2:, 2:] += ctrl.cov[0]
    np.testing.assert_allclose(sigma[0], Sz0, atol=1e-12)
    mz0 = G @ dyn.x0mu + np.r_[0, 0, ctrl.k[0]]
    np.testing.assert_allclose(mu[0], mz0, atol=1e-12)
    np.testing.assert_allclose(mu[1, :2], dyn.Fm[0] @ mz0 + dyn.fv[0], atol=1e-12)
    np.testing.assert_allclose(sigma[1, :2, :2], dyn.Fm[0] @ Sz0 @ dyn.Fm[0].T + dyn.cov[0],
                               atol=1e-12)


def test_expected_cost_matches_monte_carlo():
    rng = np.random.default_rng(9)
    T, dX, dU, N = 5, 3, 2, 40000
    dyn = random_dynamics(rng, T, dX, dU)
    ctrl = random_controller(rng, T, dX, dU)
    cost = random_cost(rng, T, dX + dU)
    mu, sigma = lqg.forward(dyn, ctrl)
    J = lqg.expected_cost(cost, mu, sigma)
    X, U = rollout(rng, dyn, ctrl, N)
    L = cost.evaluate(X, U)
    assert J.shape == (T,)
    assert np.all(np.abs(L.mean(0) - J) <= 5 * L.std(0) / np.sqrt(N))


def test_expected_cost_rejects_bad_marginals():
    rng = np.random.default_rng(10)
    cost = random_cost(rng, 4, 5)
    with pytest.raises(ValueError, match=r"mu: expected shape \(4, 5\)"):
        lqg.expected_cost(cost, np.zeros((4, 6)), np.zeros((4, 5, 5)))
    with pytest.raises(ValueError, match=r"sigma: expected shape \(4, 5, 5\)"):
        lqg.expected_cost(cost, np.zeros((4, 5)), np.zeros((3, 5, 5)))


# ----------------------------------------------------------------------------- KL
def _joint_gaussian(dyn, ctrl):
    """Mean and covariance of tau = (x_0, u_0, ..., x_{T-1}, u_{T-1}) via tau = m + A eps."""
    T, dX, dU = dyn.T, dyn.dX, dyn.dU
    n_eps = T * dX + T * dU
    means, rows = [], []
    col = 0
    x_m = dyn.x0mu.copy()
    x_A = np.zeros((dX, n_eps))
    x_A[:, col:col + dX] = np.linalg.cholesky(dyn.x0cov)
    col += dX
    for t in range(T):
        u_m = ctrl.K[t] @ x_m + ctrl.k[t]
        u_A = ctrl.K[t] @ x_A
        u_A[:, col:col + dU] += ctrl.chol[t]
        col += dU
        means += [x_m, u_m]
        rows += [x_A, u_A]
        if t < T - 1:
            F = dyn.Fm[t]
            x_m = F[:, :dX] @ x_m + F[:, dX:] @ u_m + dyn.fv[t]
            x_A = F[:, :dX] @ x_A + F[:, dX:] @ u_A
            x_A[:, col:col + dX] += np.linalg.cholesky(dyn.cov[t])
            col += dX
    A = np.vstack(rows)
    return np.concatenate(means), A @ A.T


def _gauss_kl(m1, S1, m2, S2):
    d = m1.size
    S2inv = np.linalg.inv(S2)
    dm = m2 - m1
    return 0.5 * (np.trace(S2inv @ S1) + dm @ S2inv @ dm - d
                  + np.linalg.slogdet(S2)[1] - np.linalg.slogdet(S1)[1])


def test_kl_equals_joint_trajectory_gaussian_kl():
    rng = np.random.default_rng(11)
    T, dX, dU = 4, 2, 2
    dyn = random_dynamics(rng, T, dX, dU, noise=0.3)
    new = random_controller(rng, T, dX, dU)
    old = random_controller(rng, T, dX, dU, scale=0.6)
    mu, sigma = lqg.forward(dyn, new)
    kl = lqg.kl_divergence(new, old, mu, sigma)
    m1, S1 = _joint_gaussian(dyn, new)
    m2, S2 = _joint_gaussian(dyn, old)
    assert kl > 0.1
    np.testing.assert_allclose(kl, _gauss_kl(m1, S1, m2, S2), rtol=1e-8)
    # the joint construction itself reproduces the forward marginals
    n = dX + dU
    for t in range(T):
        np.testing.assert_allclose(m1[t * n:(t + 1) * n], mu[t], atol=1e-10)
        np.testing.assert_allclose(S1[t * n:(t + 1) * n, t * n:(t + 1) * n], sigma[t], atol=1e-10)
    per_step = lqg.kl_divergence(new, old, mu, sigma, per_step=True)
    assert per_step.shape == (T,) and np.all(per_step >= 0)
    np.testing.assert_allclose(per_step.sum(), kl, rtol=1e-12)


def test_kl_matches_monte_carlo_log_ratio():
    rng = np.random.default_rng(12)
    T, dX, dU, N = 6, 3, 2, 20000
    dyn = random_dynamics(rng, T, dX, dU)
    new = random_controller(rng, T, dX, dU)
    old = random_controller(rng, T, dX, dU, scale=0.5)
    mu, sigma = lqg.forward(dyn, new)
    X, U = rollout(rng, dyn, new, N)
    log_ratio = np.zeros(N)
    for t in range(T):  # dynamics terms cancel in log p_new(tau) - log p_old(tau)
        for c, sign in ((new, 1.0), (old, -1.0)):
            resid = U[:, t] - X[:, t] @ c.K[t].T - c.k[t]
            log_ratio += sign * multivariate_normal(np.zeros(dU), c.cov[t]).logpdf(resid)
    kl = lqg.kl_divergence(new, old, mu, sigma)
    assert abs(log_ratio.mean() - kl) <= 5 * log_ratio.std() / np.sqrt(N)


def test_kl_of_identical_controllers_is_zero():
    rng = np.random.default_rng(13)
    dyn = random_dynamics(rng, 7, 4, 3)
    ctrl = random_controller(rng, 7, 4, 3)
    mu, sigma = lqg.forward(dyn, ctrl)
    copy = LinearGaussianController(ctrl.K.copy(), ctrl.k.copy(), ctrl.cov.copy())
    assert abs(lqg.kl_divergence(ctrl, copy, mu, sigma)) < 1e-10


def test_kl_rejects_mismatched_inputs():
    rng = np.random.default_rng(14)
    a = random_controller(rng, 5, 3, 2)
    b = random_controller(rng, 5, 4, 2)
    with pytest.raises(ValueError, match=r"old: expected \(T, dX, dU\) = \(5, 3, 2\)"):
        lqg.kl_divergence(a, b, np.zeros((5, 5)), np.zeros((5, 5, 5)))
    with pytest.raises(ValueError, match=r"mu: expected shape \(5, 5\)"):
        lqg.kl_divergence(a, a, np.zeros((5, 4)), np.zeros((5, 5, 5)))
    dyn = random_dynamics(rng, 5, 4, 2)
    with pytest.raises(ValueError, match=r"controller: expected \(T, dX, dU\) = \(5, 4, 2\)"):
        lqg.forward(dyn, a)


def test_non_contiguous_inputs_give_same_results():
    rng = np.random.default_rng(15)
    T, dX, dU = 6, 3, 2
    dyn = random_dynamics(rng, T, dX, dU)
    cost = random_cost(rng, T, dX + dU)
    f = np.asfortranarray
    dyn_f = LinearGaussianDynamics(f(dyn.Fm), f(dyn.fv), f(dyn.cov), dyn.x0mu, f(dyn.x0cov))
    cost_f = QuadraticCost(f(cost.Cm), f(cost.cv), cost.cc)
    assert not dyn_f.Fm.flags.c_contiguous and not cost_f.cv.flags.c_contiguous
    a, b = lqg.backward(dyn, cost), lqg.backward(dyn_f, cost_f)
    np.testing.assert_array_equal(a.K, b.K)
    np.testing.assert_array_equal(lqg.forward(dyn, a)[1], lqg.forward(dyn_f, b)[1])
