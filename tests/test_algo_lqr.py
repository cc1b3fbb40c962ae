"""algo=lqr (Section 3): convergence on reach2d, checkpoint round trip, step-size adaptation."""
from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import pytest
from omegaconf import OmegaConf

from gpsexp.algos.lqr import LQR
from gpsexp.lingauss import LinearGaussianController, QuadraticCost
from gpsexp.tasks import make_task
from gpsexp.tasks.base import Condition

CONF = Path(__file__).resolve().parents[1] / "conf"
ALGO = {k: v for k, v in OmegaConf.to_container(OmegaConf.load(CONF / "algo" / "lqr.yaml")).items()}


@pytest.fixture(scope="module")
def reach():
    t = make_task(OmegaConf.load(CONF / "task" / "reach2d.yaml"))
    yield t
    t.close()


def test_reach2d_converges_within_10_iterations(reach):
    alg = LQR(reach, ALGO, {"name": "none"}, samples=8, rng=np.random.default_rng(0))
    start = None
    dists = []
    for _ in range(10):
        m = alg.iterate().metrics
        start = m["target_distance"] if start is None else start
        dists.append(m["eval_target_distance"])
        assert np.isfinite(m["cost"]) and m["kl"] >= 0 and m["step_mult"] >= ALGO["min_step_mult"]
    assert start > 0.2  # it does have to move
    assert min(dists) < 0.05, dists




def test_state_dict_round_trip_continues_identically(reach):
    cfg = {"name": "gmm", "max_clusters": 4, "min_samples_per_cluster": 20, "max_samples": 10}
    a = LQR(reach, ALGO, cfg, samples=3, rng=np.random.default_rng(5))
    for _ in range(2):
        a.iterate()
    state = pickle.loads(pickle.dumps(a.state_dict()))
    ref = [a.iterate().metrics for _ in range(2)]
    b = LQR(reach, ALGO, cfg, samples=3, rng=np.random.default_rng(999))  # different rng on purpose
    b.load_state_dict(state)
    assert b.iteration == 2
    got = [b.iterate().metrics for _ in range(2)]
    skip = {"time_sample_s", "time_fit_s", "time_opt_s"}
    for r, g in zip(ref, got):
        assert set(r) == set(g)
        for k in set(r) - skip:  # same rng stream, data and factors: bit-exact
            assert g[k] == r[k], k
    np.testing.assert_array_equal(a.ctrl[0].K, b.ctrl[0].K)
    np.testing.assert_array_equal(a.ctrl[0].cov, b.ctrl[0].cov)
    assert a.step_mult == b.step_mult and a.iteration == b.iteration


# ----------------------------------------------------------------------------- step adaptation
class LinearTask:
    """Stub task: x_{t+1} = A x_t + B u_t (exactly linear, noise-free), cost 1/2 |x - x*|^2 + 1/2 r u^2.

    A fitted linear model is exact here, so the predicted improvement of an LQR step equals the
    actual one; ``B`` can be changed between iterations to make the last model wrong.
    """

    metric_name = "target_distance"

    def __init__(self, T=30, r=1e-2):
        dt = 0.1
        self.A = np.array([[1.0, dt], [0.0, 0.9]])
        self.B = np.array([[0.0], [dt]])
        self.T, self.dX, self.dU, self.dO, self.r = T, 2, 1, 2, r
        self.target = np.array([1.0, 0.0])
        self.conditions = [Condition(0, False, np.zeros(2), None)]
        self.test_conditions = []

    def reset(self, cond):
        self.x = cond.x0.copy()
        return self.x.copy()

    def step(self, u):
        self.x = self.A @ self.x + self.B @ np.atleast_1d(u)
        return self.x.copy()

    def cost(self, X, U, cond):
        return 0.5 * ((X - self.target) ** 2).sum(-1) + 0.5 * self.r * (U**2).sum(-1)

    def cost_expansion(self, X, U, cond):
        N, T = X.shape[:2]
        Z = np.concatenate([X, U], axis=-1)
        lz = np.concatenate([X - self.target, self.r * U], axis=-1)
        H = np.diag([1.0, 1.0, self.r])
        return QuadraticCost.from_expansion(Z, self.cost(X, U, cond), lz, np.broadcast_to(H, (N, T, 3, 3)))

    def metric(self, X, cond):
        return np.abs(X[:, :, 0] - self.target[0]).min(axis=1)

    def observe(self, X):
        return X

    def init_controller(self, cond):
        K = np.repeat(np.array([[-1.0, -0.5]])[None], self.T, 0)
        return LinearGaussianController(K, np.zeros((self.T, 1)), np.full((self.T, 1, 1), 0.3))


def _algo(task, **kw):
    cfg = {**ALGO, "kl_step": 0.05, "min_step_mult": 0.01, **kw}
    return LQR(task, cfg, {"name": "none"}, samples=6, rng=np.random.default_rng(1))


def test_step_grows_when_predictions_are_accurate():
    task = LinearTask()
    alg = _algo(task)
    m0 = alg.iterate().metrics
    m1 = alg.iterate().metrics
    # exact linear model: predicted and actual improvement agree (both positive)
    assert m1["predicted_improvement"] > 0
    assert m1["actual_improvement"] == pytest.approx(m1["predicted_improvement"], rel=0.05)
    assert m1["step_mult"] > 2.0  # pred / (2 max(1e-4, pred - act)) clipped to 5
    assert m1["epsilon"] == pytest.approx(m0["epsilon"] * m1["step_mult"])


def test_step_shrinks_when_the_model_was_wrong():
    task = LinearTask()
    alg = _algo(task)
    alg.iterate()
    task.B = -task.B  # the model of the last iteration now predicts the wrong sign of the control
    m1 = alg.iterate().metrics
    assert m1["predicted_improvement"] > 0 > m1["actual_improvement"]
    assert m1["step_mult"] == pytest.approx(0.1)  # change clipped at min_change = 0.1


def test_step_floor_min_step_mult():
    task = LinearTask()
    alg = _algo(task, min_step_mult=0.5)
    alg.iterate()
    task.B = -task.B
    assert alg.iterate().metrics["step_mult"] == pytest.approx(0.5)
