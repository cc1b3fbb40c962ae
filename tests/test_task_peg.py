"""2D and 3D peg insertion tasks (Appendix B): configs, geometry, physics, scripted insertion."""
from __future__ import annotations

import os
import warnings
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is first imported (headless rendering)

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402
from scipy.ndimage import gaussian_filter1d  # noqa: E402

from gpsexp.tasks import make_task  # noqa: E402
from gpsexp.tasks.peg import scripted_insertion, solve_ik  # noqa: E402

CONF = Path(__file__).resolve().parents[1] / "conf" / "task"
NAMES = ["peg2d", "peg3d"]
DIMS = {"peg2d": (6, 3), "peg3d": (12, 6)}
RADIUS = {"peg2d": 0.2, "peg3d": 0.1}
PEG_LENGTH, DEPTH = 0.5, 0.15


def load(name: str):
    return OmegaConf.load(CONF / f"{name}.yaml")


@pytest.fixture(scope="module", params=NAMES)
def name(request):
    return request.param


@pytest.fixture(scope="module")
def task(name):
    return make_task(load(name))


@pytest.fixture(scope="module")
def holes(name):
    return make_task(load(f"{name}_holes"))


def inserted_qpos(task, cond):
    """Joint angles with the tip exactly at the target and the peg vertical (IK)."""
    up = np.array([0.0, 0.0, 1.0])
    return solve_ik(task.model, cond.x0[: task.nq], cond.target, cond.target + PEG_LENGTH * up, tol=1e-26)


def smoothed_noise(rng, T, dU):
    xi = gaussian_filter1d(rng.standard_normal((T, dU)), 2.0, axis=0)
    return xi / xi.std(axis=0)


def rollout(task, cond, ctrl, xi):
    X = np.empty((task.T, task.dX))
    U = np.empty((task.T, task.dU))
    x = task.reset(cond)
    for t in range(task.T):
        X[t] = x
        U[t] = ctrl.K[t] @ x + ctrl.k[t] + ctrl.chol[t] @ xi[t]
        x = task.step(U[t])
    return X, U


# -- configuration ---------------------------------------------------------------------------
def test_dimensions_and_physics_settings(task, name):
    dX, dU = DIMS[name]
    m = task.model
    assert (task.dX, task.dU, task.dO, task.T) == (dX, dU, dX, 800)
    assert task.dt == pytest.approx(0.01) and task.frame_skip == 2
    assert m.opt.timestep == pytest.approx(0.005)
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert np.all(m.jnt_type == mujoco.mjtJoint.mjJNT_HINGE) and m.nq == m.nv == dU
    assert np.all(m.actuator_ctrllimited == 1)
    assert np.all(np.abs(m.actuator_ctrlrange) <= 20.0) and np.all(np.abs(m.actuator_ctrlrange) >= 10.0)
    assert np.allclose(m.dof_damping, 1.0) and np.allclose(m.dof_armature, 0.04)
    assert task.metric_name == "target_distance"
    assert len(task.conditions) == 1 and task.test_conditions == []


def test_peg_length_and_slot_geometry(task):
    """Tip 0.5 from the peg's joint axis; the slot leaves a few mm of clearance and is 0.15 deep."""
    cond = task.conditions[0]
    m = task.physics(cond).model
    d = mujoco.MjData(m)
    d.qpos[:] = cond.x0[: task.nq]
    mujoco.mj_kinematics(m, d)
    s = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "tip")
    peg = m.site_bodyid[s]
    assert np.linalg.norm(d.site_xpos[s] - d.xpos[peg]) == pytest.approx(PEG_LENGTH)
    radius = m.geom_size[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "peg"), 0]
    hole = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "hole")
    geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] == hole]
    tops = {g: m.geom_pos[g, 2] + m.geom_size[g, 2] for g in geoms}
    walls = [g for g in geoms if tops[g] == max(tops.values())]
    # inner faces of the walls facing the target along each horizontal axis of the slot
    axes = [0] if task.nq == 3 else [0, 1]
    for ax in axes:
        other = 1 - ax
        inner = [abs(m.geom_pos[g, ax]) - m.geom_size[g, ax] for g in walls if abs(m.geom_pos[g, other]) < 1e-9]
        assert len(inner) == 2
        assert 0.001 <= 2 * min(inner) - 2 * radius <= 0.006  # clearance of a few mm
    site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "target")
    assert m.site_pos[site, 2] == pytest.approx(min(tops.values()))  # target on the bottom plate
    assert max(tops.values()) - min(tops.values()) == pytest.approx(DEPTH)


def test_planar_forward_kinematics_closed_form():
    """peg2d: tip = sum_i L_i (cos th_i, -sin th_i) in (x, z), th_i cumulative, L = 0.6, 0.6, 0.5."""
    task = make_task(load("peg2d"))
    cond = task.conditions[0]
    rng = np.random.default_rng(3)
    Q = rng.uniform(-np.pi, np.pi, (5, 3))
    X = np.concatenate([Q, np.zeros_like(Q)], axis=1)[:, None]
    P = task.kinematics(X, cond, jacobian=False)["point"][:, 0]
    th = np.cumsum(Q, axis=1)
    L = np.array([0.6, 0.6, 0.5])
    expect = np.stack([(L * np.cos(th)).sum(1), np.zeros(5), -(L * np.sin(th)).sum(1)], axis=1)
    np.testing.assert_allclose(P, expect, atol=1e-12)


def test_hole_files_equal_base_except_conditions(name):
    """Figure 2's task is Figure 1's with other conditions; only peg3d's GMM stride default
    (Figure 1's speed target; the holes tasks' GPS results were measured at stride 1) differs."""
    base = OmegaConf.to_container(load(name))
    fig2 = OmegaConf.to_container(load(f"{name}_holes"))
    assert base.pop("prior_defaults", None) == ({"gmm": {"stride": 4}} if name == "peg3d" else None)
    strip = lambda c: {k: v for k, v in c.items() if k not in ("name", "conditions", "test_conditions")}
    assert strip(base) == strip(fig2)
    assert fig2["name"] == f"{name}_holes"


def test_hole_conditions_move_the_target(task, holes, name):
    base_target = task.conditions[0].target
    conds = holes.conditions + holes.test_conditions
    assert len(holes.conditions) == 4 and len(holes.test_conditions) == 4
    targets = np.array([c.target for c in conds])
    hole_pos = np.array([c.edits["body_pos"]["hole"] for c in conds])
    default_hole = task.model.body_pos[mujoco.mj_name2id(task.model, mujoco.mjtObj.mjOBJ_BODY, "hole")]
    # the target is a fixed offset from the hole body: it moves with the hole
    np.testing.assert_allclose(targets - hole_pos, np.broadcast_to(base_target - default_hole, targets.shape),
                               atol=1e-12)
    r = np.linalg.norm(targets - base_target, axis=1)
    assert np.all(r <= RADIUS[name] + 1e-9) and np.all(r > 0.01)
    assert len({tuple(np.round(t, 6)) for t in targets}) == 8  # all distinct
    assert all(np.array_equal(c.x0, task.conditions[0].x0) for c in conds)
    # the model edit is undone when the default condition is applied again
    x_end = holes.reset(conds[3])
    assert np.allclose(holes.data.site_xpos[holes.target_site], conds[3].target)
    holes.reset(holes.conditions[0])
    assert np.allclose(holes.data.site_xpos[holes.target_site], holes.conditions[0].target)
    assert np.array_equal(x_end, conds[3].x0)


def test_hydra_loads_task_options():
    pytest.importorskip("hydra")
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=str(CONF.parent), version_base=None):
        for option in ["peg2d", "peg3d", "peg2d_holes", "peg3d_holes"]:
            cfg = compose(overrides=[f"+task={option}"])
            assert OmegaConf.to_container(cfg.task) == OmegaConf.to_container(load(option))
            t = make_task(cfg.task)
            assert t.name == option


# -- simulation ------------------------------------------------------------------------------
def test_zero_torque_keeps_rest_state_and_steps_run(task):
    """Gravity off and no contact at x0: zero torque leaves the arm exactly at rest."""
    cond = task.conditions[0]
    x = task.reset(cond)
    np.testing.assert_array_equal(x, cond.x0)
    for _ in range(10):
        x = task.step(np.zeros(task.dU))
    assert x.shape == (task.dX,)
    np.testing.assert_allclose(x, cond.x0, atol=1e-12)
    u = np.full(task.dU, 5.0)
    for _ in range(5):
        x = task.step(u)
    assert np.all(np.abs(x[task.nq:]) > 0)  # torques move every joint


def test_torque_limits_clip_huge_actions(task):
    cond = task.conditions[0]
    task.reset(cond)
    for _ in range(100):
        x = task.step(np.full(task.dU, 1e6))
    assert np.all(np.isfinite(x))
    np.testing.assert_allclose(task.data.actuator_force, task.model.actuator_ctrlrange[:, 1])


def test_cost_shape_and_value_at_target(task):
    cond = task.conditions[0]
    q = inserted_qpos(task, cond)
    X = np.zeros((2, 3, task.dX))
    X[0, :, : task.nq] = q
    X[1] = cond.x0
    U = np.ones((2, 3, task.dU))
    c = task.cost(X, U, cond)
    assert c.shape == (2, 3)
    alpha, wu = 1e-5, 1e-6
    np.testing.assert_allclose(c[0], np.sqrt(alpha) + 0.5 * wu * task.dU, rtol=1e-6)
    tip0 = task.kinematics(cond.x0[None, None], cond, jacobian=False)["point"][0, 0]
    d2 = np.sum((tip0 - cond.target) ** 2)
    np.testing.assert_allclose(c[1], 0.5 * d2 + np.sqrt(alpha + d2) + 0.5 * wu * task.dU, rtol=1e-12)


def test_metric_known_states(task):
    cond = task.conditions[0]
    q = inserted_qpos(task, cond)
    T = 6
    X = np.repeat(cond.x0[None, None], T, axis=1).copy()
    X[0, 4, : task.nq] = q  # passes through the target once: min distance 0
    m = task.metric(X, cond)
    assert m.shape == (1,) and m[0] < 1e-6
    tip0 = task.kinematics(cond.x0[None, None], cond, jacobian=False)["point"][0, 0]
    start = np.linalg.norm(tip0 - cond.target)
    assert task.metric(X[:, :3], cond)[0] == pytest.approx(start)
    assert 0.5 < start < 1.1  # insertion needs a real motion (the paper's plots start near 1)


def test_determinism_under_seed(name):
    a, b = make_task(load(name)), make_task(load(name))
    a.T = b.T = 100
    cond = a.conditions[0]
    ctrl = a.init_controller(cond)
    xi = smoothed_noise(np.random.default_rng(7), a.T, a.dU)
    Xa, Ua = rollout(a, cond, ctrl, xi)
    Xa2, _ = rollout(a, cond, ctrl, xi)
    Xb, Ub = rollout(b, b.conditions[0], b.init_controller(b.conditions[0]), xi)
    np.testing.assert_array_equal(Xa, Xa2)
    np.testing.assert_array_equal(Xa, Xb)
    np.testing.assert_array_equal(Ua, Ub)
    Xc, _ = rollout(a, cond, ctrl, smoothed_noise(np.random.default_rng(8), a.T, a.dU))
    assert not np.allclose(Xa, Xc)


def test_init_controller_holds_pose_and_explores(task):
    """Noise-free: the PD hold keeps x0 exactly; with smoothed noise the tip moves cm, not m."""
    cond = task.conditions[0]
    ctrl = task.init_controller(cond)
    assert ctrl.K.shape == (task.T, task.dU, task.dX)
    X0, U0 = rollout(task, cond, ctrl, np.zeros((task.T, task.dU)))
    np.testing.assert_allclose(X0, np.broadcast_to(cond.x0, X0.shape), atol=1e-12)
    np.testing.assert_allclose(U0, 0.0, atol=1e-12)
    dev = []
    for seed in range(3):
        X, _ = rollout(task, cond, ctrl, smoothed_noise(np.random.default_rng(seed), task.T, task.dU))
        assert np.all(np.isfinite(X))
        assert np.abs(X[:, : task.nq] - cond.x0[: task.nq]).max() < 0.3
        P = task.kinematics(X[None], cond, jacobian=False)["point"][0]
        dev.append(np.linalg.norm(P - P[0], axis=-1))
    dev = np.array(dev)
    rms = np.sqrt(np.mean(dev**2))
    assert 0.01 < rms < 0.08 and dev.max() < 0.2
    assert task.metric(X[None], cond)[0] > 0.5  # noise alone does not insert the peg


# -- the peg really goes in, and the slot is real --------------------------------------------
def test_scripted_insertion_reaches_bottom_at_every_hole(holes):
    for cond in holes.conditions + holes.test_conditions:
        X, U = scripted_insertion(holes, cond)
        assert np.all(np.abs(U) <= holes.model.actuator_ctrlrange[:, 1] + 1e-12)
        assert holes.metric(X[None], cond)[0] < 0.01, cond.label


def test_misaimed_insertion_is_blocked_at_surface(task, name):
    cond = task.conditions[0]
    axes = [0] if name == "peg2d" else [0, 1]
    for ax in axes:
        for sign in (1.0, -1.0):
            X, _ = scripted_insertion(task, cond, aim_offset=0.03 * sign * np.eye(3)[ax])
            assert task.metric(X[None], cond)[0] > 0.1
            tip = task.kinematics(X[None, -1:], cond, jacobian=False)["point"][0, 0]
            # pressed down at the torque limits, the peg stays on the surface (within 5 mm)
            assert tip[2] > cond.target[2] + DEPTH - 0.005
    X, _ = scripted_insertion(task, cond, aim_offset=(0.01, 0.0, 0.0))  # 1 cm off: the tip chamfers in
    assert task.metric(X[None], cond)[0] < 0.01


# -- rendering -------------------------------------------------------------------------------
# rendering: tests/test_task_render.py (the path must show where it is)


def test_the_wider_slot_variant_leaves_10_mm_on_every_condition():
    """peg2d_holes_w10: peg2d_holes' holes, with the floor boxes 5 mm further apart on each
    condition, so the slot is 0.054 wide around the 0.04 peg (10 mm clearance against 4 mm)."""
    from gpsexp.config import compose

    base = make_task(load("peg2d_holes"))
    wide = make_task(compose(["task=peg2d_holes_w10", "algo=lqr", "prior=none"]).task)

    def gap(task, cond):
        m = task.physics(cond).model
        left, right = (mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, g) for g in ("floor_left", "floor_right"))
        return (m.geom_pos[right, 0] - m.geom_size[right, 0]) - (m.geom_pos[left, 0] + m.geom_size[left, 0])

    conds = list(zip(base.conditions + base.test_conditions, wide.conditions + wide.test_conditions))
    assert len(conds) == 8
    for b, w in conds:
        assert gap(base, b) == pytest.approx(0.044) and gap(wide, w) == pytest.approx(0.054)
        np.testing.assert_array_equal(b.edits["body_pos"]["hole"], w.edits["body_pos"]["hole"])
