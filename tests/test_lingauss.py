"""Every validation error of the gpsexp.lingauss constructors, with its message."""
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


@pytest.mark.parametrize("field", ["K", "k", "cov"])
def test_controller_non_finite(field):
    args = ctrl_args()
    a = args[field].copy()
    a[2].flat[0] = np.nan
    args[field] = a
    with pytest.raises(ValueError, match=rf"{field}: non-finite value at time step 2"):
        LinearGaussianController(**args)


def test_controller_asymmetric_and_non_pd_cov():
    args = ctrl_args()
    args["cov"][1, 0, 1] = 0.5
    with pytest.raises(ValueError, match=r"cov: not symmetric at time step 1"):
        LinearGaussianController(**args)
    args = ctrl_args()
    args["cov"][3] = np.diag([1.0, -2.0])
    with pytest.raises(ValueError, match=r"cov: not positive definite at time step 3 "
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


@pytest.mark.parametrize("field,match", [
    ("Fm", r"Fm: non-finite value at time step 1"),
    ("fv", r"fv: non-finite value at time step 1"),
    ("cov", r"cov: non-finite value at time step 1"),
    ("x0mu", r"x0mu: non-finite value \(index"),
    ("x0cov", r"x0cov: non-finite value \(index"),
])
def test_dynamics_non_finite(field, match):
    args = dyn_args()
    a = args[field].copy()
    if a.ndim == 3 or (a.ndim == 2 and field == "fv"):
        a[1].flat[0] = np.inf
    else:
        a.flat[0] = np.inf
    args[field] = a
    with pytest.raises(ValueError, match=match):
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
    args = dyn_args()
    args["cov"][1] = np.diag([1.0, -1.0, 1.0])
    with pytest.raises(ValueError, match=r"cov: not positive semi-definite at time step 1"):
        LinearGaussianDynamics(**args)
    args = dyn_args()
    args["x0cov"] = np.diag([1.0, 1.0, -0.5])
    with pytest.raises(ValueError, match=r"x0cov: not positive semi-definite \(smallest eigenvalue"):
        LinearGaussianDynamics(**args)
    args = dyn_args()  # zero noise is allowed (PSD, deterministic system)
    args["cov"] = np.zeros((T - 1, dX, dX))
    args["x0cov"] = np.zeros((dX, dX))
    assert LinearGaussianDynamics(**args).T == T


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
def test_cost_non_finite(field):
    args = cost_args()
    a = args[field].copy()
    a[3] = np.nan if a.ndim == 1 else a[3]
    if a.ndim > 1:
        a[3].flat[0] = np.nan
    args[field] = a
    with pytest.raises(ValueError, match=rf"{field}: non-finite value"):
        QuadraticCost(**args)


def test_cost_asymmetric_and_indefinite_allowed():
    args = cost_args()
    args["Cm"][2, 1, 0] = 1.0
    with pytest.raises(ValueError, match=r"Cm: not symmetric at time step 2"):
        QuadraticCost(**args)
    args = cost_args()
    args["Cm"][0] = -np.eye(n)  # a cost Hessian may be indefinite
    assert QuadraticCost(**args).T == T
