"""The policy term of Appendix A in the backward pass and the KL step, against independent truths.

Per-step conditions: at the last step (Q = the step cost) the controller of the backward pass
must minimize the per-step objective E[l] - H(u|x) + w KL(...) over (K, k, C) for x ~ N(m, S),
which scipy minimizes numerically over an unconstrained parameterization; the paper's
KL(pi || p) and the reference's KL(p || pi) are checked separately.
"""
import numpy as np
import pytest
from scipy.optimize import minimize

from gpsexp import lqg, trajopt
from gpsexp.lingauss import LinearGaussianController, QuadraticCost
from tests.test_lqg import random_controller, random_cost, random_dynamics


def _spd(rng, d, scale=1.0):
    A = rng.standard_normal((d, d))
    return scale * (A @ A.T / d + 0.5 * np.eye(d))


def _gauss_kl(m1, S1, m2, S2):
    """KL(N(m1, S1) || N(m2, S2)) in closed form."""
    d = len(m1)
    P2 = np.linalg.inv(S2)
    r = m2 - m1
    return 0.5 * (np.trace(P2 @ S1) + r @ P2 @ r - d + np.linalg.slogdet(S2)[1] - np.linalg.slogdet(S1)[1])


def _expected_kl(m, S, Ka, ka, Ca, Kb, kb, Cb, rng, n=0):
    """E_{x ~ N(m, S)} KL(N(Ka x + ka, Ca) || N(Kb x + kb, Cb)): closed form over x for the mean
    term (a quadratic in x: mean plus trace), exact KL for the covariances."""
    P = np.linalg.inv(Cb)
    D = Ka - Kb
    d = D @ m + ka - kb
    base = _gauss_kl(np.zeros(len(ka)), Ca, np.zeros(len(ka)), Cb)
    return base + 0.5 * (d @ P @ d + np.trace(S @ D.T @ P @ D))


def _step_problem(seed, dX=3, dU=2):
    rng = np.random.default_rng(seed)
    n = dX + dU
    Cm = _spd(rng, n)
    cv = rng.standard_normal(n)
    m = rng.standard_normal(dX)
    S = _spd(rng, dX, 0.3)
    Kp = rng.standard_normal((dU, dX)) * 0.5
    kp = rng.standard_normal(dU)
    Sp = _spd(rng, dU, 0.2)
    return rng, Cm, cv, m, S, Kp, kp, Sp


def _per_step_objective(theta, dX, dU, Cm, cv, m, S, w, Kp, kp, Sp, form):
    K = theta[: dU * dX].reshape(dU, dX)
    k = theta[dU * dX: dU * dX + dU]
    L = np.zeros((dU, dU))
    L[np.tril_indices(dU)] = theta[dU * dX + dU:]
    L[np.diag_indices(dU)] = np.exp(np.diag(L))
    C = L @ L.T
    mz = np.concatenate([m, K @ m + k])
    Sz = np.block([[S, S @ K.T], [K @ S, K @ S @ K.T + C]])
    El = 0.5 * mz @ Cm @ mz + mz @ cv + 0.5 * np.sum(Cm * Sz)
    H = 0.5 * np.linalg.slogdet(C)[1]
    if form == "paper":
        kl = _expected_kl(m, S, Kp, kp, Sp, K, k, C, None)
    else:
        kl = _expected_kl(m, S, K, k, C, Kp, kp, Sp, None)
    return El - H + w * kl


def _last_step_controller(Cm, cv, m, S, Kp, kp, Sp, lam, form, dX, dU):
    """The backward pass's controller at the last step of a T = 2 problem whose last step
    has cost (Cm, cv) and state marginal N(m, S) (given to the single pass)."""
    T, n = 2, dX + dU
    rng = np.random.default_rng(0)
    dyn = random_dynamics(rng, T, dX, dU)
    cost = QuadraticCost(np.stack([_spd(rng, n), Cm]), np.stack([np.zeros(n), cv]), np.zeros(T))
    lin = LinearGaussianController(np.stack([Kp, Kp]), np.stack([kp, kp]), np.stack([Sp, Sp]))
    mu = np.zeros((T, n))
    sigma = np.stack([np.eye(n), np.eye(n)])
    mu[1, :dX] = m
    sigma[1, :dX, :dX] = S
    term = lqg.PolicyTerm(lin, np.array([0.0, lam]), form=form, passes=1, inner_iterations=500, tol=1e-14)
    ctrl = lqg.backward(dyn, cost, term, mu, sigma)
    return ctrl.K[1], ctrl.k[1], ctrl.cov[1]


@pytest.mark.parametrize("form", ["paper", "reference"])
@pytest.mark.parametrize("w", [0.3, 2.0])
def test_per_step_controller_minimizes_the_per_step_objective(form, w):
    dX, dU = 3, 2
    rng, Cm, cv, m, S, Kp, kp, Sp = _step_problem(1, dX, dU)
    K, k, C = _last_step_controller(Cm, cv, m, S, Kp, kp, Sp, w, form, dX, dU)
    args = (dX, dU, Cm, cv, m, S, w, Kp, kp, Sp, form)
    L0 = np.linalg.cholesky(np.eye(dU))
    theta0 = np.concatenate([np.zeros(dU * dX), np.zeros(dU), L0[np.tril_indices(dU)]])
    res = minimize(_per_step_objective, theta0, args=args, method="BFGS", options={"gtol": 1e-10, "maxiter": 5000})
    Kn = res.x[: dU * dX].reshape(dU, dX)
    kn = res.x[dU * dX: dU * dX + dU]
    Ln = np.zeros((dU, dU))
    Ln[np.tril_indices(dU)] = res.x[dU * dX + dU:]
    Ln[np.diag_indices(dU)] = np.exp(np.diag(Ln))
    np.testing.assert_allclose(K, Kn, atol=2e-5)
    np.testing.assert_allclose(k, kn, atol=2e-5)
    np.testing.assert_allclose(C, Ln @ Ln.T, atol=2e-5)
    # and the kernel's solution is not beaten by the numerical one
    L = np.linalg.cholesky(C)
    Lp = L.copy()
    Lp[np.diag_indices(dU)] = np.log(np.diag(L))
    ours = _per_step_objective(np.concatenate([K.ravel(), k, Lp[np.tril_indices(dU)]]), *args)
    assert ours <= res.fun + 1e-9


def test_paper_and_reference_forms_differ_in_the_covariance():
    """KL(pi || p) and KL(p || pi) give different optimal covariances (not the same closed form)."""
    dX, dU = 3, 2
    _, Cm, cv, m, S, Kp, kp, Sp = _step_problem(2, dX, dU)
    _, _, Cpap = _last_step_controller(Cm, cv, m, S, Kp, kp, Sp, 1.5, "paper", dX, dU)
    _, _, Cref = _last_step_controller(Cm, cv, m, S, Kp, kp, Sp, 1.5, "reference", dX, dU)
    assert np.max(np.abs(Cpap - Cref)) > 1e-3


def _problem(seed, T=12, dX=4, dU=2):
    rng = np.random.default_rng(seed)
    dyn = random_dynamics(rng, T, dX, dU)
    cost = random_cost(rng, T, dX + dU)
    prev = random_controller(rng, T, dX, dU)
    lin = random_controller(rng, T, dX, dU, scale=0.1)
    return dyn, cost, prev, lin


def test_lambda_zero_is_the_plain_kl_step_bit_for_bit():
    dyn, cost, prev, lin = _problem(3)
    plain = trajopt.kl_step(prev, dyn, cost, 2.0)
    for form in ("paper", "reference"):
        zero = trajopt.kl_step(prev, dyn, cost, 2.0, policy=lqg.PolicyTerm(lin, np.zeros(dyn.T), form=form))
        for a in ("K", "k", "cov"):
            np.testing.assert_array_equal(getattr(zero.ctrl, a), getattr(plain.ctrl, a))
        assert zero.eta == plain.eta and zero.kl == plain.kl


@pytest.mark.parametrize("form", ["paper", "reference"])
def test_small_lambda_is_continuous_with_the_plain_step(form):
    dyn, cost, prev, lin = _problem(4)
    plain = trajopt.kl_step(prev, dyn, cost, 2.0, rtol=1e-6)
    tiny = trajopt.kl_step(prev, dyn, cost, 2.0, rtol=1e-6,
                           policy=lqg.PolicyTerm(lin, np.full(dyn.T, 1e-7), form=form))
    np.testing.assert_allclose(tiny.ctrl.K, plain.ctrl.K, atol=1e-4)
    np.testing.assert_allclose(tiny.ctrl.cov, plain.ctrl.cov, atol=1e-4)
    big = trajopt.kl_step(prev, dyn, cost, 2.0, rtol=1e-6,
                          policy=lqg.PolicyTerm(lin, np.full(dyn.T, 1.0), form=form))
    assert np.max(np.abs(big.ctrl.K - plain.ctrl.K)) > 1e-3


@pytest.mark.parametrize("form", ["paper", "reference"])
def test_large_lambda_approaches_the_policy_linearization(form):
    dyn, cost, prev, lin = _problem(5)
    # a loose constraint (large epsilon) so the policy term dominates the step
    res = trajopt.kl_step(prev, dyn, cost, 1e6, policy=lqg.PolicyTerm(lin, np.full(dyn.T, 1e7), form=form))
    np.testing.assert_allclose(res.ctrl.K, lin.K, atol=1e-3)
    np.testing.assert_allclose(res.ctrl.k, lin.k, atol=1e-3)
    np.testing.assert_allclose(res.ctrl.cov, lin.cov, atol=1e-3)


@pytest.mark.parametrize("form", ["paper", "reference"])
@pytest.mark.parametrize("epsilon", [0.2, 2.0, 20.0])
def test_kl_constraint_holds_with_the_policy_term(form, epsilon):
    dyn, cost, prev, lin = _problem(6)
    term = lqg.PolicyTerm(lin, np.linspace(0.0, 3.0, dyn.T), form=form)
    res = trajopt.kl_step(prev, dyn, cost, epsilon, policy=term)
    assert res.converged
    # the constraint measured independently: KL of the new controller against prev under its marginals
    mu, sigma = lqg.forward(dyn, res.ctrl)
    kl = lqg.kl_divergence(res.ctrl, prev, mu, sigma)
    assert kl <= 1.1 * epsilon
    assert abs(kl - res.kl) < 1e-9 * max(1.0, kl)
    # and not timid: the accepted step uses its trust region (within 10%), unless even the smallest
    # eta keeps it inside (the unconstrained optimum is nearer than epsilon)
    assert kl >= 0.9 * epsilon or res.eta <= 1.0001e-8  # kl_step's default eta_min


def test_policy_term_lowers_the_policy_kl():
    """The per-step KL(pi || p) falls as lambda grows (Appendix A's penalty does its job)."""
    dyn, cost, prev, lin = _problem(7)
    kls = []
    for lam in (0.0, 0.3, 3.0, 30.0):
        term = lqg.PolicyTerm(lin, np.full(dyn.T, lam))
        res = trajopt.kl_step(prev, dyn, cost, 50.0, policy=term)
        kls.append(term.kl(res.ctrl, res.mu, res.sigma).sum())
    assert all(a > b for a, b in zip(kls, kls[1:])), kls


def test_policy_kl_matches_monte_carlo():
    dyn, cost, prev, lin = _problem(8, T=3)
    mu, sigma = lqg.forward(dyn, prev)
    term = lqg.PolicyTerm(lin, np.ones(dyn.T))
    kl = term.kl(prev, mu, sigma)
    rng = np.random.default_rng(0)
    dX = dyn.dX
    for t in range(dyn.T):
        x = rng.multivariate_normal(mu[t, :dX], sigma[t, :dX, :dX], size=20000)
        vals = [_gauss_kl(lin.K[t] @ xi + lin.k[t], lin.cov[t], prev.K[t] @ xi + prev.k[t], prev.cov[t]) for xi in x[:4000]]
        assert abs(np.mean(vals) - kl[t]) < 0.05 * kl[t] + 1e-3


def test_policy_term_validation():
    dyn, cost, prev, lin = _problem(9)
    with pytest.raises(ValueError, match="lam"):
        lqg.PolicyTerm(lin, -np.ones(dyn.T))
    with pytest.raises(ValueError, match="lam"):
        lqg.PolicyTerm(lin, np.ones(dyn.T + 1))
    with pytest.raises(ValueError, match="form"):
        lqg.PolicyTerm(lin, np.ones(dyn.T), form="badmm")
    with pytest.raises(ValueError, match="passes"):
        lqg.PolicyTerm(lin, np.ones(dyn.T), passes=0)
    with pytest.raises(ValueError, match="marginals"):
        lqg.backward(dyn, cost, lqg.PolicyTerm(lin, np.ones(dyn.T)))


def _gps_objective(dyn, cost, ctrl, term):
    """sum_t E[l_t] - H(u_t|x_t) + lam_t KL_t over the whole trajectory, in closed form under
    ctrl's own marginals; KL in the term's form's direction."""
    mu, sigma = lqg.forward(dyn, ctrl)
    El = lqg.expected_cost(cost, mu, sigma).sum()
    H = 0.5 * np.linalg.slogdet(ctrl.cov)[1].sum()
    lin = term.lin
    if term.form == "paper":
        kl = lqg._kl_steps(lin.K, lin.k, lin.chol, ctrl.K, ctrl.k, ctrl.chol, mu, sigma)
    else:
        kl = lqg._kl_steps(ctrl.K, ctrl.k, ctrl.chol, lin.K, lin.k, lin.chol, mu, sigma)
    return El - H + term.lam @ kl


@pytest.mark.parametrize("form", ["paper", "reference"])
def test_whole_trajectory_objective_is_minimized(form):
    """Random perturbations of K, k, C at all steps never lower the objective (the value-function
    recursion, including the reference form's (1 + w) rescaling, is right over many steps); the
    covariance is scaled up and down alike (C' = S C S and S^-1 C S^-1), so a covariance step that
    is too wide or too narrow shows."""
    dyn, cost, prev, lin = _problem(10, T=6, dX=3, dU=2)
    term = lqg.PolicyTerm(lin, np.linspace(0.5, 2.0, dyn.T), form=form, passes=40)
    mu0, sigma0 = lqg.forward(dyn, prev)
    ctrl = lqg.backward(dyn, cost, term, mu0, sigma0)
    J = _gps_objective(dyn, cost, ctrl, term)
    rng = np.random.default_rng(1)
    shrunk = 0
    for i in range(60):
        dK = rng.standard_normal(ctrl.K.shape) * 1e-2
        dk = rng.standard_normal(ctrl.k.shape) * 1e-2
        # the covariance scaled by a random symmetric factor, up or down in every direction alike:
        # C' = S C S with S = exp(B), B symmetric of either sign (C' stays positive definite)
        B = rng.standard_normal(ctrl.cov.shape) * 5e-2
        B = 0.5 * (B + B.transpose(0, 2, 1))
        w, V = np.linalg.eigh(B)
        S = V @ (np.exp(w)[..., None] * V.transpose(0, 2, 1))
        cov = S @ ctrl.cov @ S
        shrunk += np.linalg.det(cov).sum() < np.linalg.det(ctrl.cov).sum()
        pert = LinearGaussianController(ctrl.K + dK, ctrl.k + dk, 0.5 * (cov + cov.transpose(0, 2, 1)))
        assert _gps_objective(dyn, cost, pert, term) >= J - 1e-9
        # the covariance alone, shrunk and grown: either side of the optimum costs more
        for c2 in (S @ ctrl.cov @ S, np.linalg.solve(S, np.linalg.solve(S, ctrl.cov).transpose(0, 2, 1))):
            only = LinearGaussianController(ctrl.K, ctrl.k, 0.5 * (c2 + c2.transpose(0, 2, 1)))
            assert _gps_objective(dyn, cost, only, term) >= J - 1e-9
    assert 10 < shrunk < 50  # both directions were tried


@pytest.mark.parametrize("sp", [1e-3, 1e-16])
def test_paper_cov_without_cancellation_for_large_weights(sp):
    """w = lambda / eta = 1e3 and a policy covariance sp I that the controller already matches in
    the mean: C solves C Quu C - (1 - w) C - w M = 0 with M = sp I, and the returned precision
    is C^-1. With sp = 1e-16, y = h + sqrt(h^2 + w g) (h = (1 - w) / 2 < 0) cancels to 0 in
    floating point (C singular: the walker's GPS run failed with numpy's LinAlgError); the
    rationalized y = w g / (sqrt(h^2 + w g) - h) keeps C positive definite."""
    from gpsexp._lqg_numba import paper_cov

    rng = np.random.default_rng(5)
    dX, dU = 3, 2
    n = dX + dU
    Q = _spd(rng, n)
    q = rng.standard_normal(n)
    Quu = Q[dX:, dX:]
    # the policy linearization is the controller's own mean law (D = 0, d = 0): M = Sp exactly
    Kp = -np.linalg.solve(Quu, Q[dX:, :dX])
    kp = -np.linalg.solve(Quu, q[dX:])
    w = 1e3
    C, P = np.empty((dU, dU)), np.empty((dU, dU))
    Sp = sp * np.eye(dU)
    assert paper_cov(Q, q, dX, w, Kp, kp, Sp, np.zeros(dX), np.eye(dX), 200, 1e-14, C, P)
    assert np.linalg.eigvalsh(C).min() > 0
    np.testing.assert_allclose(C @ P, np.eye(dU), atol=1e-8)
    resid = C @ Quu @ C - (1 - w) * C - w * Sp
    assert np.abs(resid).max() <= 1e-9 * w * sp


def test_paper_cov_warm_start_reaches_the_cold_fixed_point():
    """The fixed point of paper_cov started from another C (``warm``: a previous pass's) is the
    one started from Quu^-1: the stationarity conditions hold at both, and a start at the
    solution itself stops after one iteration with C unchanged."""
    from gpsexp._lqg_numba import paper_cov

    rng = np.random.default_rng(9)
    dX, dU = 4, 3
    n = dX + dU
    Q, q = _spd(rng, n), rng.standard_normal(n)
    Kp, kp = 0.3 * rng.standard_normal((dU, dX)), rng.standard_normal(dU)
    Sp, mux, Sx = _spd(rng, dU), rng.standard_normal(dX), _spd(rng, dX)
    w = 0.7
    C0, P0 = np.empty((dU, dU)), np.empty((dU, dU))
    assert paper_cov(Q, q, dX, w, Kp, kp, Sp, mux, Sx, 500, 1e-14, C0, P0)
    A = rng.standard_normal((dU, dU))
    Cs = C0 + 0.5 * A @ A.T  # a different start, and its inverse
    C1, P1 = Cs.copy(), np.linalg.inv(Cs)
    assert paper_cov(Q, q, dX, w, Kp, kp, Sp, mux, Sx, 500, 1e-14, C1, P1, True)
    np.testing.assert_allclose(C1, C0, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(P1, P0, rtol=1e-9)
    C2, P2 = C0.copy(), P0.copy()
    assert paper_cov(Q, q, dX, w, Kp, kp, Sp, mux, Sx, 1, 0.0, C2, P2, True)
    np.testing.assert_allclose(C2, C0, rtol=1e-10)


@pytest.mark.parametrize("dX,dU", [(6, 3), (2, 5), (10, 12), (1, 1)])
def test_paper_cov_meets_both_stationarity_conditions(dX, dU):
    """At the returned C (and P = C^-1) the mean is H^-1's minimizer, H = Quu + w P, and C solves
    C Quu C - (1 - w) C - w M = 0 with M = Sp + D Sx D^T + d d^T of that mean; checked in numpy
    for shapes where the work array is wider than dU (dX + 1 > dU), narrower, and past the
    Jacobi limit (dU = 12: LAPACK on a strided view). The kernel's per-call work array
    (paper_workspace, reused across the steps of a backward pass) is reused here across calls."""
    from gpsexp._lqg_numba import paper_cov, paper_cov_ws, paper_workspace

    rng = np.random.default_rng(dX * 100 + dU)
    n = dX + dU
    ws = paper_workspace(dX, dU)
    for w in (0.05, 0.9, 7.0):
        Q, q = _spd(rng, n) + n * np.eye(n), rng.standard_normal(n)
        Kp, kp = 0.3 * rng.standard_normal((dU, dX)), rng.standard_normal(dU)
        Sp, mux, Sx = _spd(rng, dU), rng.standard_normal(dX), _spd(rng, dX)
        C, P = np.empty((dU, dU)), np.empty((dU, dU))
        assert paper_cov_ws(Q, q, dX, w, Kp, kp, Sp, mux, Sx, 2000, 1e-14, C, P, False, ws)
        C2, P2 = np.empty((dU, dU)), np.empty((dU, dU))
        assert paper_cov(Q, q, dX, w, Kp, kp, Sp, mux, Sx, 2000, 1e-14, C2, P2)
        np.testing.assert_array_equal(C, C2)  # the same arithmetic with its own work array
        np.testing.assert_allclose(C @ P, np.eye(dU), atol=1e-9)
        Quu = Q[dX:, dX:]
        H = Quu + w * P
        S = -np.linalg.solve(H, np.hstack([Q[dX:, :dX] - w * P @ Kp, (q[dX:] - w * P @ kp)[:, None]]))
        D = S[:, :dX] - Kp
        d = D @ mux + S[:, dX] - kp
        M = Sp + D @ Sx @ D.T + np.outer(d, d)
        resid = C @ Quu @ C - (1 - w) * C - w * M
        assert np.abs(resid).max() <= 1e-8 * max(1.0, w * np.abs(M).max())


@pytest.mark.parametrize("m", [1, 2, 3, 5, 8, 12])
def test_small_symmetric_eigh_matches_lapack(m):
    """_eigh (cyclic Jacobi up to _JACOBI_MAX, LAPACK above) reconstructs A and has numpy's
    eigenvalues, also with a repeated eigenvalue and an already diagonal matrix."""
    from gpsexp._lqg_numba import _eigh

    rng = np.random.default_rng(m)
    R = rng.standard_normal((m, m))
    Qo, _ = np.linalg.qr(rng.standard_normal((m, m)))
    ev = rng.uniform(-2.0, 3.0, m)
    ev[: m // 2] = 0.7  # repeated
    for A in (R + R.T, (Qo * ev) @ Qo.T, np.diag(ev)):
        g, V, B = np.empty(m), np.empty((m, m)), np.empty((m, m))
        _eigh(A, g, V, B)
        scale = np.abs(A).max()
        np.testing.assert_allclose((V * g) @ V.T, A, atol=1e-13 * scale)
        np.testing.assert_allclose(V.T @ V, np.eye(m), atol=1e-13)
        np.testing.assert_allclose(np.sort(g), np.linalg.eigvalsh(A), atol=1e-13 * scale)


def test_diverging_marginals_of_the_paper_form_are_named_in_the_error():
    """The paper form's C-step uses prev's state marginals under the dynamics; where those diverge
    (closed-loop spectral radius 1.6 over 400 steps: variances far beyond 1e30, as the walker's
    dynamics fitted from 20 samples without a prior), w M_t stays large at every eta and the step
    fails: the error says so and what to do. The reference form needs no marginals and converges;
    stable dynamics (radius 1.05) converge in the paper form too."""
    from tests.test_trajopt import _unstable_problem

    prev, dyn, cost = _unstable_problem(1.6)
    rng = np.random.default_rng(1)
    lin = LinearGaussianController(prev.K + rng.normal(size=prev.K.shape), prev.k, prev.cov)
    with pytest.raises(lqg.NotPositiveDefinite, match=r"state marginals under the fitted dynamics.*diverge.*"
                                                      r"prior=gmm.*algo.policy_kl=reference"):
        trajopt.kl_step(prev, dyn, cost, 1.0, policy=lqg.PolicyTerm(lin, np.full(dyn.T, 0.01), form="paper"))
    ref = trajopt.kl_step(prev, dyn, cost, 1.0, policy=lqg.PolicyTerm(lin, np.full(dyn.T, 0.01), form="reference"))
    assert np.isfinite(ref.ctrl.K).all()
    prev, dyn, cost = _unstable_problem(1.05)
    lin = LinearGaussianController(prev.K + rng.normal(size=prev.K.shape), prev.k, prev.cov)
    res = trajopt.kl_step(prev, dyn, cost, 1.0, policy=lqg.PolicyTerm(lin, np.full(dyn.T, 0.01), form="paper"))
    assert np.isfinite(res.ctrl.K).all()


def test_the_diagnosis_of_a_failed_step_names_diverging_marginals_without_a_policy_term_too():
    """trajopt._Problem.diagnosis (the detail of a step that fails at eta_max, e.g. MDGPS's on the
    walker without a prior): prev's state marginals under dynamics whose closed loop has spectral
    radius 1.6 over 400 steps diverge and are named, with the advice; under a stable closed loop
    (radius 0.95) nothing is said."""
    from tests.test_trajopt import _unstable_problem

    prev, dyn, cost = _unstable_problem(1.6)
    text = trajopt._Problem(prev, dyn, cost).diagnosis(1e16)
    assert text.startswith("; the state marginals under the fitted dynamics diverge: state variance")
    assert "prior=gmm" in text and "policy_kl" not in text
    t = int(text.split(" at step ")[1].split(" ")[0])
    mu, sigma = lqg.forward(dyn, prev)
    var = np.diagonal(sigma[:, :dyn.dX, :dyn.dX], axis1=1, axis2=2).max(axis=1)
    assert var[t] > 1e12 >= var[t - 1]  # the first step past 1e12, from an independent forward pass
    prev, dyn, cost = _unstable_problem(0.95)
    assert trajopt._Problem(prev, dyn, cost).diagnosis(1e16) == ""
