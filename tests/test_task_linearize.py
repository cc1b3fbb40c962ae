"""Known-model linearization of one control step (for iLQG on the true model).

``task.linearize(cond, x, u)`` chains MuJoCo's per-physics-step ``mjd_transitionFD`` Jacobians
over the frame_skip substeps. Truths: perturbed rollouts (the linear model predicts one step of a
small perturbation), and an independent central difference of the whole control step through
``set_state`` + ``step`` in the task's (qpos, qvel) coordinates (which also checks that MuJoCo's
tangent-space layout is the task's state layout for hinge and slide joints).
"""
from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest
from omegaconf import OmegaConf

from gpsexp.tasks import make_task

CONF = Path(__file__).resolve().parents[1] / "conf" / "task"


@pytest.fixture(scope="module", params=["peg2d", "octopus"])
def case(request):
    """(task, cond, x, u): a mid-rollout state under random in-range actions, moved away from
    rest so springs, damping and velocities all matter (peg2d: torques of +-60% of the limits;
    octopus: activations 0.3 +- 0.2), with no constraint (contact, tendon limit) active during
    the step: where a soft constraint switches on within a step the step is not differentiable
    (its damping term makes the force jump), and no linearization predicts across that."""
    task = make_task(OmegaConf.load(CONF / f"{request.param}.yaml"))
    cond = task.conditions[0]
    rng = np.random.default_rng(0)
    if request.param == "octopus":
        mid, half = np.full(task.dU, 0.3), np.full(task.dU, 0.2)
    else:
        mid, half = (task.action_low + task.action_high) / 2, 0.6 * (task.action_high - task.action_low) / 2
    x = task.reset(cond)
    for _ in range(10):
        x = task.step(mid + half * rng.uniform(-1, 1, task.dU))
    u = mid + half * rng.uniform(-1, 1, task.dU)
    assert np.abs(x[task.nq:]).max() > 0.1
    assert _max_constraints(task, cond, x, u) == 0
    return task, cond, x, u


def _max_constraints(task, cond, x, u) -> int:
    """Most active constraints (MuJoCo nefc) at any substep of the control step from (x, u)."""
    task.set_state(cond, x)
    m, d = task.physics(cond).model, task.data
    d.ctrl[:] = u
    n = d.nefc
    for _ in range(task.frame_skip):
        mujoco.mj_step(m, d)
        n = max(n, d.nefc)
    return n


def _step(task, cond, x, u):
    task.set_state(cond, x)
    return task.step(u)


def test_shapes_and_state_layout(case):
    task, cond, x, u = case
    fx, fu = task.linearize(cond, x, u)
    assert fx.shape == (task.dX, task.dX) and fu.shape == (task.dX, task.dU)
    assert np.all(np.isfinite(fx)) and np.all(np.isfinite(fu))
    # positions integrate velocities: every qpos row depends on its own qvel, with a positive
    # gain below dt (damping slows the velocity within the step)
    nq = task.nq
    gain = np.diag(fx[:nq, nq:])
    assert np.all(gain > 0) and np.all(gain < task.dt)


def test_linearization_predicts_a_perturbed_step(case):
    task, cond, x, u = case
    fx, fu = task.linearize(cond, x, u)
    f0 = _step(task, cond, x, u)
    rng = np.random.default_rng(1)
    scale_x = 1e-4 * np.maximum(np.abs(x), 1.0)
    for _ in range(3):
        dx = scale_x * rng.standard_normal(task.dX)
        du = 1e-4 * (task.action_high - task.action_low).clip(max=10.0) * rng.standard_normal(task.dU)
        actual = _step(task, cond, x + dx, u + du) - f0
        pred = fx @ dx + fu @ du
        assert np.linalg.norm(pred - actual) < 1e-3 * np.linalg.norm(actual)
        # and the linear model is much better than "no change" or the state part alone
        assert np.linalg.norm(fx @ dx - actual) > 10 * np.linalg.norm(pred - actual)


def test_chained_substeps_match_a_difference_of_the_whole_step(case):
    task, cond, x, u = case
    fx, fu = task.linearize(cond, x, u)
    h = 1e-6
    Fx = np.empty_like(fx)
    for i in range(task.dX):
        e = np.zeros(task.dX)
        e[i] = h
        Fx[:, i] = (_step(task, cond, x + e, u) - _step(task, cond, x - e, u)) / (2 * h)
    Fu = np.empty_like(fu)
    for j in range(task.dU):
        e = np.zeros(task.dU)
        e[j] = h
        Fu[:, j] = (_step(task, cond, x, u + e) - _step(task, cond, x, u - e)) / (2 * h)
    np.testing.assert_allclose(fx, Fx, atol=1e-5 * max(1.0, np.abs(Fx).max()))
    np.testing.assert_allclose(fu, Fu, atol=1e-5 * max(1.0, np.abs(Fu).max()))


def test_saturated_actions_have_zero_columns():
    """Commanded actions beyond ctrlrange do not move the plant: their Jacobian columns are 0."""
    task = make_task(OmegaConf.load(CONF / "octopus.yaml"))
    cond = task.conditions[0]
    x = task.reset(cond)
    u = np.full(task.dU, 0.5)
    u[[0, 7]] = [1.3, -0.2]  # above and below the activation range [0, 1]
    _, fu = task.linearize(cond, x, u)
    np.testing.assert_array_equal(fu[:, [0, 7]], 0.0)
    assert np.all(np.abs(fu[:, [1, 2, 8]]).max(axis=0) > 1e-4)


def test_linearize_leaves_the_rollout_alone_and_checks_shapes():
    task = make_task(OmegaConf.load(CONF / "reach2d.yaml"))
    cond = task.conditions[0]
    rng = np.random.default_rng(2)
    U = rng.uniform(-3, 3, (20, task.dU))
    task.reset(cond)
    ref = [task.step(u) for u in U]
    x = task.reset(cond)
    for t, u in enumerate(U):
        task.linearize(cond, x + 0.1, -u)
        x = task.step(u)
        np.testing.assert_array_equal(x, ref[t])
    with pytest.raises(ValueError, match="linearize needs"):
        task.linearize(cond, x[:-1], U[0])
