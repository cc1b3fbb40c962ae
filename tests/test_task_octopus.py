"""Octopus arm task (Appendix B): model dimensions, costs, metric, stability, physics sanity, render."""
from __future__ import annotations

import warnings
from pathlib import Path

import mujoco
import numpy as np
import pytest
from omegaconf import OmegaConf
from scipy.ndimage import gaussian_filter1d

from gpsexp.tasks import SimulationError, make_task
from gpsexp.tasks import octopus as O

YAML = Path(__file__).resolve().parents[1] / "conf" / "task" / "octopus.yaml"
REST = O.rest_vertices()
A0 = O.chamber_areas(REST)
L0 = O.edge_lengths(REST)
RANGES = {"long": O.LONG_RANGE, "trans": O.TRANS_RANGE, "diag": O.DIAG_RANGE}


@pytest.fixture(scope="module")
def task():
    t = make_task(OmegaConf.load(YAML))
    yield t
    t.close()


def _rollout(task, cond, U):
    """States (T, dX) under the action sequence U (T, dU), x_t before u_t is applied."""
    x = task.reset(cond)
    X = np.empty((len(U), task.dX))
    for t, u in enumerate(U):
        X[t] = x
        x = task.step(u)
    return X


def test_dimensions_and_actuators(task):
    m = task.model
    assert (m.nq, m.nv, task.dX, task.dU, m.na) == (25, 25, 50, 19, 0)
    assert task.T == 100 and task.dt == pytest.approx(0.05) and task.frame_skip == 10
    names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_ACTUATOR, a) for a in range(m.nu)]
    assert names == O.actuator_names()
    np.testing.assert_array_equal(m.actuator_ctrlrange[:18], np.tile([0.0, 1.0], (18, 1)))
    np.testing.assert_array_equal(m.actuator_ctrlrange[18], [-1.0, 1.0])
    assert np.all(m.actuator_dyntype == mujoco.mjtDyn.mjDYN_NONE)
    assert m.ntendon == 30  # 12 longitudinal + 6 transverse + 12 diagonals
    np.testing.assert_array_equal(m.qpos0, 0.0)


def test_vertex_positions_match_mujoco_sites(task):
    rng = np.random.default_rng(0)
    m, d = task.model, mujoco.MjData(task.model)
    for _ in range(3):
        q = rng.normal(0, 0.1, task.nq)
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        V = O.vertex_positions(q)
        for i in range(7):
            for s, side in enumerate("ab"):
                name = f"v0{side}" if i == 0 else f"p{i}{side}"
                sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, name)
                np.testing.assert_allclose(d.site_xpos[sid, :2], V[i, s], atol=1e-12)


def test_tip_is_linear_in_qpos(task):
    """The vertex bodies hang off the world: tip(q) = tip(0) + J q with a constant J."""
    cond = task.conditions[0]
    rng = np.random.default_rng(1)
    X = rng.normal(0, 0.2, (2, 3, task.dX))
    kin = task.kinematics(X, cond)
    J = kin["point_jac"]
    np.testing.assert_allclose(J, np.broadcast_to(J[0, 0], J.shape), atol=1e-12)
    p0 = task.kinematics(np.zeros((1, 1, task.dX)), cond)["point"][0, 0]
    np.testing.assert_allclose(p0, [3.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(kin["point"], p0 + np.einsum("ntdq,ntq->ntd", J, X[..., : task.nq]), atol=1e-12)
    # the tip is the mean of the last two vertices: J picks their x and y slides with weight 1/2
    expected = np.zeros((3, task.nq))
    expected[0, [21, 23]] = expected[1, [22, 24]] = 0.5
    np.testing.assert_allclose(J[0, 0], expected, atol=1e-12)


def test_cost_and_metric_known_values(task):
    cond = task.conditions[0]
    np.testing.assert_allclose(cond.target, [1.2, 1.2, 0.0])
    N, T = 2, task.T
    X = np.zeros((N, T, task.dX))
    U = np.full((N, T, task.dU), 0.5)
    c = task.cost(X, U, cond)
    assert c.shape == (N, T)
    z2 = 1.8**2 + 1.2**2  # tip (3, 0) - target (1.2, 1.2)
    expected = 0.5 * 1e-3 * 19 * 0.25 + 0.5 * z2 + np.sqrt(1e-5 + z2)
    np.testing.assert_allclose(c, expected, rtol=1e-12)
    # final_distance: only the last step counts; sample 1 ends with its tip on the target
    X[1, -1, [21, 23]] = -1.8
    X[1, -1, [22, 24]] = 1.2
    X[0, 10, [21, 23]] = -1.8  # an earlier close pass does not count
    X[0, 10, [22, 24]] = 1.2
    mtr = task.metric(X, cond)
    assert mtr.shape == (N,) and task.metric_name == "target_distance"
    np.testing.assert_allclose(mtr, [np.sqrt(z2), 0.0], atol=1e-12)


def test_cost_gradient_and_hessian_vs_finite_differences(task):
    """Exact gradients; the Gauss-Newton Hessian is exact here because the tip is linear in q."""
    cond = task.conditions[0]
    rng = np.random.default_rng(2)
    x = rng.normal(0, 0.3, task.dX)
    u = rng.uniform(0, 1, task.dU)
    terms = task.cost_terms_at(x[None, None], u[None, None], cond)
    z = np.concatenate([x, u])
    dX = task.dX

    def cost(zz):
        return task.cost(zz[None, None, :dX], zz[None, None, dX:], cond)[0, 0]

    def grad(zz):
        tt = task.cost_terms_at(zz[None, None, :dX], zz[None, None, dX:], cond)
        return tt.gradient()[0, 0]

    h = 1e-6
    E = np.eye(z.size)
    g_fd = np.array([(cost(z + h * e) - cost(z - h * e)) / (2 * h) for e in E])
    np.testing.assert_allclose(terms.gradient()[0, 0], g_fd, atol=1e-7)
    H_fd = np.array([(grad(z + h * e) - grad(z - h * e)) / (2 * h) for e in E])
    np.testing.assert_allclose(terms.hessian()[0, 0], H_fd, atol=1e-5)


def test_determinism(task):
    cond = task.conditions[0]
    U = np.random.default_rng(3).uniform(0, 1, (40, task.dU))
    X1 = _rollout(task, cond, U)
    other = make_task(OmegaConf.load(YAML))
    X2 = _rollout(other, other.conditions[0], U)
    np.testing.assert_array_equal(X1, X2)
    np.testing.assert_array_equal(X1, _rollout(task, cond, U))


def _check_geometry(Q, slack):
    """Chamber areas positive and bounded, tendon lengths in their (soft) limits, no fold."""
    V = O.vertex_positions(Q)
    ratio = O.chamber_areas(V) / A0
    assert ratio.min() > 0.3 and ratio.max() < 1.5, (ratio.min(), ratio.max())
    for fam, L in O.edge_lengths(V).items():
        lo, hi = RANGES[fam.split("_")[0]]
        r = L / L0[fam]
        assert r.min() > lo - slack and r.max() < hi + slack, (fam, r.min(), r.max())
    assert not O.outline_self_intersects(V).any()


def test_stress_random_and_bang_bang_activations(task):
    """20 s per sequence of uniform or bang-bang activations (base motor +-1), held for 1..40
    physics steps; every physics step checked. The tendon limits are soft constraints, so lengths
    may overshoot a limit during an impact (measured <= 0.075 of the rest length)."""
    rng = np.random.default_rng(4)
    cond = task.conditions[0]
    m, d = task.physics(cond).model, task.physics(cond).data
    n_steps = int(round(20.0 / m.opt.timestep))
    for kind, hold in [("uniform", 20), ("bang", 1), ("bang", 4), ("bang", 20), ("bang", 100), ("uniform", 2)]:
        task.reset(cond)
        Q = np.empty((n_steps, task.nq))
        for t in range(n_steps):
            if t % hold == 0:
                u = rng.uniform(0, 1, task.dU) if kind == "uniform" else rng.integers(0, 2, task.dU).astype(float)
                u[18] = 2 * u[18] - 1
                d.ctrl[:] = u
            mujoco.mj_step(m, d)
            assert d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number == 0
            Q[t] = d.qpos
        assert np.all(np.isfinite(Q)) and np.all(np.isfinite(d.qvel))
        _check_geometry(Q, slack=0.1)


def test_init_controller_is_stable_and_mostly_in_range(task):
    cond = task.conditions[0]
    ctrl = task.init_controller(cond)
    np.testing.assert_array_equal(ctrl.K, 0.0)  # kp = kd = 0: open-loop tonus plus noise
    rng = np.random.default_rng(5)
    L = np.linalg.cholesky(ctrl.cov)
    tips, clamped = [], []
    for _ in range(3):
        xi = gaussian_filter1d(rng.standard_normal((task.T, task.dU)), 2.0, axis=0)
        xi /= xi.std(axis=0, keepdims=True)
        x = task.reset(cond)
        X, U = np.empty((task.T, task.dX)), np.empty((task.T, task.dU))
        for t in range(task.T):
            U[t] = ctrl.K[t] @ x + ctrl.k[t] + L[t] @ xi[t]
            X[t] = x
            x = task.step(U[t])
        assert np.all(np.isfinite(X))
        _check_geometry(X, slack=0.05)
        clamped.append(np.mean((U[:, :18] < 0) | (U[:, :18] > 1)))
        tips.append(task.kinematics(X[None], cond, jacobian=False)["point"][0])
    assert np.mean(clamped) < 0.05
    spread = np.std(np.array(tips), axis=0)[task.T // 2:].mean()
    assert 0.01 < spread < 0.3  # the noise moves the tip, but does not wreck the arm


def test_one_side_muscles_curl_the_arm_towards_that_side(task):
    cond = task.conditions[0]
    U_a = np.zeros((40, task.dU))
    U_a[:, :6] = 1.0  # a side (+y) longitudinal muscles
    U_b = np.zeros((40, task.dU))
    U_b[:, 6:12] = 1.0
    Xa, Xb = _rollout(task, cond, U_a), _rollout(task, cond, U_b)
    Va, Vb = O.vertex_positions(Xa[-1]), O.vertex_positions(Xb[-1])
    tip_a, tip_b = Va[-1].mean(0), Vb[-1].mean(0)
    assert tip_a[1] > 0.5 and tip_a[0] < 2.0
    np.testing.assert_allclose(tip_b, tip_a * [1, -1], atol=1e-6)  # mirror symmetry of the model
    # bending: the last chamber's axis turns towards +y relative to the base edge's normal
    axis = Va[-1].mean(0) - Va[-2].mean(0)
    turn = np.arctan2(axis[1], axis[0]) - Xa[-1, 0]
    assert turn > 1.5  # more than ~85 degrees of curl
    np.testing.assert_array_less(O.edge_lengths(Va)["long_a"], 0.8 * L0["long_a"])


def test_target_is_reachable_by_curling(task):
    """A constant activation pattern (found offline by random search + hill climbing over
    constant activations) brings the tip within 0.05 of the target by the final step, with the
    arm curled by more than 80 degrees; the rest pose is 2.16 away."""
    cond = task.conditions[0]
    u = np.array([1.0, 1.0, 0.88, 1.0, 1.0, 1.0, 0.66, 0.59, 0.36, 0.11, 0.0, 0.0,
                  0.0, 0.11, 0.3, 0.19, 0.76, 0.43, 0.5])
    X = _rollout(task, cond, np.tile(u, (task.T, 1)))
    x_final = task.step(u)  # the state after the last action
    X = np.concatenate([X[1:], x_final[None]])
    np.testing.assert_allclose(task.metric(np.zeros((1, 2, task.dX)), cond), [np.hypot(1.8, 1.2)])
    assert task.metric(X[None], cond)[0] < 0.05
    V = O.vertex_positions(x_final)
    axis = V[-1].mean(0) - V[-2].mean(0)
    assert np.arctan2(axis[1], axis[0]) - x_final[0] > np.radians(80)


def test_geometry_helpers():
    w = np.linspace(0.5, 0.25, 7)
    np.testing.assert_allclose(A0, 0.5 * (w[:-1] + w[1:]) / 2)  # trapezoids of length 0.5
    np.testing.assert_allclose(L0["trans"], w[1:])
    np.testing.assert_allclose(L0["diag_ab"], np.hypot(0.5, (w[:-1] + w[1:]) / 2))
    q = np.zeros(25)
    assert not O.outline_self_intersects(O.vertex_positions(q))
    folded = O.vertex_positions(q)
    folded[6] = [[-0.2, 0.0], [0.2, -0.1]]  # tip edge dragged across the base edge
    assert O.outline_self_intersects(folded)
    flipped = REST.copy()
    flipped[..., 1] *= -1  # mirror image: every chamber inverted
    np.testing.assert_allclose(O.chamber_areas(flipped), -A0)
    with pytest.raises(ValueError, match="states need 25"):
        O.vertex_positions(np.zeros(7))


@pytest.mark.parametrize("kw, msg", [({"drag": -1.0}, "drag"), ({"long_range": (1.1, 1.5)}, "long_range"),
                                     ({"n_chambers": 0}, "n_chambers"), ({"edge_damping": -1}, "edge_damping")])
def test_builder_rejects_bad_parameters(kw, msg):
    with pytest.raises(ValueError, match=msg):
        O.build_mjcf(**kw)


def test_target_moves_with_condition_edit():
    cfg = OmegaConf.to_container(OmegaConf.load(YAML))
    cfg["test_conditions"] = [{"site_pos": {"target": [1.0, -1.0, 0.0]}}]
    t = make_task(cfg)
    np.testing.assert_allclose(t.test_conditions[0].target, [1.0, -1.0, 0.0])
    X = np.zeros((1, t.T, t.dX))
    np.testing.assert_allclose(t.metric(X, t.test_conditions[0]), [np.hypot(2.0, 1.0)])


# rendering: tests/test_task_render.py (the path must show where it is)

def test_unstable_simulation_is_reported():
    """A far too large physics timestep with stiff tendons must raise, not silently reset."""
    t = make_task({**OmegaConf.to_container(OmegaConf.load(YAML)),
                   "model": O.build_mjcf(timestep=0.05, edge_modulus=3000.0), "dt": 0.05})
    x = t.reset(t.conditions[0])
    with pytest.raises(SimulationError):
        for _ in range(200):
            x = t.step(np.ones(t.dU))
