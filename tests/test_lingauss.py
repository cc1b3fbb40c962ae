"""gpsexp.lingauss: cached factors of random SPD covariances against numpy.linalg, the quadratic
cost against explicit evaluation and Taylor expansions, and every validation error of the
constructors, with a message naming the field and the time step."""
import numpy as np
import pytest

from gpsexp.lingauss import LinearGaussianController, LinearGaussianDynamics, QuadraticCost

T, dX, dU = 4, 3, 2
n = dX + dU


def ctrl_args():
    return dict(K=np.zeros((T, dU, dX)), k=np.zeros((T, dU)), cov=np.tile(np.eye(dU), (T, 1, 1)))


def dyn_args():
    return dict(Fm=np.zeros((T - 1, dX, n)), fv=np.zeros((T - 1, dX)),
                cov=np.tile(0.1 * np.eye(dX), (T - 1, 1, 1)), x0mu=np.zeros(dX),
                x0cov=np.eye(dX))


def cost_args():
    return dict(Cm=np.tile(np.eye(n), (T, 1, 1)), cv=np.zeros((T, n)), cc=np.zeros(T))


def test_valid_objects_build():
    c = LinearGaussianController(**ctrl_args())
    d = LinearGaussianDynamics(**dyn_args())
    q = QuadraticCost(**cost_args())
    assert (c.T, c.dX, c.dU) == (T, dX, dU) and (d.T, d.dX, d.dU) == (T, dX, dU) and q.T == T
    np.testing.assert_allclose(c.prec, c.cov)
    np.testing.assert_allclose(c.logdet, 0.0)


def random_spd(rng, T, d, cond=50.0):
    """(T, d, d) SPD matrices with eigenvalues spread over [1/cond, 1] times a random scale."""
    Q = np.linalg.qr(rng.standard_normal((T, d, d)))[0]
    w = np.exp(rng.uniform(np.log(1.0 / cond), 0.0, (T, d))) * rng.uniform(0.1, 10.0, (T, 1))
    return (Q * w[:, None, :]) @ np.swapaxes(Q, 1, 2)


@pytest.mark.parametrize("dU", [1, 2, 5])
def test_controller_factors_of_random_spd_covariances(dU):
    rng = np.random.default_rng(dU)
    T, dXc = 6, 3
    cov = random_spd(rng, T, dU)
    c = LinearGaussianController(rng.standard_normal((T, dU, dXc)), rng.standard_normal((T, dU)),
                                 cov)
    np.testing.assert_allclose(c.prec, np.linalg.inv(cov), rtol=1e-9, atol=1e-12)
    sign, logdet = np.linalg.slogdet(cov)
    assert np.all(sign == 1)
    np.testing.assert_allclose(c.logdet, logdet, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(c.chol @ np.swapaxes(c.chol, 1, 2), cov, rtol=1e-10, atol=1e-14)
    assert np.all(np.triu(c.chol, 1) == 0) and np.all(np.diagonal(c.chol, axis1=1, axis2=2) > 0)
    # act: u = K x + k + chol noise
    x, xi = rng.standard_normal((7, dXc)), rng.standard_normal((7, dU))
    for t in (0, T - 1):
        np.testing.assert_allclose(c.act(t, x, xi), x @ c.K[t].T + c.k[t] + xi @ c.chol[t].T)
        np.testing.assert_allclose(c.act(t, x[0]), c.K[t] @ x[0] + c.k[t])
    # a state-dict round trip keeps the factor bit-exact (and recomputes nothing else differently)
    d = LinearGaussianController.from_state_dict(c.state_dict())
    np.testing.assert_array_equal(d.chol, c.chol)
    np.testing.assert_array_equal(d.prec, c.prec)


def test_cost_evaluate_and_from_expansion():
    """evaluate = 1/2 z^T Cm z + z^T cv + cc per (n, t); from_expansion is the average of the
    per-sample second-order Taylor expansions, exactly, at any point z."""
    rng = np.random.default_rng(7)
    N, Tc = 4, 3
    Cm = random_spd(rng, Tc, n) - 0.3 * np.eye(n)  # indefinite is allowed
    q = QuadraticCost(Cm, rng.standard_normal((Tc, n)), rng.standard_normal(Tc))
    X, U = rng.standard_normal((N, Tc, dX)), rng.standard_normal((N, Tc, dU))
    val = q.evaluate(X, U)
    for i in range(N):
        for t in range(Tc):
            z = np.r_[X[i, t], U[i, t]]
            assert val[i, t] == pytest.approx(0.5 * z @ Cm[t] @ z + z @ q.cv[t] + q.cc[t], rel=1e-12)
    Z = rng.standard_normal((N, Tc, n))
    l, lz = rng.standard_normal((N, Tc)), rng.standard_normal((N, Tc, n))
    lzz = random_spd(rng, N * Tc, n).reshape(N, Tc, n, n)
    e = QuadraticCost.from_expansion(Z, l, lz, lzz)
    Xq, Uq = rng.standard_normal((5, Tc, dX)), rng.standard_normal((5, Tc, dU))
    got = e.evaluate(Xq, Uq)
    zq = np.concatenate([Xq, Uq], axis=2)
    for j in range(5):
        for t in range(Tc):
            dz = zq[j, t] - Z[:, t]  # (N, n)
            taylor = l[:, t] + np.sum(lz[:, t] * dz, 1) + 0.5 * np.einsum("ni,nij,nj->n", dz, lzz[:, t], dz)
            assert got[j, t] == pytest.approx(taylor.mean(), rel=1e-10, abs=1e-12)


# ---------------------------------------------------------------- controller
@pytest.mark.parametrize("field,value,match", [
    ("K", np.zeros((T, dU)), r"K: expected a 3-d array, got shape \(4, 2\)"),
    ("K", "abc", r"K: cannot be converted to a float array"),
    ("k", np.zeros((T, dU + 1)), r"k: expected shape \(4, 2\), got \(4, 3\)"),
    ("cov", np.zeros((T, dU, dU + 1)), r"cov: expected shape \(4, 2, 2\), got \(4, 2, 3\)"),
])
def test_controller_shape_errors(field, value, match):
    args = ctrl_args()
    args[field] = value
    with pytest.raises(ValueError, match=match):
        LinearGaussianController(**args)


@pytest.mark.parametrize("t", [0, 2, T - 1])
@pytest.mark.parametrize("field", ["K", "k", "cov"])
def test_controller_non_finite(field, t):
    args = ctrl_args()
    a = args[field].copy()
    a[t].flat[-1] = np.nan
    args[field] = a
    with pytest.raises(ValueError, match=rf"^{field}: non-finite value at time step {t} "):
        LinearGaussianController(**args)


@pytest.mark.parametrize("t", [0, 1, T - 1])
def test_controller_asymmetric_and_non_pd_cov(t):
    rng = np.random.default_rng(t)
    args = ctrl_args()
    args["cov"] = random_spd(rng, T, dU)
    args["cov"][t, 0, 1] += 0.5
    with pytest.raises(ValueError, match=rf"^cov: not symmetric at time step {t} "):
        LinearGaussianController(**args)
    args["cov"] = random_spd(rng, T, dU)
    Q = np.linalg.qr(rng.standard_normal((dU, dU)))[0]
    args["cov"][t] = Q @ np.diag([1.0, -2.0]) @ Q.T  # indefinite, not diagonal
    with pytest.raises(ValueError, match=rf"^cov: not positive definite at time step {t} "
                                         r"\(smallest eigenvalue -2\)"):
        LinearGaussianController(**args)


# ---------------------------------------------------------------- dynamics
@pytest.mark.parametrize("field,value,match", [
    ("Fm", np.zeros((T - 1, dX, dX)), r"Fm: expected shape \(T-1, dX, dX\+dU\) with dU >= 1"),
    ("Fm", np.zeros((dX, n)), r"Fm: expected a 3-d array"),
    ("fv", np.zeros((T, dX)), r"fv: expected shape \(3, 3\), got \(4, 3\)"),
    ("cov", np.zeros((T - 1, dX, dX + 1)), r"cov: expected shape \(3, 3, 3\)"),
    ("x0mu", np.zeros(dX + 1), r"x0mu: expected shape \(3,\), got \(4,\)"),
    ("x0cov", np.zeros((dX, dX, 1)), r"x0cov: expected a 2-d array"),
])
def test_dynamics_shape_errors(field, value, match):
    args = dyn_args()
    args[field] = value
    with pytest.raises(ValueError, match=match):
        LinearGaussianDynamics(**args)


@pytest.mark.parametrize("t", [0, 1, T - 2])
@pytest.mark.parametrize("field", ["Fm", "fv", "cov"])
def test_dynamics_non_finite_names_time_step(field, t):
    args = dyn_args()
    a = args[field].copy()
    a[t].flat[-1] = np.inf
    args[field] = a
    with pytest.raises(ValueError, match=rf"^{field}: non-finite value at time step {t} "):
        LinearGaussianDynamics(**args)


@pytest.mark.parametrize("field", ["x0mu", "x0cov"])
def test_dynamics_non_finite_initial_state(field):
    args = dyn_args()
    a = args[field].copy()
    a.flat[-1] = np.inf
    args[field] = a
    with pytest.raises(ValueError, match=rf"^{field}: non-finite value \(index"):
        LinearGaussianDynamics(**args)


def test_dynamics_asymmetric_and_non_psd():
    args = dyn_args()
    args["cov"][2, 0, 1] = 0.3
    with pytest.raises(ValueError, match=r"cov: not symmetric at time step 2"):
        LinearGaussianDynamics(**args)
    args = dyn_args()
    args["x0cov"][0, 2] = 0.3
    with pytest.raises(ValueError, match=r"x0cov: not symmetric \(max"):
        LinearGaussianDynamics(**args)
    for t in (0, T - 2):
        args = dyn_args()
        args["cov"] = random_spd(np.random.default_rng(t), T - 1, dX)
        args["cov"][t] = np.diag([1.0, -1.0, 1.0])
        with pytest.raises(ValueError, match=rf"^cov: not positive semi-definite at time step {t} "
                                             r"\(smallest eigenvalue -1\)"):
            LinearGaussianDynamics(**args)
    args = dyn_args()
    args["x0cov"] = np.diag([1.0, 1.0, -0.5])
    with pytest.raises(ValueError, match=r"x0cov: not positive semi-definite \(smallest eigenvalue"):
        LinearGaussianDynamics(**args)
    args = dyn_args()  # zero noise is allowed (PSD, deterministic system)
    args["cov"] = np.zeros((T - 1, dX, dX))
    args["x0cov"] = np.zeros((dX, dX))
    assert LinearGaussianDynamics(**args).T == T


@pytest.mark.parametrize("smallest, ok", [(0.0, True), (-1e-11, True), (-1e-7, False)])
def test_dynamics_psd_tolerance_on_a_singular_step_among_definite_ones(smallest, ok):
    """One step's covariance with eigenvalues (1, 0.5, smallest) among positive definite ones:
    the Cholesky fast path fails on the batch, and the eigenvalue check accepts what is PSD up
    to 1e-9 of the largest eigenvalue and names the step otherwise."""
    args = dyn_args()
    args["cov"] = random_spd(np.random.default_rng(5), T - 1, dX)
    Q = np.linalg.qr(np.random.default_rng(6).normal(size=(dX, dX)))[0]
    args["cov"][1] = Q @ np.diag([1.0, 0.5, smallest]) @ Q.T
    args["cov"][1] = 0.5 * (args["cov"][1] + args["cov"][1].T)
    if ok:
        assert np.allclose(LinearGaussianDynamics(**args).cov[1], args["cov"][1], atol=1e-15)
    else:
        with pytest.raises(ValueError, match=r"^cov: not positive semi-definite at time step 1 "):
            LinearGaussianDynamics(**args)


# ---------------------------------------------------------------- cost
@pytest.mark.parametrize("field,value,match", [
    ("Cm", np.zeros((T, n, n + 1)), r"Cm: expected shape \(T, dX\+dU, dX\+dU\)"),
    ("Cm", np.zeros((n, n)), r"Cm: expected a 3-d array"),
    ("cv", np.zeros((T, n + 1)), r"cv: expected shape \(4, 5\), got \(4, 6\)"),
    ("cc", np.zeros(T + 1), r"cc: expected shape \(4,\), got \(5,\)"),
])
def test_cost_shape_errors(field, value, match):
    args = cost_args()
    args[field] = value
    with pytest.raises(ValueError, match=match):
        QuadraticCost(**args)


@pytest.mark.parametrize("field", ["Cm", "cv", "cc"])
@pytest.mark.parametrize("t", [0, T - 1])
def test_cost_non_finite(field, t):
    args = cost_args()
    a = args[field].copy()
    if a.ndim > 1:
        a[t].flat[-1] = np.nan
    else:
        a[t] = np.nan
    args[field] = a
    with pytest.raises(ValueError, match=rf"^{field}: non-finite value at time step {t} "):
        QuadraticCost(**args)


def test_cost_asymmetric_and_indefinite_allowed():
    args = cost_args()
    args["Cm"][2, 1, 0] = 1.0
    with pytest.raises(ValueError, match=r"Cm: not symmetric at time step 2"):
        QuadraticCost(**args)
    args = cost_args()
    args["Cm"][0] = -np.eye(n)  # a cost Hessian may be indefinite
    assert QuadraticCost(**args).T == T
