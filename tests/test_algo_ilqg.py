"""algo=ilqg: iLQG on the true model.

Truths: on a linear system with quadratic cost one unregularized iteration is the exact
finite-horizon LQR solution (a hand Riccati recursion; for a long horizon its first gain is the
infinite-horizon gain of scipy's solve_discrete_are), and with the default regularization it
converges to it; on reach2d (nonlinear, MuJoCo) the objective never increases; bad config
values fail with one line.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import scipy.linalg
from omegaconf import OmegaConf

from gpsexp.algos.ilqg import ILQG, backward_pass
from gpsexp.lingauss import LinearGaussianController, QuadraticCost
from gpsexp.tasks import make_task
from gpsexp.tasks.base import Condition, Task

CONF = Path(__file__).resolve().parents[1] / "conf"


class LQTask(Task):
    """x' = A x + B u, l = 1/2 x^T Q x + 1/2 u^T R u (every step), x0 fixed: the task protocol
    as far as iLQG and the sampler use it."""

    metric_name = "target_distance"
    metric_goal = "min"

    def __init__(self, T=60, seed=0):
        rng = np.random.default_rng(seed)
        self.dX, self.dU, self.T = 4, 2, T
        self.dO = self.dX
        self.A = np.eye(4) + 0.1 * rng.standard_normal((4, 4))
        self.B = 0.5 * rng.standard_normal((4, 2))
        M = rng.standard_normal((4, 4))
        self.Q = M @ M.T + np.eye(4)
        self.R = np.diag([0.5, 2.0])
        self.conditions = [Condition(0, False, rng.standard_normal(4), None)]
        self.test_conditions = []
        self._x = None

    def reset(self, cond):
        self._x = cond.x0.copy()
        return self._x.copy()

    def step(self, u):
        self._x = self.A @ self._x + self.B @ u
        return self._x.copy()

    def linearize(self, cond, x, u):
        return self.A.copy(), self.B.copy()

    def cost(self, X, U, cond):
        return 0.5 * (np.einsum("nti,ij,ntj->nt", X, self.Q, X) + np.einsum("nti,ij,ntj->nt", U, self.R, U))

    def cost_expansion(self, X, U, cond):
        T, n = self.T, self.dX + self.dU
        Cm = np.zeros((T, n, n))
        Cm[:, :4, :4], Cm[:, 4:, 4:] = self.Q, self.R
        return QuadraticCost(Cm, np.zeros((T, n)), np.zeros(T))

    def metric(self, X, cond):
        return np.linalg.norm(X[:, -1], axis=-1)

    def observe(self, X):
        return X

    def init_controller(self, cond):
        T = self.T
        return LinearGaussianController(np.zeros((T, 2, 4)), np.zeros((T, 2)), np.repeat(np.eye(2)[None], T, 0))


def riccati(task):
    """Finite-horizon LQR gains K_t (T, dU, dX) by the textbook recursion (V_T = 0; the last
    action moves nothing, so K_{T-1} = 0)."""
    A, B, Q, R, T = task.A, task.B, task.Q, task.R, task.T
    P = Q.copy()
    K = np.zeros((T, task.dU, task.dX))
    for t in range(T - 2, -1, -1):
        K[t] = -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
        P = Q + A.T @ P @ A + A.T @ P @ B @ K[t]
    return K


def optimal_rollout(task, K):
    X = np.empty((task.T, task.dX))
    x = task.conditions[0].x0.copy()
    for t in range(task.T):
        X[t] = x
        x = task.A @ x + task.B @ (K[t] @ x)
    return X


def make(task, **cfg):
    return ILQG(task, cfg, {"name": "none"}, 1, np.random.default_rng(0))  # the schema's defaults


def test_one_unregularized_iteration_is_the_riccati_solution():
    task = LQTask()
    algo = make(task, mu_init=0.0)
    log = algo.iterate()
    assert log.samples == 0
    K = riccati(task)
    c = algo.conds[0]
    np.testing.assert_allclose(c.K, K, atol=1e-10)
    np.testing.assert_allclose(c.X, optimal_rollout(task, K), atol=1e-10)
    assert log.metrics["diag/alpha"] == 1.0
    # the linear-quadratic model is exact: the actual improvement equals the expected one
    np.testing.assert_allclose(log.metrics["diag/actual_improvement"],
                               log.metrics["diag/predicted_improvement"], rtol=1e-9)
    # the output controller's mean reproduces the nominal; its covariance is output_var * I
    ctrl = algo.controllers()[0]
    np.testing.assert_allclose(ctrl.cov, np.broadcast_to(1e-4 * np.eye(2), ctrl.cov.shape))
    np.testing.assert_allclose(ctrl.K[0] @ c.X[0] + ctrl.k[0], c.U[0], atol=1e-12)


def test_long_horizon_gain_matches_the_algebraic_riccati_equation():
    task = LQTask(T=300)
    algo = make(task, mu_init=0.0)
    algo.iterate()
    P = scipy.linalg.solve_discrete_are(task.A, task.B, task.Q, task.R)
    K_inf = -np.linalg.solve(task.R + task.B.T @ P @ task.B, task.B.T @ P @ task.A)
    np.testing.assert_allclose(algo.conds[0].K[0], K_inf, atol=1e-8)


def test_regularized_iterations_converge_to_the_riccati_solution():
    task = LQTask()
    algo = make(task)  # mu_init = 1: the first steps are damped
    J_opt = float(task.cost(optimal_rollout(task, riccati(task))[None],
                            np.einsum("tux,tx->tu", riccati(task), optimal_rollout(task, riccati(task)))[None],
                            None).sum())
    Js = [algo.iterate().metrics["diag/J"] for _ in range(30)]
    assert Js[0] > J_opt * (1 + 1e-6)  # damped: not there after one iteration
    assert np.all(np.diff(Js) <= 1e-12)
    np.testing.assert_allclose(Js[-1], J_opt, rtol=1e-8)
    assert algo.conds[0].converged
    # the nominal is the optimal trajectory (K is the last backward pass's, still regularized)
    np.testing.assert_allclose(algo.conds[0].X, optimal_rollout(task, riccati(task)), atol=1e-4)


def test_backward_pass_reports_non_pd():
    task = LQTask(T=5)
    T = task.T
    fx, fu = np.repeat(task.A[None], T - 1, 0), np.repeat(task.B[None], T - 1, 0)
    lx, lu = np.zeros((T, 4)), np.zeros((T, 2))
    lxx, luu, lux = np.repeat(task.Q[None], T, 0), np.repeat(-np.eye(2)[None], T, 0), np.zeros((T, 2, 4))
    assert backward_pass(fx, fu, lx, lu, lxx, luu, lux, mu=0.0) == T - 1
    assert not isinstance(backward_pass(fx, fu, lx, lu, lxx, luu, lux, mu=2.0), int)


@pytest.fixture(scope="module")
def reach2d():
    return make_task(OmegaConf.load(CONF / "task" / "reach2d.yaml"))


def test_cost_decreases_monotonically_on_reach2d(reach2d):
    cfg = {}  # the schema's defaults (init_noise: the task default, none here: 0.0)
    algo = ILQG(reach2d, cfg, {"name": "gmm"}, 5, np.random.default_rng(0))  # prior=gmm ignored
    J0 = algo.conds[0].J
    logs = [algo.iterate() for _ in range(8)]
    Js = np.array([J0] + [lg.metrics["diag/J"] for lg in logs])
    assert np.all(np.diff(Js) <= 0)
    assert Js[-1] < 0.5 * Js[0]
    assert all(lg.samples == 0 for lg in logs)
    assert logs[-1].metrics["target_distance"] < 0.02  # it reaches the target
    for key in ("cost", "eval_target_distance", "diag/lambda", "time/fit_s", "time/opt_s"):
        assert key in logs[-1].metrics
    # checkpoint round trip: a restored algorithm continues identically
    other = ILQG(reach2d, cfg, {"name": "none"}, 5, np.random.default_rng(0))
    other.load_state_dict(algo.state_dict())
    a, b = algo.iterate().metrics, other.iterate().metrics
    assert a["diag/J"] == b["diag/J"]


@pytest.mark.parametrize("key,value,match", [
    ("mu_factor", 1.0, "mu_factor"), ("alpha_min", 0.0, "alpha_min"), ("line_search_steps", 0, "line_search_steps"),
    ("regularization", "both", "regularization"), ("output_var", -1.0, "output_var"), ("bogus", 1, "bogus"),
    ("init_noise", -1.0, "init_noise"), ("clip_actions", "yes", "clip_actions"),
])
def test_bad_config_one_line(key, value, match):
    with pytest.raises(ValueError, match=match) as exc:
        make(LQTask(T=5), **{key: value})
    assert "\n" not in str(exc.value)


def test_output_controller_initializes_other_algorithms(reach2d, tmp_path):
    """The checkpoint artifact (snapshot) is a controller file that init: {from: ...} loads."""
    from gpsexp import checkpoint

    algo = ILQG(reach2d, {}, {"name": "none"}, 5, np.random.default_rng(0))
    for _ in range(3):
        algo.iterate()
    path = tmp_path / "iter_0003.ckpt"
    path.write_bytes(checkpoint.dumps({"iteration": 3, **algo.snapshot()}))
    cfg = OmegaConf.to_container(OmegaConf.load(CONF / "task" / "reach2d.yaml"))
    task = make_task({**cfg, "init": {"from": str(path)}})
    ctrl = task.init_controller(task.conditions[0])
    want = algo.controllers()[0]
    np.testing.assert_array_equal(ctrl.K, want.K)
    np.testing.assert_array_equal(ctrl.k, want.k)
    # its mean rollout is iLQG's nominal trajectory
    from gpsexp.sampling import sample_controller

    batch = sample_controller(task, task.conditions[0], ctrl, np.zeros((1, task.T, task.dU)))
    np.testing.assert_allclose(batch.X[0], algo.conds[0].X, atol=1e-12)
