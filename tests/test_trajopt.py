"""gpsexp.trajopt against independent truths: the augmented cost vs scipy logpdf; the KL step vs
textbook Riccati, joint-trajectory Gaussians, brute-force minimization and perturbations of the
Lagrangian E[l] + eta KL (Section 3.1); laplace_cost vs Monte Carlo; step adaptation by hand."""
import numpy as np
import pytest
from scipy.stats import multivariate_normal

from gpsexp import lqg, trajopt
from gpsexp.lingauss import LinearGaussianController, LinearGaussianDynamics, QuadraticCost
from tests.test_lqg import (_gauss_kl, _joint_gaussian, random_controller, random_cost,
                            random_dynamics, riccati, rollout)


def problem(seed=0, T=20, dX=4, dU=2):
    """prev: a noisy LQR controller of a 'holding' cost; cost: a different (target) cost."""
    rng = np.random.default_rng(seed)
    dyn = random_dynamics(rng, T, dX, dU, noise=0.05)
    hold = random_cost(rng, T, dX + dU, shift=1.0)
    prev = lqg.backward(dyn, hold)
    return prev, dyn, random_cost(rng, T, dX + dU)


def expected_total(ctrl, dyn, cost):
    mu, sigma = lqg.forward(dyn, ctrl)
    return lqg.expected_cost(cost, mu, sigma).sum()


# ----------------------------------------------------------------------------- augmented cost
def test_augmented_cost_equals_cost_over_eta_minus_logpdf():
    rng = np.random.default_rng(1)
    T, dX, dU, N = 5, 3, 2, 50
    cost = random_cost(rng, T, dX + dU)
    prev = random_controller(rng, T, dX, dU)
    eta = 0.7
    aug = trajopt.augmented_cost(cost, prev, eta)
    X = rng.standard_normal((N, T, dX))
    U = rng.standard_normal((N, T, dU))
    truth = cost.evaluate(X, U) / eta
    for t in range(T):
        mean = X[:, t] @ prev.K[t].T + prev.k[t]
        truth[:, t] -= multivariate_normal(np.zeros(dU), prev.cov[t]).logpdf(U[:, t] - mean)
    np.testing.assert_allclose(aug.evaluate(X, U), truth, rtol=1e-10, atol=1e-10)


def test_augmented_cost_rejects_bad_eta_and_shapes():
    rng = np.random.default_rng(2)
    cost = random_cost(rng, 5, 5)
    with pytest.raises(ValueError, match=r"eta: must be a finite positive number, got -1.0"):
        trajopt.augmented_cost(cost, random_controller(rng, 5, 3, 2), -1.0)
    with pytest.raises(ValueError, match=r"prev: expected T=5 and dX\+dU=5"):
        trajopt.augmented_cost(cost, random_controller(rng, 5, 4, 2), 1.0)


# ----------------------------------------------------------------------------- kl_step
def lagrangian(ctrl, prev, dyn, cost, eta):
    """E[l] + eta KL(p || prev) in closed form from lqg.forward / expected_cost / kl_divergence."""
    mu, sigma = lqg.forward(dyn, ctrl)
    return (lqg.expected_cost(cost, mu, sigma).sum()
            + eta * lqg.kl_divergence(ctrl, prev, mu, sigma))


def joint_cost_and_kl(ctrl, prev, dyn, cost):
    """(E[l], KL(p || prev)) from the joint Gaussians of whole trajectories: no lqg kernel."""
    m1, S1 = _joint_gaussian(dyn, ctrl)
    m2, S2 = _joint_gaussian(dyn, prev)
    n = dyn.dX + dyn.dU
    J = 0.0
    for t in range(dyn.T):
        m, S = m1[t * n:(t + 1) * n], S1[t * n:(t + 1) * n, t * n:(t + 1) * n]
        J += 0.5 * m @ cost.Cm[t] @ m + m @ cost.cv[t] + cost.cc[t] + 0.5 * np.sum(cost.Cm[t] * S)
    return J, _gauss_kl(m1, S1, m2, S2)


@pytest.mark.parametrize("epsilon", [0.05, 0.5, 5.0, 50.0])
def test_kl_step_meets_constraint_and_improves(epsilon):
    prev, dyn, cost = problem(T=8)
    res = trajopt.kl_step(prev, dyn, cost, epsilon)
    assert res.converged
    J_new, kl_joint = joint_cost_and_kl(res.ctrl, prev, dyn, cost)
    # the returned KL is the trajectory KL (joint-Gaussian computation), within 10% of epsilon
    np.testing.assert_allclose(res.kl, kl_joint, rtol=1e-8)
    assert abs(kl_joint - epsilon) <= 0.1 * epsilon
    J_prev, _ = joint_cost_and_kl(prev, prev, dyn, cost)
    assert J_new < J_prev
    # the returned marginals are the new controller's (joint-Gaussian diagonal blocks)
    m1, S1 = _joint_gaussian(dyn, res.ctrl)
    n = dyn.dX + dyn.dU
    np.testing.assert_allclose(res.mu, m1.reshape(dyn.T, n), rtol=1e-9, atol=1e-10)
    for t in range(dyn.T):
        np.testing.assert_allclose(res.sigma[t], S1[t * n:(t + 1) * n, t * n:(t + 1) * n],
                                   rtol=1e-9, atol=1e-10)
    # the controller is the textbook-Riccati solution of the augmented cost at the returned eta
    K, k, cov, _, _ = riccati(dyn, trajopt.augmented_cost(cost, prev, res.eta))
    np.testing.assert_allclose(res.ctrl.K, K, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(res.ctrl.k, k, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(res.ctrl.cov, cov, rtol=1e-7, atol=1e-12)
    assert res.iterations <= 8  # the dual search is efficient (Section 3.1: "a few iterations")
    assert res.trace[-1] == (res.eta, res.kl)


def test_kl_step_controller_minimizes_lagrangian_under_perturbations():
    """p* minimizes E[l] + eta KL(p || prev) over linear-Gaussian controllers (Section 3.1):
    random perturbations of K, k and cov never lower it, and it is stationary (no first-order term)."""
    prev, dyn, cost = problem(seed=3, T=10)
    res = trajopt.kl_step(prev, dyn, cost, 2.0)
    c, eta = res.ctrl, res.eta
    L0 = lagrangian(c, prev, dyn, cost, eta)
    rng = np.random.default_rng(4)

    def moved(h, dK, dk, A):
        E = np.eye(c.dU) + h * A  # cov -> E cov E^T stays SPD
        return LinearGaussianController(c.K + h * dK, c.k + h * dk, E @ c.cov @ np.swapaxes(E, 1, 2))

    for _ in range(12):
        dK = rng.standard_normal(c.K.shape)
        dk = rng.standard_normal(c.k.shape)
        A = rng.standard_normal((c.T, c.dU, c.dU))
        for h in (0.3, 0.03):
            assert lagrangian(moved(h, dK, dk, A), prev, dyn, cost, eta) > L0
        h = 1e-3
        Lp = lagrangian(moved(h, dK, dk, A), prev, dyn, cost, eta)
        Lm = lagrangian(moved(-h, dK, dk, A), prev, dyn, cost, eta)
        curvature = Lp + Lm - 2 * L0  # ~ h^2 d^T H d > 0
        assert curvature > 0
        assert abs(Lp - Lm) < 0.05 * curvature  # first-order term ~ h g^T d vanishes: g = 0


def _params_to_ctrl(theta, T, dX, dU):
    nK, nk = T * dU * dX, T * dU
    K = theta[:nK].reshape(T, dU, dX)
    k = theta[nK:nK + nk].reshape(T, dU)
    L = np.zeros((T, dU, dU))
    il = np.tril_indices(dU)
    L[:, il[0], il[1]] = theta[nK + nk:].reshape(T, -1)
    d = np.arange(dU)
    L[:, d, d] = np.exp(L[:, d, d])
    return LinearGaussianController(K, k, L @ np.swapaxes(L, 1, 2))


def test_kl_step_controller_equals_brute_force_lagrangian_minimizer():
    """Tiny problem: BFGS over (K, k, log-Cholesky of cov) of the joint-Gaussian Lagrangian
    E[l] + eta KL at the returned eta finds the same controller (and no lower value)."""
    from scipy.optimize import minimize

    T, dX, dU = 2, 2, 2
    prev, dyn, cost = problem(seed=11, T=T, dX=dX, dU=dU)
    res = trajopt.kl_step(prev, dyn, cost, 1.0)
    assert res.converged

    def objective(theta):
        J, kl = joint_cost_and_kl(_params_to_ctrl(theta, T, dX, dU), prev, dyn, cost)
        return J + res.eta * kl

    Lp = np.linalg.cholesky(prev.cov)
    d = np.arange(dU)
    Lp[:, d, d] = np.log(Lp[:, d, d])
    il = np.tril_indices(dU)
    theta0 = np.concatenate([prev.K.ravel(), prev.k.ravel(), Lp[:, il[0], il[1]].ravel()])
    opt = minimize(objective, theta0, method="BFGS", options={"gtol": 1e-7, "maxiter": 2000})
    best = _params_to_ctrl(opt.x, T, dX, dU)
    J, kl = joint_cost_and_kl(res.ctrl, prev, dyn, cost)
    assert J + res.eta * kl <= opt.fun + 1e-8
    # BFGS on finite-difference gradients may stop on "precision loss" (status 2, scipy 1.17)
    # once its line search cannot resolve the last digits; it must still have reached a
    # stationary point (here |gradient| 1.2e-7 at gtol 1e-7; allowed: 1e-6 of the objective's scale)
    assert opt.success or (opt.status == 2 and np.max(np.abs(opt.jac)) < 1e-6 * max(1.0, abs(opt.fun))), opt
    np.testing.assert_allclose(res.ctrl.K, best.K, atol=1e-5)
    np.testing.assert_allclose(res.ctrl.k, best.k, atol=1e-5)
    np.testing.assert_allclose(res.ctrl.cov, best.cov, atol=1e-5)


def test_kl_decreases_and_cost_increases_with_eta():
    """Along the dual path KL(eta) falls and E[l](eta) rises (minimizers of E + eta KL); eta -> inf
    gives back prev, eta -> 0 the unconstrained LQR controller (textbook Riccati)."""
    prev, dyn, cost = problem(seed=12, T=10)
    etas = np.logspace(-3, 7, 21)
    kls, Js = [], []
    for eta in etas:  # one backward pass at exactly this eta
        r = trajopt.kl_step(prev, dyn, cost, 1.0, eta=eta, max_iterations=1)
        assert r.eta == pytest.approx(eta, rel=1e-12) and r.iterations == 1
        J, kl = joint_cost_and_kl(r.ctrl, prev, dyn, cost)
        np.testing.assert_allclose(r.kl, kl, rtol=1e-6, atol=1e-12)
        kls.append(kl)
        Js.append(J)
        if eta == etas[0]:
            K, k, _, _, _ = riccati(dyn, cost)
            np.testing.assert_allclose(r.ctrl.K, K, rtol=1e-2, atol=1e-3)
            np.testing.assert_allclose(r.ctrl.k, k, rtol=1e-2, atol=1e-3)
        if eta == etas[-1]:
            np.testing.assert_allclose(r.ctrl.K, prev.K, atol=1e-5)
            np.testing.assert_allclose(r.ctrl.cov, prev.cov, rtol=1e-5)
    assert np.all(np.diff(kls) < 0), kls
    assert np.all(np.diff(Js) > -1e-9 * np.abs(Js[:-1])), Js
    assert kls[-1] < 1e-8 < kls[0]


def test_kl_step_carried_eta_converges_in_one_pass():
    prev, dyn, cost = problem(seed=5)
    first = trajopt.kl_step(prev, dyn, cost, 1.0, eta=100.0)
    again = trajopt.kl_step(prev, dyn, cost, 1.0, eta=first.eta)
    assert again.iterations == 1 and again.converged
    assert again.eta == first.eta


def test_kl_step_accepts_smallest_eta_when_constraint_inactive():
    prev, dyn, cost = problem(seed=6, T=10)
    res = trajopt.kl_step(prev, dyn, cost, 1e6, eta_min=1e-6)
    assert res.converged and res.eta == pytest.approx(1e-6) and res.kl < 1e6
    K, k, _, _, _ = riccati(dyn, cost)  # eta -> 0: the unconstrained LQR mean controller
    np.testing.assert_allclose(res.ctrl.K, K, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(res.ctrl.k, k, rtol=1e-4, atol=1e-6)


def test_kl_step_raises_eta_until_quu_is_pd():
    """Non-convex cost at t = 12: eta is raised until every Quu_t is PD (Section 3.1), checked with
    the textbook Riccati recursion on the augmented cost (Quu^-1 has only positive eigenvalues)."""
    prev, dyn, cost = problem(seed=7)
    dX = dyn.dX
    Cm = cost.Cm.copy()
    Cm[12, dX:, dX:] = -50.0 * np.eye(dyn.dU)  # negative-definite action block at t = 12
    bad = QuadraticCost(Cm, cost.cv, cost.cc)

    def min_quu_inv_eig(eta):
        return np.linalg.eigvalsh(riccati(dyn, trajopt.augmented_cost(bad, prev, eta))[2]).min(axis=1)

    with pytest.raises(lqg.NotPositiveDefinite, match="time step 12") as info:
        lqg.backward(dyn, trajopt.augmented_cost(bad, prev, 1e-2))
    assert info.value.t == 12
    assert min_quu_inv_eig(1e-2)[12] < 0
    for eps in (1.0, 100.0, 1e4):
        res = trajopt.kl_step(prev, dyn, bad, eps, eta=1e-2)
        assert res.converged and res.trace[0][1] == np.inf
        assert np.all(min_quu_inv_eig(res.eta) > 0)  # every Quu_t PD at the returned eta
        etas_failed = [e for e, kl in res.trace if kl == np.inf]
        for e in etas_failed:  # the passes reported non-PD really were
            assert min_quu_inv_eig(e).min() < 0, e
        assert res.eta > max(etas_failed)
        _, kl = joint_cost_and_kl(res.ctrl, prev, dyn, bad)
        np.testing.assert_allclose(res.kl, kl, rtol=1e-6)
        # either KL within 10% of eps, or KL < eps with eta within nu_tol = 0.1 (in log) of a
        # non-PD eta: "increase eta until each Quu_t becomes PD" (Section 3.1)
        near_boundary = kl < eps and np.log(res.eta / max(etas_failed)) <= 0.1
        assert abs(kl - eps) <= 0.1 * eps or near_boundary
    # the largest step is limited by positive definiteness, not by epsilon
    assert near_boundary and kl < 0.5 * eps


# ----------------------------------------------------------------------------- feedback coordinates
def _u_coordinate_pass(prev, dyn, cost, eta, policy=None, mu0=None, sigma0=None):
    """The backward/forward pass on l/eta - log prev(u|x) in the original (x, u) coordinates:
    lqg's kernel on the augmented cost as built by _neg_log_policy (what kl_step solved before)."""
    M, v, _ = trajopt._neg_log_policy(prev)
    return lqg._solve(dyn, cost.Cm, cost.cv, 1.0 / eta, M, v, policy, mu0, sigma0)


@pytest.mark.parametrize("form", [None, "paper", "reference"])
def test_feedback_coordinates_give_the_u_coordinate_solution(form):
    """kl_step solves in v = u - K_prev x; at every eta the controller, the marginals and the KL
    equal the pass in (x, u) (with the policy term of either form, too)."""
    prev, dyn, cost = problem(seed=7)
    T, dX, dU = dyn.T, dyn.dX, dyn.dU
    rng = np.random.default_rng(70)
    policy = (None if form is None else
              lqg.PolicyTerm(random_controller(rng, T, dX, dU), np.full(T, 0.7), form=form))
    mu0, sigma0 = lqg.forward(dyn, prev) if form == "paper" else (None, None)
    pb = trajopt._Problem(prev, dyn, cost, policy)
    for eta in (0.05, 2.0, 1e3):
        K, k, cov, _, mu, sigma, kl = pb.original(pb.solve(np.log(eta)))
        fail, K0, k0, cov0, _, _, _, mu0_, sigma0_ = _u_coordinate_pass(prev, dyn, cost, eta, policy, mu0, sigma0)
        assert fail < 0
        np.testing.assert_allclose(K, K0, rtol=1e-8, atol=1e-9)
        np.testing.assert_allclose(k, k0, rtol=1e-8, atol=1e-9)
        np.testing.assert_allclose(cov, cov0, rtol=1e-8, atol=1e-12)
        np.testing.assert_allclose(mu, mu0_, rtol=1e-8, atol=1e-9)
        np.testing.assert_allclose(sigma, sigma0_, rtol=1e-8, atol=1e-10)
        kl0 = lqg.kl_divergence(LinearGaussianController(K0, k0, cov0), prev, mu0_, sigma0_)
        np.testing.assert_allclose(kl, kl0, rtol=1e-7, atol=1e-10)


def _unstable_problem(rho, T=400, gain=100.0, var=2e-4, seed=0):
    """prev with stiff gains (|K| ~ gain) and small covariance var I whose closed loop under dyn
    has spectral radius rho at every step (rho^T over the horizon): the walker's situation."""
    rng = np.random.default_rng(seed)
    dX, dU = 4, 2
    Kp = np.tile(gain * rng.normal(size=(dU, dX)) / np.sqrt(dX), (T, 1, 1))
    B = 0.01 * rng.normal(size=(dX, dU))
    Q, _ = np.linalg.qr(rng.normal(size=(dX, dX)))
    A = Q @ np.diag(rho * np.array([1.0, 0.9, 0.8, 0.7])) @ Q.T - B @ Kp[0]
    dyn = LinearGaussianDynamics(np.tile(np.concatenate([A, B], 1), (T - 1, 1, 1)), np.zeros((T - 1, dX)),
                                 np.tile(1e-6 * np.eye(dX), (T - 1, 1, 1)), np.zeros(dX), 1e-4 * np.eye(dX))
    cost = QuadraticCost(np.tile(np.diag([1.0] * dX + [1e-4] * dU), (T, 1, 1)), np.zeros((T, dX + dU)),
                         np.zeros(T))
    prev = LinearGaussianController(Kp, 0.01 * rng.normal(size=(T, dU)), np.tile(var * np.eye(dU), (T, 1, 1)))
    return prev, dyn, cost


def test_kl_step_with_an_unstable_closed_loop_over_a_long_horizon():
    """Closed-loop spectral radius 1.05 over T = 400 (1.05^400 ~ 3e8), |K| ~ 100, covariance
    2e-4: in (x, u) the x-block of -log prev (K^T P K ~ 1e7) must cancel in the value function,
    and the amplified rounding makes Quu non-PD even at eta = 1e14 (the walker failed so at
    iteration 10). kl_step's feedback coordinates have nothing to cancel: it converges, and the
    KL it reports is the closed-form KL of the controller it returns."""
    prev, dyn, cost = _unstable_problem(1.05)
    assert _u_coordinate_pass(prev, dyn, cost, 1e14)[0] >= 0  # the (x, u) pass fails
    for eps in (1e-2, 1.0):
        res = trajopt.kl_step(prev, dyn, cost, eps)
        assert res.converged and abs(res.kl - eps) <= 0.1 * eps
        mu, sigma = lqg.forward(dyn, res.ctrl)
        np.testing.assert_allclose(lqg.kl_divergence(res.ctrl, prev, mu, sigma), res.kl, rtol=1e-4)


def test_kl_step_extrapolates_until_bracketed():
    """Far from the root (KL(eta = 1) ~ 300 times epsilon, the root near eta = 1e6), the search
    extrapolates along the latest secant: a handful of backward passes (a three-point fit
    extrapolated past its points turned back and the search crept in steps of 0.1 in log eta:
    28-35 passes here)."""
    prev, dyn, cost = _unstable_problem(1.03)
    for eps in (1e-2, 1.0):
        res = trajopt.kl_step(prev, dyn, cost, eps)
        assert res.converged and res.eta > 1e5
        assert res.iterations <= 12, res.trace


def test_kl_step_not_converged_returns_best_feasible():
    prev, dyn, cost = problem(seed=8)
    res = trajopt.kl_step(prev, dyn, cost, 1.0, eta=1e6, max_iterations=2)
    assert not res.converged and res.iterations == 2
    kls = [kl for _, kl in res.trace]
    feasible = [kl for kl in kls if kl <= 1.0]
    assert res.kl == (max(feasible) if feasible else min(kls))


def test_kl_step_validates_arguments():
    prev, dyn, cost = problem(seed=9, T=5)
    with pytest.raises(ValueError, match=r"epsilon: must be a finite positive number, got 0.0"):
        trajopt.kl_step(prev, dyn, cost, 0.0)
    with pytest.raises(ValueError, match=r"eta: must be a finite positive number, got nan"):
        trajopt.kl_step(prev, dyn, cost, 1.0, eta=float("nan"))
    with pytest.raises(ValueError, match=r"eta_min: must be < eta_max"):
        trajopt.kl_step(prev, dyn, cost, 1.0, eta_min=10.0, eta_max=1.0)
    with pytest.raises(ValueError, match=r"max_iterations: must be >= 1"):
        trajopt.kl_step(prev, dyn, cost, 1.0, max_iterations=0)
    with pytest.raises(ValueError, match=r"rtol: must be in \(0, 1\)"):
        trajopt.kl_step(prev, dyn, cost, 1.0, rtol=1.5)
    with pytest.raises(ValueError, match=r"slope: must be a finite negative number .*, got 0.5"):
        trajopt.kl_step(prev, dyn, cost, 1.0, slope=0.5)


class _PowerLaw(trajopt._Problem):
    """A problem whose KL is exactly exp(a) eta^b (the solve's controller is the real one at eta):
    the search's measured slope must be b."""
    a, b = 3.0, -1.6

    def solve(self, nu):
        sol = super().solve(nu)
        return (*sol[:-1], float(np.exp(self.a + self.b * nu)))


def test_kl_step_measures_the_slope_and_a_carried_slope_saves_a_pass(monkeypatch):
    """The returned slope is d log KL / d log eta of the passes nearest the root (exactly b on a power
    law); carried to the next call, the first extrapolation lands on the root: 2 passes where the
    default slope -1 needs 3."""
    monkeypatch.setattr(trajopt, "_Problem", _PowerLaw)
    prev, dyn, cost = problem(seed=5, T=6)
    eps = float(np.exp(_PowerLaw.a + _PowerLaw.b * np.log(2.0)))  # the root at eta = 2
    first = trajopt.kl_step(prev, dyn, cost, eps, eta=0.2)
    assert first.converged and first.slope == pytest.approx(_PowerLaw.b, rel=1e-9)
    cold = trajopt.kl_step(prev, dyn, cost, eps, eta=20.0)
    warm = trajopt.kl_step(prev, dyn, cost, eps, eta=20.0, slope=first.slope)
    assert cold.iterations == 3 and warm.iterations == 2
    assert warm.eta == pytest.approx(2.0, rel=1e-9)
    one = trajopt.kl_step(prev, dyn, cost, eps, eta=2.0, slope=-0.7)  # accepted at once: nothing measured
    assert one.iterations == 1 and one.slope == -0.7
    steep = trajopt.kl_step(prev, dyn, cost, eps, eta=2.0 * np.e, slope=-40.0)  # clipped to -2.5
    # KL(2e) = eps e^-1.6 below eps: the second pass at nu - 1.6 / 2.5, by the clipped slope
    assert steep.trace[1][0] == pytest.approx(2.0 * np.e * np.exp(-1.6 / 2.5), rel=1e-9)


# ----------------------------------------------------------------------------- laplace cost, adapt_step
def test_laplace_cost_matches_monte_carlo():
    """laplace_cost = E[sum_t l_t] under the controller and the linear-Gaussian dynamics."""
    prev, dyn, cost = problem(seed=10, T=8)
    rng = np.random.default_rng(20)
    N = 20000
    X, U = rollout(rng, dyn, prev, N)
    total = cost.evaluate(X, U).sum(axis=1)
    J = trajopt.laplace_cost(prev, dyn, cost)
    assert abs(total.mean() - J) <= 4 * total.std() / np.sqrt(N)


def test_adapt_step_rules():
    # actual ~ predicted: the model is trustworthy -> grow by the maximal factor 5
    assert trajopt.adapt_step(10.0, 8.0, 8.0, 1.0) == pytest.approx(5.0)
    # actual = half of predicted: pred / (2 (pred - act)) = 2 / (2 * 1) = 1
    assert trajopt.adapt_step(10.0, 8.0, 9.0, 1.0) == pytest.approx(1.0)
    # no actual improvement: factor 0.5
    assert trajopt.adapt_step(10.0, 8.0, 10.0, 1.0) == pytest.approx(0.5)
    # actual << predicted (cost went up a lot): shrink by the minimal factor 0.1
    assert trajopt.adapt_step(10.0, 8.0, 30.0, 1.0) == pytest.approx(0.1)
    # clipping of the multiplier itself
    assert trajopt.adapt_step(10.0, 8.0, 8.0, 4.0) == pytest.approx(10.0)
    assert trajopt.adapt_step(10.0, 8.0, 30.0, 0.05) == pytest.approx(0.01)
    assert trajopt.adapt_step(10.0, 8.0, 8.0, 1.0, max_mult=3.0) == pytest.approx(3.0)
    assert trajopt.adapt_step(10.0, 8.0, 30.0, 1.0, min_mult=0.5) == pytest.approx(0.5)
    # J_act = +inf (the new fit's forward pass diverged): actual improvement -inf, smallest change
    assert trajopt.adapt_step(10.0, 8.0, float("inf"), 1.0) == pytest.approx(0.1)
    assert trajopt.adapt_step(10.0, 12.0, float("inf"), 1.0) == pytest.approx(0.1)  # predicted < 0 too
    assert trajopt.adapt_step(10.0, 8.0, float("inf"), 1.0, min_mult=0.5) == pytest.approx(0.5)


def test_adapt_step_validates():
    with pytest.raises(ValueError, match=r"J_act: must be finite or \+inf, got nan"):
        trajopt.adapt_step(1.0, 0.5, float("nan"), 1.0)
    with pytest.raises(ValueError, match=r"J_act: must be finite or \+inf, got -inf"):
        trajopt.adapt_step(1.0, 0.5, -float("inf"), 1.0)
    with pytest.raises(ValueError, match=r"J_prev: must be finite, got inf"):
        trajopt.adapt_step(float("inf"), 0.5, 0.5, 1.0)
    with pytest.raises(ValueError, match=r"step_mult: must be positive"):
        trajopt.adapt_step(1.0, 0.5, 0.5, 0.0)
    with pytest.raises(ValueError, match=r"min_mult, max_mult"):
        trajopt.adapt_step(1.0, 0.5, 0.5, 1.0, min_mult=2.0, max_mult=1.0)


# ----------------------------------------------------------------------------- reused work arrays
def test_a_step_result_is_not_overwritten_by_the_next_step_of_the_same_shape():
    """kl_step reuses its work arrays between calls of one shape (per thread); what it returns
    is its own: a second step (another problem, same shape) leaves the first result as it was,
    and each equals the step solved alone in a fresh thread (fresh work arrays)."""
    import threading

    first, second = problem(seed=3), problem(seed=4)
    r1 = trajopt.kl_step(*first, 0.5)
    saved = {n: np.array(a, copy=True) for n, a in (("K", r1.ctrl.K), ("k", r1.ctrl.k), ("cov", r1.ctrl.cov),
                                                     ("chol", r1.ctrl.chol), ("mu", r1.mu), ("sigma", r1.sigma))}
    r2 = trajopt.kl_step(*second, 0.5)
    for n, a in (("K", r1.ctrl.K), ("k", r1.ctrl.k), ("cov", r1.ctrl.cov), ("chol", r1.ctrl.chol),
                 ("mu", r1.mu), ("sigma", r1.sigma)):
        np.testing.assert_array_equal(a, saved[n], err_msg=n)
    alone = {}
    t = threading.Thread(target=lambda: alone.update(r=trajopt.kl_step(*second, 0.5)))
    t.start()
    t.join()
    np.testing.assert_array_equal(alone["r"].ctrl.K, r2.ctrl.K)
    np.testing.assert_array_equal(alone["r"].sigma, r2.sigma)
    assert alone["r"].eta == r2.eta and alone["r"].kl == r2.kl


def test_the_best_pass_survives_the_passes_after_it():
    """The dual search keeps its best solution in one workspace while later passes write the
    other: a search that does not converge (max_iterations=3) returns the best of its passes,
    exactly the pass at that eta solved on its own."""
    prev, dyn, cost = problem(seed=5)
    res = trajopt.kl_step(prev, dyn, cost, 0.3, max_iterations=3, rtol=1e-6, slope=-1.0)
    assert not res.converged and len(res.trace) == 3
    assert res.eta != res.trace[-1][0]  # the best is an earlier pass: the last one wrote the other arrays
    pb = trajopt._Problem(prev, dyn, cost)
    K, k, cov, _, mu, sigma, kl = pb.original(pb.solve(np.log(res.eta)))
    np.testing.assert_array_equal(res.ctrl.K, K)
    np.testing.assert_array_equal(res.sigma, sigma)
    assert res.kl == kl
