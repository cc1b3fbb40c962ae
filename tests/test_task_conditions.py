"""One simulator per condition: working with one condition never moves another's hole.

Conditions used to edit one shared MjModel in place, so computing the kinematics, cost or render
of train1 in the middle of a train0 rollout moved train0's hole under the peg. Each condition now
owns a Physics (model copy with its edits, rollout data, scratch data, renderer).
"""
from __future__ import annotations

import warnings
from pathlib import Path

import mujoco
import numpy as np
import pytest
from omegaconf import OmegaConf

from gpsexp.sampling import rollout
from gpsexp.tasks import ASSETS, Condition, Task, make_task
from gpsexp.tasks.peg import scripted_insertion

CONF = Path(__file__).resolve().parents[1] / "conf" / "task"


@pytest.fixture(scope="module")
def holes():
    t = make_task(OmegaConf.load(CONF / "peg2d_holes.yaml"))
    yield t
    t.close()


def _hole(model) -> np.ndarray:
    return model.body_pos[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "hole")].copy()


@pytest.fixture(scope="module")
def insertion(holes):
    """The scripted insertion into train0's slot: commanded actions and the states they give."""
    c0 = holes.conditions[0]
    X, U = scripted_insertion(holes, c0)
    assert holes.metric(X[None], c0)[0] < 0.01  # the peg reaches the slot bottom
    return X, U


def test_task_satisfies_the_protocol(holes):
    assert isinstance(holes, Task)
    assert holes.metric_goal == "min"


def test_each_condition_has_its_own_model_with_its_hole(holes):
    cfg = OmegaConf.to_container(OmegaConf.load(CONF / "peg2d_holes.yaml"))
    specs = cfg["conditions"] + cfg["test_conditions"]
    conds = holes.conditions + holes.test_conditions
    default = _hole(mujoco.MjModel.from_xml_path(str(ASSETS / "peg2d.xml")))
    models = set()
    for spec, c in zip(specs, conds):
        phys = holes.physics(c)
        np.testing.assert_allclose(_hole(phys.model), spec["body_pos"]["hole"])
        models.add(id(phys.model))
    assert len(models) == 8
    np.testing.assert_array_equal(_hole(holes.model), default)  # the task's model is never edited


def test_interleaved_conditions_leave_a_rollout_and_its_costs_unchanged(holes, insertion):
    """Replay train0's insertion step by step; between steps compute the kinematics, cost,
    metric, linearization and render of train1 (whose slot is 0.13 to the side). The rollout and
    the costs are bit-identical to the uninterrupted ones, and each hole stays where its config
    puts it. A leak would move train0's slot under the descending peg (checked: replaying the
    same actions against train1's slot gives a different rollout)."""
    c0, c1 = holes.conditions[:2]
    X_ref, U = insertion
    cost_ref, metric_ref = holes.evaluate(X_ref[None], U[None], c0)
    X1 = X_ref[None, ::40]  # some states to evaluate under train1
    U1 = U[None, ::40]
    cost1_ref, metric1_ref = holes.evaluate(X1, U1, c1)
    kin1_ref = holes.kinematics(X1, c1)
    x = holes.reset(c0)
    X = np.empty_like(X_ref)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # render may be unavailable here
        for t in range(holes.T):
            X[t] = x
            if t % 8 == 0:
                np.testing.assert_array_equal(holes.kinematics(X1, c1)["point"], kin1_ref["point"])
                np.testing.assert_array_equal(holes.cost(X1, U1, c1), cost1_ref)
            if t % 100 == 0:
                np.testing.assert_array_equal(holes.evaluate(X1, U1, c1)[1], metric1_ref)
                holes.linearize(c1, X_ref[t], U[t])
                holes.init_controller(c1)
                holes.render(X_ref[t], c1, path=kin1_ref["point"][0])
            if t < holes.T - 1:
                x = holes.step(U[t])
    np.testing.assert_array_equal(X, X_ref)
    cost, metric = holes.evaluate(X[None], U[None], c0)
    np.testing.assert_array_equal(cost, cost_ref)
    np.testing.assert_array_equal(metric, metric_ref)
    for c in (c0, c1):
        np.testing.assert_allclose(_hole(holes.physics(c).model), c.edits["body_pos"]["hole"])
        holes.reset(c)
        np.testing.assert_allclose(holes.data.site_xpos[holes.target_site], c.target, atol=1e-12)
    # the test can fail: the same actions against train1's slot do not insert the peg
    X_other, _ = rollout(holes, c1, lambda t, x: U[t])
    assert np.abs(X_other - X_ref).max() > 0.05
    assert holes.metric(X_other[None], c0)[0] > 0.1


def test_set_state_starts_a_rollout_anywhere(holes, insertion):
    """set_state(cond, x_t) then the recorded actions reproduce the rest of the rollout (no
    contact yet at t = 100: only the solver warmstart differs, which is then irrelevant)."""
    X_ref, U = insertion
    c0 = holes.conditions[0]
    t0 = 100
    x = holes.set_state(c0, X_ref[t0])
    np.testing.assert_array_equal(x, X_ref[t0])
    for t in range(t0, t0 + 50):
        x = holes.step(U[t])
    np.testing.assert_allclose(x, X_ref[t0 + 50], rtol=0, atol=1e-10)
    with pytest.raises(ValueError, match="state must have shape"):
        holes.set_state(c0, X_ref[t0][:-1])


def test_foreign_condition_gets_its_own_simulator(holes):
    """A Condition made outside the task (same edits as train2) simulates on a new model copy."""
    c2 = holes.conditions[2]
    other = Condition(9, True, c2.x0, c2.target, c2.edits)
    assert holes.physics(other) is not holes.physics(c2)
    np.testing.assert_allclose(_hole(holes.physics(other).model), _hole(holes.physics(c2).model))
    with pytest.raises(ValueError, match="expected a Condition"):
        holes.physics("train0")


def test_step_before_reset_is_an_error():
    t = make_task(OmegaConf.load(CONF / "reach2d.yaml"))
    with pytest.raises(RuntimeError, match="reset"):
        t.step(np.zeros(t.dU))
