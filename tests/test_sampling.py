"""gpsexp.sampling: smoothed exploration noise, the controller's action law on a real task, the
commanded/applied actions, and rollouts of stationary policies."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from omegaconf import OmegaConf

from gpsexp.lingauss import LinearGaussianController
from gpsexp.sampling import SampleBatch, rollout, sample_controller, sample_policy, smooth_noise
from gpsexp.tasks import make_task

CONF = Path(__file__).resolve().parents[1] / "conf" / "task"


def _task(name: str, **over):
    return make_task({**OmegaConf.to_container(OmegaConf.load(CONF / f"{name}.yaml")), **over})


@pytest.fixture(scope="module")
def reach():
    return _task("reach2d", actions="commanded")


def _lag_correlation(xi: np.ndarray, k: int) -> float:
    """Pooled correlation of xi[:, t] and xi[:, t + k] over rollouts, dimensions and interior t."""
    a, b = xi[:, 20 : -20 - k], xi[:, 20 + k : -20]
    return float(np.mean(a * b) / np.sqrt(np.mean(a * a) * np.mean(b * b)))


# -- noise -----------------------------------------------------------------------------------
def test_smoothed_noise_has_unit_variance_per_sequence_and_dimension():
    xi = smooth_noise(np.random.default_rng(0), N=7, T=120, dU=4, sigma=2.0)
    assert xi.shape == (7, 120, 4)
    np.testing.assert_allclose(xi.std(axis=1), 1.0, rtol=1e-12)  # renormalized over time
    raw = smooth_noise(np.random.default_rng(0), N=7, T=120, dU=4, sigma=2.0, renormalize=False)
    assert raw.std() < 0.5  # filtering alone shrinks the variance (to 1 / (2 sqrt(pi) sigma))
    np.testing.assert_allclose(xi, raw / raw.std(axis=1, keepdims=True), rtol=1e-12)


@pytest.mark.parametrize("sigma", [1.0, 2.0, 4.0])
def test_temporal_correlation_is_that_of_a_gaussian_filter(sigma):
    """White noise filtered with a Gaussian of std sigma has autocorrelation exp(-k^2 / (4 sigma^2))
    at lag k (the kernel's self-convolution is a Gaussian of variance 2 sigma^2)."""
    xi = smooth_noise(np.random.default_rng(1), N=400, T=300, dU=3, sigma=sigma)
    for k in (1, 2, 3, 5, 8):
        truth = np.exp(-k**2 / (4 * sigma**2))
        assert _lag_correlation(xi, k) == pytest.approx(truth, abs=0.01), k
    # dimensions and rollouts stay independent
    assert abs(np.mean(xi[..., 0] * xi[..., 1])) < 0.01
    assert abs(np.mean(xi[0::2] * xi[1::2])) < 0.01


def test_sigma_zero_is_white_standard_noise():
    xi = smooth_noise(np.random.default_rng(2), N=400, T=300, dU=3, sigma=0.0)
    np.testing.assert_array_equal(xi, np.random.default_rng(2).standard_normal((400, 300, 3)))
    assert abs(_lag_correlation(xi, 1)) < 0.01
    np.testing.assert_allclose(xi.var(axis=(0, 1)), 1.0, atol=0.01)


def test_noise_is_seeded_and_rejects_bad_sigma():
    a = smooth_noise(np.random.default_rng(3), 2, 30, 2)
    np.testing.assert_array_equal(a, smooth_noise(np.random.default_rng(3), 2, 30, 2))
    assert not np.allclose(a, smooth_noise(np.random.default_rng(4), 2, 30, 2))
    with pytest.raises(ValueError, match="sigma"):
        smooth_noise(np.random.default_rng(0), 1, 10, 1, sigma=-1.0)


# -- the controller's action law on a real task ----------------------------------------------
def _random_controller(task, rng, scale=1.0):
    """A time-varying controller with feedback and full (non-diagonal) covariances."""
    T, dU, dX = task.T, task.dU, task.dX
    K = scale * rng.normal(0, 0.5, (T, dU, dX))
    k = scale * rng.normal(0, 1.0, (T, dU))
    A = rng.normal(0, 1.0, (T, dU, dU))
    cov = scale**2 * (A @ np.swapaxes(A, 1, 2) + 0.1 * np.eye(dU))
    return LinearGaussianController(K, k, cov)


def test_action_law_reconstructs_from_states_and_noise(reach):
    """u_t = K_t x_t + k_t + chol(C_t) xi_t with the lower Cholesky factor, x_t the recorded state
    before u_t; replaying the commanded actions open loop reproduces the states exactly."""
    rng = np.random.default_rng(5)
    cond = reach.conditions[0]
    ctrl = _random_controller(reach, rng)
    noise = smooth_noise(rng, 3, reach.T, reach.dU)
    b = sample_controller(reach, cond, ctrl, noise)
    assert isinstance(b, SampleBatch) and b.N == 3
    assert b.X.shape == (3, reach.T, reach.dX) and b.U.shape == b.U_cmd.shape == (3, reach.T, reach.dU)
    L = np.linalg.cholesky(ctrl.cov)  # independent factorization
    U = np.einsum("tij,ntj->nti", ctrl.K, b.X) + ctrl.k + np.einsum("tij,ntj->nti", L, noise)
    np.testing.assert_allclose(b.U_cmd, U, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(b.X[:, 0], np.broadcast_to(cond.x0, (3, reach.dX)))
    np.testing.assert_array_equal(b.noise, noise)
    for n in range(3):
        X, _ = rollout(reach, cond, lambda t, x: b.U_cmd[n, t])
        np.testing.assert_array_equal(X, b.X[n])
    np.testing.assert_allclose(b.cost, reach.cost(b.X, b.U, cond), rtol=1e-12)
    np.testing.assert_allclose(b.metric, reach.metric(b.X, cond), rtol=1e-12)
    np.testing.assert_array_equal(b.obs, reach.observe(b.X))


def test_commanded_and_applied_actions(reach):
    """Large actions hit the +-5 ctrlrange: ``commanded`` keeps them in U, ``applied`` reports the
    clamped ones (what MuJoCo applied: the same next states); U_cmd is the commanded one in both."""
    rng = np.random.default_rng(6)
    cond = reach.conditions[0]
    ctrl = _random_controller(reach, rng, scale=4.0)
    noise = smooth_noise(rng, 2, reach.T, reach.dU)
    cmd = sample_controller(reach, cond, ctrl, noise)
    app_task = _task("reach2d", actions="applied")
    app = sample_controller(app_task, app_task.conditions[0], ctrl, noise)
    lo, hi = reach.model.actuator_ctrlrange.T
    out = (cmd.U_cmd < lo) | (cmd.U_cmd > hi)
    assert 0.1 < out.mean() < 0.9  # the clamp binds for part of the actions
    np.testing.assert_array_equal(cmd.U, cmd.U_cmd)
    np.testing.assert_array_equal(app.X, cmd.X)
    np.testing.assert_array_equal(app.U_cmd, cmd.U_cmd)
    np.testing.assert_array_equal(app.U, np.clip(cmd.U_cmd, lo, hi))
    np.testing.assert_allclose(app.cost, app_task.cost(app.X, app.U, app_task.conditions[0]), rtol=1e-12)
    assert np.all(app.cost <= cmd.cost + 1e-12) and np.any(app.cost < cmd.cost)  # smaller |u|^2
    # MuJoCo's clamp is exactly applied_actions: stepping with either gives the same next state
    for t in (3, 17, 30):
        x = cmd.X[0, t]
        reach.set_state(cond, x)
        a = reach.step(cmd.U_cmd[0, t])
        reach.set_state(cond, x)
        np.testing.assert_array_equal(a, reach.step(reach.applied_actions(cmd.U_cmd[0, t])))


def test_kept_kinematics_give_the_same_batch_and_cost_expansion(monkeypatch):
    """``sample_controller(..., kinematics=True)`` keeps ``batch_kinematics`` in the batch: the
    cost and metric equal those of the plain batch bit for bit, the cost expansion from the kept
    kinematics equals the one that computes them, and with them it makes no kinematics pass of
    its own; a task whose cost needs no kinematics keeps None."""
    task = _task("peg2d")
    cond = task.conditions[0]
    ctrl = task.init_controller(cond)
    noise = smooth_noise(np.random.default_rng(2), 2, task.T, task.dU)
    plain = sample_controller(task, cond, ctrl, noise)
    kept = sample_controller(task, cond, ctrl, noise, kinematics=True)
    assert plain.kin is None and kept.kin["point_jac"].shape == (2, task.T, 3, task.dX // 2)
    for f in ("X", "U", "cost", "metric"):
        np.testing.assert_array_equal(getattr(kept, f), getattr(plain, f))
    ref = task.cost_expansion(plain.X, plain.U, cond)
    calls = []
    monkeypatch.setattr(task, "kinematics", lambda *a, **k: calls.append(a) or None)
    got = task.cost_expansion(kept.X, kept.U, cond, kin=kept.kin)
    assert calls == []
    for f in ("Cm", "cv", "cc"):
        np.testing.assert_array_equal(getattr(got, f), getattr(ref, f))
    monkeypatch.undo()
    with pytest.raises(ValueError, match="needs kinematics with Jacobians"):
        task.cost_expansion(kept.X, kept.U, cond, kin=task.kinematics(kept.X, cond, jacobian=False))
    swim = _task("swimmer")
    sc = swim.conditions[0]
    b = sample_controller(swim, sc, swim.init_controller(sc), np.zeros((1, swim.T, swim.dU)), kinematics=True)
    assert b.kin is None


def test_bad_noise_shape_is_rejected(reach):
    ctrl = reach.init_controller(reach.conditions[0])
    with pytest.raises(ValueError, match="noise must have shape"):
        sample_controller(reach, reach.conditions[0], ctrl, np.zeros((1, reach.T + 1, reach.dU)))


# -- stationary policies ---------------------------------------------------------------------
class LinearPolicy:
    """Stand-in for the neural-network policy: u = W obs + b + S xi."""

    def __init__(self, W, b, S):
        self.W, self.b, self.S = W, b, S
        self.calls = 0

    def act(self, obs, xi):
        assert obs.shape == self.W.shape[1:] and xi.shape == self.b.shape
        self.calls += 1
        return self.W @ obs + self.b + self.S @ xi


def test_sample_policy_on_observations_equals_the_equivalent_controller():
    """A linear policy on obs = x[obs_indices] is the stationary controller K = W P (P the
    selection matrix), k = b, chol = S: both give the same rollouts, costs and metrics."""
    task = _task("reach2d", obs_indices=[0, 1])  # joint angles only
    cond = task.conditions[0]
    rng = np.random.default_rng(7)
    W = rng.normal(0, 2.0, (task.dU, task.dO))
    b = rng.normal(0, 0.5, task.dU)
    S = np.tril(rng.normal(0, 0.5, (task.dU, task.dU))) + np.eye(task.dU)
    pol = LinearPolicy(W, b, S)
    noise = smooth_noise(rng, 2, task.T, task.dU)
    bp = sample_policy(task, cond, pol, noise)
    assert pol.calls == 2 * task.T
    P = np.eye(task.dX)[[0, 1]]
    T = task.T
    ctrl = LinearGaussianController(np.repeat((W @ P)[None], T, 0), np.repeat(b[None], T, 0),
                                    np.repeat((S @ S.T)[None], T, 0))
    bc = sample_controller(task, cond, ctrl, noise)
    np.testing.assert_allclose(bp.X, bc.X, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(bp.U_cmd, bc.U_cmd, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(bp.cost, bc.cost, rtol=1e-9)
    np.testing.assert_allclose(bp.metric, bc.metric, rtol=1e-9)
    assert bp.obs.shape == (2, T, 2)
    U = bp.obs @ W.T + b + noise @ S.T
    np.testing.assert_allclose(bp.U_cmd, U, rtol=1e-12, atol=1e-12)
    assert not np.allclose(bp.X[0], bp.X[1])  # the noise drives the two rollouts apart


def test_noise_free_policy_evaluation(reach):
    """Zero noise: one deterministic rollout per row, the policy's mean actions."""
    cond = reach.conditions[0]
    pol = LinearPolicy(-np.eye(reach.dU, reach.dX), np.zeros(reach.dU), np.eye(reach.dU))
    b = sample_policy(reach, cond, pol, np.zeros((1, reach.T, reach.dU)))
    np.testing.assert_allclose(b.U_cmd[0], -b.X[0, :, : reach.dU], atol=1e-15)
    b2 = sample_policy(reach, cond, pol, np.zeros((1, reach.T, reach.dU)))
    np.testing.assert_array_equal(b.X, b2.X)


def _generic_rollout(task, cond, act):
    """The reset-then-step loop of the Task protocol, written out (what MujocoTask.rollout must
    reproduce bit for bit)."""
    X, U = np.empty((task.T, task.dX)), np.empty((task.T, task.dU))
    x = task.reset(cond)
    for t in range(task.T):
        X[t] = x
        U[t] = act(t, x)
        if t < task.T - 1:
            x = task.step(U[t])
    return X, U


def test_task_rollout_equals_the_reset_step_loop(reach):
    """MujocoTask.rollout (the tight loop that sampling.rollout uses) gives exactly the states
    and actions of reset + step, with feedback through x, and leaves the task on that condition;
    act cannot write into the recorded state."""
    cond = reach.conditions[0]
    ctrl = reach.init_controller(cond)
    rng = np.random.default_rng(4)
    ff = ctrl.k + 0.3 * rng.standard_normal(ctrl.k.shape)
    act = lambda t, x: ctrl.K[t] @ x + ff[t]  # noqa: E731
    X1, U1 = rollout(reach, cond, act)
    assert np.array_equal(reach.state(), X1[-1])  # the task is left at the last state of cond
    X0, U0 = _generic_rollout(reach, cond, act)
    assert np.array_equal(X1, X0) and np.array_equal(U1, U0)
    X2, U2 = reach.rollout_linear(cond, ctrl.K, ff)  # the linear law formed in place
    assert np.array_equal(X2, X0) and np.array_equal(U2, U0)
    assert np.array_equal(reach.state(), X0[-1])

    def writes(t, x):
        x[0] = 1.0
        return ff[t]

    with pytest.raises(ValueError, match="read-only"):
        rollout(reach, cond, writes)


def test_task_rollout_reports_an_unstable_simulation():
    from gpsexp.tasks import SimulationError
    from gpsexp.tasks import octopus as O

    yaml = Path(__file__).resolve().parents[1] / "conf" / "task" / "octopus.yaml"
    t = make_task({**OmegaConf.to_container(OmegaConf.load(yaml)),
                   "model": O.build_mjcf(timestep=0.05, edge_modulus=3000.0), "dt": 0.05})
    with pytest.raises(SimulationError, match="unstable simulation"):
        rollout(t, t.conditions[0], lambda k, x: np.ones(t.dU))
    with pytest.raises(SimulationError, match="unstable simulation"):
        t.rollout_linear(t.conditions[0], np.zeros((t.T, t.dU, t.dX)), np.ones((t.T, t.dU)))
