"""algo=lqr (Section 3): convergence on reach2d, checkpoint round trip, step-size adaptation."""
from __future__ import annotations

import dataclasses
import pickle
from pathlib import Path

import numpy as np
import pytest
from omegaconf import OmegaConf

from gpsexp import trajopt
from gpsexp.algos.lqr import LQR
from gpsexp.schema import LQRConfig
from gpsexp.tasks import make_task
from tests import lq_task

CONF = Path(__file__).resolve().parents[1] / "conf"
ALGO = dataclasses.asdict(LQRConfig())  # the CLI's defaults of algo=lqr


def _m(log, name):
    """A diagnostic metric, under its ``diag/`` name (COMMON.md convention) or its old bare name."""
    return log.metrics.get("diag/" + name, log.metrics.get(name))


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
        log = alg.iterate()
        m = log.metrics
        start = m["target_distance"] if start is None else start
        dists.append(m["eval_target_distance"])
        assert np.isfinite(m["cost"]) and _m(log, "kl") >= 0
        assert _m(log, "step_mult") >= ALGO["min_step_mult"]
    assert start > 0.2  # it does have to move
    assert min(dists) < 0.05, dists




def test_state_dict_round_trip_continues_identically(reach):
    cfg = {"name": "gmm", "max_clusters": 4, "min_samples_per_cluster": 20, "max_trajectories": 10}
    a = LQR(reach, ALGO, cfg, samples=3, rng=np.random.default_rng(5))
    for _ in range(2):
        a.iterate()
    state = pickle.loads(pickle.dumps(a.state_dict()))
    ref = [a.iterate().metrics for _ in range(2)]
    b = LQR(reach, ALGO, cfg, samples=3, rng=np.random.default_rng(999))  # different rng on purpose
    b.load_state_dict(state)
    assert b.iteration == 2
    got = [b.iterate().metrics for _ in range(2)]
    for r, g in zip(ref, got):
        assert set(r) == set(g)
        for k in {k for k in r if not k.startswith("time")}:  # same rng, data, factors: bit-exact
            assert g[k] == r[k], k
    np.testing.assert_array_equal(a.trajs[0].ctrl.K, b.trajs[0].ctrl.K)
    np.testing.assert_array_equal(a.trajs[0].ctrl.cov, b.trajs[0].ctrl.cov)
    assert a.trajs[0].step_mult == b.trajs[0].step_mult and a.iteration == b.iteration
    assert a.trajs[0].slope == b.trajs[0].slope != trajopt.FIRST_SLOPE  # the dual search's carried slope, measured


def test_each_condition_hands_its_last_eta_and_slope_to_the_next_kl_step(reach, monkeypatch):
    """The dual search starts where the condition's previous step ended: its eta and the slope it
    measured (StepResult.eta, .slope) are the next call's eta and slope."""
    a = LQR(reach, ALGO, {"name": "none"}, samples=3, rng=np.random.default_rng(5))
    seen, real = [], trajopt.kl_step

    def spy(*args, **kw):
        res = real(*args, **kw)
        seen.append((args[4], kw["slope"], res.eta, res.slope))
        return res

    monkeypatch.setattr(trajopt, "kl_step", spy)
    for _ in range(3):
        a.iterate()
    per = len(a.trajs)
    assert len(seen) == 3 * per and seen[0][1] == trajopt.FIRST_SLOPE
    for prev, nxt in zip(seen[:-per], seen[per:]):  # the same condition one iteration later
        assert (nxt[0], nxt[1]) == (prev[2], prev[3])


def test_a_checkpoint_without_the_carried_slope_loads_with_the_default(reach):
    a = LQR(reach, ALGO, {"name": "none"}, samples=3, rng=np.random.default_rng(5))
    a.iterate()
    state = pickle.loads(pickle.dumps(a.state_dict()))
    for traj in state["trajs"]:
        del traj["slope"]
    b = LQR(reach, ALGO, {"name": "none"}, samples=3, rng=np.random.default_rng(5))
    b.load_state_dict(state)
    assert [t.slope for t in b.trajs] == [-1.0] * len(b.trajs)
    assert np.isfinite(b.iterate().metrics["cost"])


# ----------------------------------------------------------------------------- step adaptation
def LinearTask():
    """tests/lq_task.py's exactly linear task (a fitted linear model is exact, so the predicted
    improvement of an LQR step equals the actual one; ``B`` can be changed between iterations
    to make the last model wrong), over 30 steps with initial variance 0.3."""
    return lq_task.LinearTask(T=30, init_var=0.3)


def _algo(task, **kw):
    cfg = {**ALGO, "kl_step": 0.05, "min_step_mult": 0.01, **kw}
    return LQR(task, cfg, {"name": "none"}, samples=6, rng=np.random.default_rng(1))


def test_step_grows_when_predictions_are_accurate():
    task = LinearTask()
    alg = _algo(task)
    l0 = alg.iterate()
    l1 = alg.iterate()
    # exact linear model: predicted and actual improvement agree (both positive)
    assert _m(l1, "predicted_improvement") > 0
    assert _m(l1, "actual_improvement") == pytest.approx(_m(l1, "predicted_improvement"), rel=0.05)
    assert _m(l1, "step_mult") > 2.0  # pred / (2 max(1e-4, pred - act)) clipped to 5
    assert _m(l1, "epsilon") == pytest.approx(_m(l0, "epsilon") * _m(l1, "step_mult"))


def test_step_shrinks_when_the_model_was_wrong():
    task = LinearTask()
    alg = _algo(task)
    alg.iterate()
    task.B = -task.B  # the model of the last iteration now predicts the wrong sign of the control
    l1 = alg.iterate()
    assert _m(l1, "predicted_improvement") > 0 > _m(l1, "actual_improvement")
    assert _m(l1, "step_mult") == pytest.approx(0.1)  # change clipped at min_change = 0.1


def test_step_floor_min_step_mult():
    task = LinearTask()
    alg = _algo(task, min_step_mult=0.5)
    alg.iterate()
    task.B = -task.B
    assert _m(alg.iterate(), "step_mult") == pytest.approx(0.5)


# ------------------------------------------------- step adaptation on a real task (reach2d)
# Three rollouts per iteration for dX + dU = 6 regression inputs and no prior: the per-step fits
# are noisy, the LQR step exploits the fit noise, and the predicted improvement overshoots the
# actual one -- the situation the shrink rule of Section 3.1 exists for.
_FEW = {"kl_step": 1.0}


def _reach_run(reach, iterations, **cfg):
    alg = LQR(reach, {**ALGO, **_FEW, **cfg}, {"name": "none"}, samples=3,
              rng=np.random.default_rng(0))
    return [alg.iterate() for _ in range(iterations)]


def test_a_diverging_forward_pass_under_the_new_fit_shrinks_the_step(reach):
    """A new dynamics fit whose closed loop under the controller is unstable makes the Laplace
    estimate J_act overflow (inf, or NaN from inf - inf): the step shrinks by the rule's smallest
    change (actual improvement -inf) instead of the seed failing on a non-finite J_act."""
    import dataclasses
    import warnings

    alg = LQR(reach, {**ALGO, "min_step_mult": 0.01}, {"name": "none"}, samples=3, rng=np.random.default_rng(0))
    alg.iterate()
    lt = alg.trajs[0]
    dyn, cost = lt.prev.dyn, lt.prev.cost
    Fm = dyn.Fm.copy()
    Fm[:, :, : reach.dX] *= 1e8  # every step multiplies the state by about 1e8: overflow
    exploding = dataclasses.replace(dyn, Fm=Fm)
    before = lt.step_mult
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no overflow warning escapes either
        d = lt.adapt(exploding, cost)
    assert d["J_act"] == np.inf and np.isfinite(d["J_prev"]) and np.isfinite(d["J_pred"])
    assert lt.step_mult == pytest.approx(max(0.01, 0.1 * before))
    assert trajopt.adapt_step(d["J_prev"], d["J_pred"], np.inf, before, min_mult=0.01) == lt.step_mult
    # the next iteration compares against that model: J_prev diverges, nothing to compare, unchanged
    lt.prev = dataclasses.replace(lt.prev, dyn=exploding)
    shrunk = lt.step_mult
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        d = lt.adapt(dyn, cost)
    assert d["J_prev"] == np.inf and lt.step_mult == shrunk


def test_step_shrinks_on_reach2d_when_improvement_is_overpredicted(reach):
    logs = _reach_run(reach, 4, min_step_mult=0.01)
    mult = [_m(log, "step_mult") for log in logs]
    assert mult[0] == 1.0  # no adaptation before there is a previous model
    assert min(np.diff(mult)) < 0, mult  # the shrink path does run
    assert mult[-1] < 0.5 * max(mult), mult
    for before, log in zip(mult, logs[1:]):
        pred, act = _m(log, "predicted_improvement"), _m(log, "actual_improvement")
        after = _m(log, "step_mult")
        assert pred == pytest.approx(_m(log, "J_prev") - _m(log, "J_pred"))
        assert act == pytest.approx(_m(log, "J_prev") - _m(log, "J_act"))
        # the rule (tested by hand in test_trajopt) is applied to the logged J_prev, J_pred, J_act
        assert after == pytest.approx(trajopt.adapt_step(
            _m(log, "J_prev"), _m(log, "J_pred"), _m(log, "J_act"), before, min_mult=0.01,
            max_mult=ALGO["max_step_mult"]), rel=1e-12)
        # change = pred / (2 (pred - act)) is < 1 exactly when act < pred / 2
        if act < pred / 2:
            assert after < before, (pred, act, before, after)
        else:
            assert after >= before, (pred, act, before, after)
    for log in logs:  # the step actually taken is the adapted one: kl_step * step_mult * T
        eps = _m(log, "epsilon")
        assert eps == pytest.approx(_FEW["kl_step"] * _m(log, "step_mult") * reach.T)
        assert _m(log, "kl") <= 1.1 * eps


def test_step_floor_min_step_mult_on_reach2d(reach):
    floor = 0.25
    logs = _reach_run(reach, 4, min_step_mult=floor)
    mult = [_m(log, "step_mult") for log in logs]
    assert min(mult) == pytest.approx(floor), mult  # the rule wanted less: clipped to the floor
    assert all(m >= floor * (1 - 1e-12) for m in mult), mult
