"""task=walker and initial controllers from files (init: {from: ...}).

Truths: the dm_control walker's structure (9 DoF in its documented order, 6 motors, 18 states,
100 Hz); the standing torso height the cost targets (a PD hold of the initial pose stays at it);
the cost's analytic derivatives against central finite differences; fall detection on states
built to fall (too low, too tilted) or not; controller files written and read back exactly, and
bad files failing with one line.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from omegaconf import OmegaConf

from gpsexp import checkpoint
from gpsexp.lingauss import LinearGaussianController
from gpsexp.tasks import make_task

CONF = Path(__file__).resolve().parents[1] / "conf" / "task"


def walker_cfg(**edits) -> dict:
    cfg = OmegaConf.to_container(OmegaConf.load(CONF / "walker.yaml"))
    cfg["init"] = {"kp": 100.0, "kd": 10.0, "var": 0.01, "gravity_comp": True}
    cfg.update(edits)
    return cfg


@pytest.fixture(scope="module")
def walker():
    return make_task(walker_cfg())


def test_dimensions_and_layout(walker):
    import mujoco

    assert (walker.dX, walker.dU, walker.T) == (18, 6, 500)
    assert walker.dt == pytest.approx(0.01) and walker.frame_skip == 4
    names = [mujoco.mj_id2name(walker.model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(walker.model.njnt)]
    assert names == ["rootz", "rootx", "rooty", "right_hip", "right_knee", "right_ankle",
                     "left_hip", "left_knee", "left_ankle"]
    np.testing.assert_array_equal(walker.model.actuator_gear[:, 0], [100, 50, 20, 100, 50, 20])
    assert walker.metric_name == "distance_travelled" and walker.metric_goal == "max"


def test_pd_hold_stands_at_the_target_height(walker):
    """p_z* = 1.3 m (x[0] = 0): the standing height of the model. A PD hold with gravity
    compensation of the initial pose keeps the torso within 1 cm of it for 1 s, no fall."""
    from gpsexp.sampling import sample_controller

    cond = walker.conditions[0]
    batch = sample_controller(walker, cond, walker.init_controller(cond), np.zeros((1, walker.T, walker.dU)))
    X = batch.X[0, :100]
    assert np.abs(X[:, 0]).max() < 0.01
    assert not walker.fallen(X[None])[0]
    assert walker.cost_terms[2].target == 0.0 and walker.cost_terms[1].index == 10  # v_x = qvel[1]


def test_cost_derivatives_match_finite_differences(walker):
    rng = np.random.default_rng(0)
    cond = walker.conditions[0]
    X = rng.standard_normal((2, 3, walker.dX))
    U = rng.uniform(-1, 1, (2, 3, walker.dU))
    terms = walker.cost_terms_at(X, U, cond)
    Z = np.concatenate([X, U], -1)
    n, h = Z.shape[-1], 1e-5

    def f(Z):
        return walker.cost(Z[..., : walker.dX], Z[..., walker.dX:], cond)

    g = np.empty(Z.shape)
    for i in range(n):
        e = np.zeros(n)
        e[i] = h
        g[..., i] = (f(Z + e) - f(Z - e)) / (2 * h)
    np.testing.assert_allclose(terms.gradient(), g, atol=1e-7)
    Hfd = np.empty(Z.shape + (n,))
    for i in range(n):
        e = np.zeros(n)
        e[i] = h
        gp = walker.cost_terms_at(Z[..., : walker.dX] + e[: walker.dX], Z[..., walker.dX:] + e[walker.dX:], cond).gradient()
        gm = walker.cost_terms_at(Z[..., : walker.dX] - e[: walker.dX], Z[..., walker.dX:] - e[walker.dX:], cond).gradient()
        Hfd[..., i] = (gp - gm) / (2 * h)
    np.testing.assert_allclose(terms.hessian(), Hfd, atol=1e-7)
    # the values: 1/2 1e-4 |u|^2 + 1/2 (v_x - 2.1)^2 + 1/2 (z - 0)^2
    want = 0.5e-4 * (U**2).sum(-1) + 0.5 * (X[..., 10] - 2.1) ** 2 + 0.5 * X[..., 0] ** 2
    np.testing.assert_allclose(terms.l, want, rtol=1e-12)


def test_fall_detection_and_metric(walker):
    cond = walker.conditions[0]
    T = 50
    X = np.zeros((4, T, walker.dX))
    X[:, :, 1] = np.linspace(0, 1.0, T)  # every rollout moves 1 m forward
    X[1, 30, 0] = -0.41   # torso at 0.89 m < 0.9: fell
    X[2, 10, 2] = -1.01   # pitched back beyond 1 rad: fell
    X[3, 20, 0] = -0.39   # torso at 0.91 m, pitch 0.99: upright
    X[3, 20, 2] = 0.99
    np.testing.assert_array_equal(walker.fallen(X), [False, True, True, False])
    np.testing.assert_allclose(walker.metric(X, cond), [1.0, 0.0, 0.0, 1.0])
    extras = walker.metric_extras(X, cond)
    assert extras == {"fall_fraction": 0.5, "distance_travelled_upright": 1.0}
    assert np.isnan(walker.metric_extras(X[1:3], cond)["distance_travelled_upright"])


@pytest.mark.parametrize("fall,match", [
    ({"min_height": 0.9}, "go together"),
    ({"height_index": 0, "min_height": 0.9, "bogus": 1}, "bogus"),
    ({"tilt_index": 2, "max_tilt": -1.0}, "max_tilt"),
])
def test_bad_fall_config_one_line(fall, match):
    cfg = walker_cfg(metric={"type": "upright_displacement", "index": 1, "name": "distance_travelled", "fall": fall})
    with pytest.raises(ValueError, match=match) as exc:
        make_task(cfg)
    assert "\n" not in str(exc.value)


def _ctrl(T, dU, dX, seed=0):
    rng = np.random.default_rng(seed)
    return LinearGaussianController(rng.standard_normal((T, dU, dX)), rng.standard_normal((T, dU)),
                                    np.repeat(0.3 * np.eye(dU)[None], T, 0))


def test_init_from_demo_npz_and_checkpoint(tmp_path):
    from gpsexp.demo import save_demo

    reach = OmegaConf.to_container(OmegaConf.load(CONF / "reach2d.yaml"))
    ctrl = _ctrl(reach["T"], 2, 4)
    path = tmp_path / "demo.npz"
    save_demo(path, ctrl, np.zeros((reach["T"], 4)), np.zeros((reach["T"], 2)), {"command": "test"})
    task = make_task({**reach, "init": {"from": str(path)}})
    got = task.init_controller(task.conditions[0])
    for a in ("K", "k", "cov"):
        np.testing.assert_array_equal(getattr(got, a), getattr(ctrl, a))
    # var replaces the covariance
    task = make_task({**reach, "init": {"from": str(path), "var": 2.0}})
    np.testing.assert_array_equal(task.init_controller(task.conditions[0]).cov[0], 2.0 * np.eye(2))
    # a gpsexp checkpoint with one controller per condition (e.g. an algo=ilqg artifact)
    ck = tmp_path / "iter_0003.ckpt"
    ck.write_bytes(checkpoint.dumps({"iteration": 3, "ctrl": [ctrl.state_dict()]}))
    task = make_task({**reach, "init": {"from": str(ck)}})
    np.testing.assert_array_equal(task.init_controller(task.conditions[0]).K, ctrl.K)


def test_bad_controller_files_one_line(tmp_path):
    reach = OmegaConf.to_container(OmegaConf.load(CONF / "reach2d.yaml"))
    T = reach["T"]
    wrong = tmp_path / "wrong.npz"
    np.savez(wrong, K=np.zeros((T + 1, 2, 4)), k=np.zeros((T + 1, 2)), cov=np.repeat(np.eye(2)[None], T + 1, 0))
    partial = tmp_path / "partial.npz"
    np.savez(partial, K=np.zeros((T, 2, 4)))
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip at all")
    bad_cov = tmp_path / "badcov.npz"
    np.savez(bad_cov, K=np.zeros((T, 2, 4)), k=np.zeros((T, 2)), cov=np.repeat(-np.eye(2)[None], T, 0))
    cases = [(tmp_path / "missing.npz", "not found"), (wrong, "the task needs"), (partial, "missing arrays"),
             (junk, "not a controller"), (bad_cov, "badcov")]
    for path, match in cases:
        task = make_task({**reach, "init": {"from": str(path)}})
        with pytest.raises(ValueError, match=match) as exc:
            task.init_controller(task.conditions[0])
        assert "\n" not in str(exc.value), str(exc.value)
    with pytest.raises(ValueError, match="init.from"):
        make_task({**reach, "init": {"from": str(wrong), "kp": 1.0}})
