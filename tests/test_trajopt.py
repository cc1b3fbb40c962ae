"""gpsexp.trajopt: augmented cost vs scipy logpdf, the KL-constrained step, step adaptation."""
import numpy as np
import pytest
from scipy.stats import multivariate_normal

from gpsexp import lqg, trajopt
from gpsexp.lingauss import LinearGaussianController, QuadraticCost
from tests.test_lqg import random_controller, random_cost, random_dynamics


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
@pytest.mark.parametrize("epsilon", [0.05, 0.5, 5.0, 50.0])
def test_kl_step_meets_constraint_and_improves(epsilon):
    prev, dyn, cost = problem()
    res = trajopt.kl_step(prev, dyn, cost, epsilon)
    assert res.converged
    assert abs(res.kl - epsilon) <= 0.1 * epsilon
    mu, sigma = lqg.forward(dyn, res.ctrl)
    np.testing.assert_allclose(res.mu, mu)
    np.testing.assert_allclose(res.sigma, sigma)
    np.testing.assert_allclose(lqg.kl_divergence(res.ctrl, prev, mu, sigma), res.kl, rtol=1e-10)
    assert expected_total(res.ctrl, dyn, cost) < expected_total(prev, dyn, cost)
    # the controller is the Lagrangian minimizer at the returned eta (Section 3.1)
    ref = lqg.backward(dyn, trajopt.augmented_cost(cost, prev, res.eta))
    np.testing.assert_allclose(res.ctrl.K, ref.K, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(res.ctrl.cov, ref.cov, rtol=1e-8, atol=1e-12)
    assert res.iterations == len(res.trace) <= 8
    assert res.trace[-1] == (res.eta, res.kl)


def test_kl_step_solution_beats_feasible_perturbations():
    """p* minimizes E[l] + eta KL, so no perturbed controller with KL <= KL(p*) costs less."""
    prev, dyn, cost = problem(seed=3)
    res = trajopt.kl_step(prev, dyn, cost, 2.0)
    J = expected_total(res.ctrl, dyn, cost)
    rng = np.random.default_rng(4)
    checked = 0
    for _ in range(40):
        c = res.ctrl
        other = LinearGaussianController(c.K + 0.02 * rng.standard_normal(c.K.shape),
                                         c.k + 0.02 * rng.standard_normal(c.k.shape), c.cov)
        mu, sigma = lqg.forward(dyn, other)
        if lqg.kl_divergence(other, prev, mu, sigma) <= res.kl:
            checked += 1
            assert lqg.expected_cost(cost, mu, sigma).sum() > J
        # and the Lagrangian is minimal whatever the KL
        lag = lqg.expected_cost(cost, mu, sigma).sum() + res.eta * lqg.kl_divergence(other, prev, mu, sigma)
        assert lag > J + res.eta * res.kl
    assert checked > 0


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
    lqr = lqg.backward(dyn, cost)  # eta -> 0: the unconstrained LQR mean controller
    np.testing.assert_allclose(res.ctrl.K, lqr.K, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(res.ctrl.k, lqr.k, rtol=1e-4, atol=1e-6)


def test_kl_step_raises_eta_until_quu_is_pd():
    prev, dyn, cost = problem(seed=7)
    dX = dyn.dX
    Cm = cost.Cm.copy()
    Cm[12, dX:, dX:] = -50.0 * np.eye(dyn.dU)  # negative-definite action block at t = 12
    bad = QuadraticCost(Cm, cost.cv, cost.cc)
    with pytest.raises(lqg.NotPositiveDefinite, match="time step 12") as info:
        lqg.backward(dyn, trajopt.augmented_cost(bad, prev, 1e-2))
    assert info.value.t == 12
    for eps in (1.0, 100.0, 1e4):
        res = trajopt.kl_step(prev, dyn, bad, eps, eta=1e-2)
        assert res.converged and res.trace[0][1] == np.inf
        assert np.all(np.linalg.eigvalsh(res.ctrl.cov) > 0)
        etas_failed = [e for e, kl in res.trace if kl == np.inf]
        assert res.eta > max(etas_failed)
        # either KL within 10% of eps, or KL < eps with eta within nu_tol = 0.1 (in log) of a
        # non-PD eta: "increase eta until each Quu_t becomes PD" (Section 3.1)
        near_boundary = res.kl < eps and np.log(res.eta / max(etas_failed)) <= 0.1
        assert abs(res.kl - eps) <= 0.1 * eps or near_boundary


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


# ----------------------------------------------------------------------------- laplace cost, adapt_step
def test_laplace_cost_is_sum_of_expected_cost():
    prev, dyn, cost = problem(seed=10)
    assert trajopt.laplace_cost(prev, dyn, cost) == pytest.approx(expected_total(prev, dyn, cost))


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


def test_adapt_step_validates():
    with pytest.raises(ValueError, match=r"J_act: must be finite, got nan"):
        trajopt.adapt_step(1.0, 0.5, float("nan"), 1.0)
    with pytest.raises(ValueError, match=r"step_mult: must be positive"):
        trajopt.adapt_step(1.0, 0.5, 0.5, 0.0)
    with pytest.raises(ValueError, match=r"min_mult, max_mult"):
        trajopt.adapt_step(1.0, 0.5, 0.5, 1.0, min_mult=2.0, max_mult=1.0)
