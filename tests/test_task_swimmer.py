"""Swimmer task (paper Appendix B): model, cost, metric, init controller and a swimming gait."""
from __future__ import annotations

import warnings
from pathlib import Path

import mujoco
import numpy as np
import pytest
from omegaconf import OmegaConf
from scipy.ndimage import gaussian_filter1d

from gpsexp.tasks import make_task

CONF = Path(__file__).resolve().parents[1] / "conf" / "task" / "swimmer.yaml"

# An open-loop travelling wave found by a grid search over amplitude (N m), frequency (Hz) and
# phase lag (rad) of the tail joint behind the head joint (see the task report): 3.8 m in 20 s.
GAIT = {"A": 100.0, "f": 0.5, "phi": 5 * np.pi / 6}


@pytest.fixture(scope="module")
def task():
    t = make_task(OmegaConf.load(CONF))
    yield t
    t.close()


def sine_gait(T, dt, A, f, phi):
    """Open-loop torques (T, 2): A sin(2 pi f t), A sin(2 pi f t + phi)."""
    t = np.arange(T) * dt
    return A * np.stack([np.sin(2 * np.pi * f * t), np.sin(2 * np.pi * f * t + phi)], axis=1)


def rollout_open_loop(task, U):
    """States X (T, dX) visited by actions U (T, dU); X[0] = x0, U[t] applied at X[t]."""
    cond = task.conditions[0]
    X = np.empty((task.T, task.dX))
    X[0] = task.reset(cond)
    for t in range(task.T - 1):
        X[t + 1] = task.step(U[t])
    return X


def rollout_controller(task, ctrl, rng, N):
    """N rollouts of u_t = K_t x_t + k_t + chol_t xi_t with smoothed unit noise xi (sigma 2 steps)."""
    xi = gaussian_filter1d(rng.standard_normal((N, task.T, task.dU)), 2.0, axis=1, mode="nearest")
    xi /= xi.std(axis=1, keepdims=True)
    X = np.empty((N, task.T, task.dX))
    U = np.empty((N, task.T, task.dU))
    cond = task.conditions[0]
    for n in range(N):
        x = task.reset(cond)
        for t in range(task.T):
            X[n, t] = x
            U[n, t] = ctrl.act(t, x, xi[n, t])
            if t < task.T - 1:
                x = task.step(U[n, t])
    return X, U


def test_dimensions_and_model(task):
    m = task.model
    assert (m.nq, m.nv, task.nq) == (5, 5, 5)
    assert (task.dX, task.dU, task.dO, task.T) == (10, 2, 8, 400)  # the policy does not see x, y
    assert task.dt == pytest.approx(0.05) and task.frame_skip == 5
    names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(m.njnt)]
    assert names == ["rootx", "rooty", "rootz", "head_joint", "tail_joint"]
    types = [int(t) for t in m.jnt_type]
    assert types == [mujoco.mjtJoint.mjJNT_SLIDE] * 2 + [mujoco.mjtJoint.mjJNT_HINGE] * 3
    # FD-linearizable integrator, contacts off, no gravity in the swimming plane, drag on.
    assert m.opt.integrator in (mujoco.mjtIntegrator.mjINT_EULER, mujoco.mjtIntegrator.mjINT_IMPLICITFAST)
    assert m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT
    assert np.allclose(m.opt.gravity, 0.0)
    assert m.opt.density > 0 and m.opt.viscosity > 0
    assert np.allclose(m.actuator_gear[:, 0], 1.0)  # u is the joint torque in N m
    assert np.all(m.actuator_ctrlrange[:, 1] >= 150.0)
    assert task.metric_name == "distance_travelled"
    assert len(task.conditions) == 1 and np.allclose(task.conditions[0].x0, 0.0)


def test_transition_fd_works(task):
    """The iLQG baseline linearizes with mjd_transitionFD (RK4 would raise here)."""
    m, d = task.model, mujoco.MjData(task.model)
    d.qvel[:] = [0.1, 0.0, 0.2, -0.3, 0.4]
    d.ctrl[:] = [20.0, -10.0]
    mujoco.mj_forward(m, d)
    A = np.zeros((2 * m.nv + m.na, 2 * m.nv + m.na))
    B = np.zeros((2 * m.nv + m.na, m.nu))
    mujoco.mjd_transitionFD(m, d, 1e-6, 1, A, B, None, None)
    assert np.all(np.isfinite(A)) and np.all(np.isfinite(B))
    # torque on the head joint accelerates the head joint (velocity row nv + 3)
    assert B[m.nv + 3, 0] > 0


def test_metric_is_rootx_displacement(task):
    rng = np.random.default_rng(0)
    X = rng.standard_normal((3, task.T, task.dX))
    out = task.metric(X, task.conditions[0])
    assert out.shape == (3,)
    np.testing.assert_allclose(out, X[:, -1, 0] - X[:, 0, 0])


def test_cost_known_values(task):
    cond = task.conditions[0]
    N, T = 2, 5
    X = np.zeros((N, T, task.dX))
    U = np.zeros((N, T, task.dU))
    X[..., 5] = 2.0  # v_x at the target: zero cost whatever the rest of the state
    X[..., :5] = np.random.default_rng(1).standard_normal((N, T, 5))
    c = task.cost(X, U, cond)
    assert c.shape == (N, T)
    np.testing.assert_allclose(c, 0.0, atol=1e-15)
    X[..., 5] = 0.5
    U[...] = [30.0, -40.0]
    np.testing.assert_allclose(task.cost(X, U, cond), 0.5 * 2e-5 * 2500.0 + 0.5 * 1.5**2)


def test_cost_derivatives_match_finite_differences(task):
    cond = task.conditions[0]
    rng = np.random.default_rng(2)
    T = 4
    X = rng.standard_normal((1, T, task.dX))
    U = 50.0 * rng.standard_normal((1, T, task.dU))
    terms = task.cost_terms_at(X, U, cond)
    g, H = terms.gradient()[0], terms.hessian()[0]
    n = task.dX + task.dU
    Z = np.concatenate([X, U], axis=-1)[0]

    def cost_z(Zp):
        return task.cost(Zp[None, :, : task.dX], Zp[None, :, task.dX:], cond)[0]

    def grad_z(Zp):
        t = task.cost_terms_at(Zp[None, :, : task.dX], Zp[None, :, task.dX:], cond)
        return t.gradient()[0]

    h = 1e-4
    g_fd = np.empty((T, n))
    H_fd = np.empty((T, n, n))
    for i in range(n):
        e = np.zeros(n)
        e[i] = h
        g_fd[:, i] = (cost_z(Z + e) - cost_z(Z - e)) / (2 * h)
        H_fd[:, :, i] = (grad_z(Z + e) - grad_z(Z - e)) / (2 * h)
    np.testing.assert_allclose(g, g_fd, rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(H, H_fd, rtol=1e-6, atol=1e-8)
    # only v_x and the actions enter the cost
    assert H[0, 5, 5] == pytest.approx(1.0) and np.allclose(np.diag(H[0])[10:], 2e-5)
    # the quadratic expansion reproduces the (exactly quadratic) cost away from the expansion point
    Q = task.cost_expansion(X, U, cond)
    assert Q.Cm.shape == (T, n, n)
    X2, U2 = X + rng.standard_normal(X.shape), U + rng.standard_normal(U.shape)
    np.testing.assert_allclose(Q.evaluate(X2, U2), task.cost(X2, U2, cond), rtol=1e-10)


def test_sinusoidal_gait_swims_forward(task):
    U = sine_gait(task.T, task.dt, **GAIT)
    X = rollout_open_loop(task, U)
    assert np.all(np.isfinite(X))
    dist = task.metric(X[None], task.conditions[0])[0]
    assert dist > 1.5  # metres in 20 s (the paper's swimmers reach about 2 m and more)
    # the cost rewards swimming: the gait costs less per step than lying still (1/2 * 2^2 = 2)
    c_gait = task.cost(X[None], U[None], task.conditions[0]).mean()
    assert c_gait < 1.9
    # reversing the wave (negative phase lag) swims backwards
    Xr = rollout_open_loop(task, sine_gait(task.T, task.dt, GAIT["A"], GAIT["f"], -GAIT["phi"]))
    assert Xr[-1, 0] - Xr[0, 0] < 0.5 * dist


def test_init_controller_finite_explores_but_does_not_swim(task):
    cond = task.conditions[0]
    ctrl = task.init_controller(cond)
    assert ctrl.K.shape == (task.T, 2, 10) and ctrl.k.shape == (task.T, 2)
    # PD hold of the straight pose on the two joints only
    np.testing.assert_allclose(ctrl.K[0][:, [3, 4, 8, 9]], -np.array([[30.0, 0, 10.0, 0], [0, 30.0, 0, 10.0]]))
    np.testing.assert_allclose(np.delete(ctrl.K[0], [3, 4, 8, 9], axis=1), 0.0)
    X, U = rollout_controller(task, ctrl, np.random.default_rng(3), N=4)
    assert np.all(np.isfinite(X)) and np.all(np.isfinite(U))
    dist = task.metric(X, cond)
    assert np.all(np.abs(dist) < 0.6)  # no forward motion "initiated" by the noise
    joint_std = np.degrees(X[:, :, 3:5].std(axis=(0, 1)))
    assert np.all(joint_std > 8.0) and np.all(joint_std < 60.0)  # explores, within the +-100 deg limits
    assert np.abs(U).max() < 150.0  # the model's torque clamp is not reached


def test_rollouts_deterministic_under_seed(task):
    ctrl = task.init_controller(task.conditions[0])
    X1, U1 = rollout_controller(task, ctrl, np.random.default_rng(7), N=1)
    X2, U2 = rollout_controller(task, ctrl, np.random.default_rng(7), N=1)
    X3, _ = rollout_controller(task, ctrl, np.random.default_rng(8), N=1)
    np.testing.assert_array_equal(X1, X2)
    np.testing.assert_array_equal(U1, U2)
    assert not np.allclose(X1, X3)


# rendering: tests/test_task_render.py (the path must show where it is)

if __name__ == "__main__":  # the grid search behind GAIT: python tests/test_task_swimmer.py (~15 s)
    import itertools

    sw = make_task(OmegaConf.load(CONF))
    rows = []
    for A, f, phi in itertools.product([20.0, 50.0, 100.0, 150.0], [0.2, 0.3, 0.4, 0.5, 0.6, 0.8, 1.0],
                                       np.linspace(-np.pi, np.pi, 13)[:-1]):
        Ug = sine_gait(sw.T, sw.dt, A, f, phi)
        Xg = rollout_open_loop(sw, Ug)
        rows.append((Xg[-1, 0] - Xg[0, 0], sw.cost(Xg[None], Ug[None], sw.conditions[0]).mean(), A, f, phi))
    for A in sorted({r[2] for r in rows}):
        best = max((r for r in rows if r[2] == A), key=lambda r: r[0])
        cheap = min((r for r in rows if r[2] == A), key=lambda r: r[1])
        print(f"A={A:5.0f} N m  farthest: {best[0]:.2f} m (f={best[3]} Hz, phi={best[4]:+.3f}, cost {best[1]:.3f})"
              f"  cheapest: cost {cheap[1]:.3f} ({cheap[0]:.2f} m)")
