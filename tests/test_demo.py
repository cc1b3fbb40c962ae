"""The walker demonstration (gpsexp/data/walker_demo.npz, made by ``gpsexp-demo task=walker``).

Truths: the shipped file is what conf/task/walker.yaml starts from; the noise-free rollout of its
controller on the true model reproduces the stored nominal trajectory and keeps the walker up for
all T steps while it walks forward; the planner's executed feedback law reproduces its own
trajectory exactly (a short run); bad demo arguments fail with one line.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from omegaconf import OmegaConf

from gpsexp import demo
from gpsexp.sampling import sample_controller
from gpsexp.tasks import make_task
from gpsexp.tasks.base import DATA

CONF = Path(__file__).resolve().parents[1] / "conf" / "task"


@pytest.fixture(scope="module")
def walker():
    return make_task(OmegaConf.load(CONF / "walker.yaml"))


def test_shipped_demo_keeps_walking(walker):
    cond = walker.conditions[0]
    ctrl = walker.init_controller(cond)  # init: {from: walker_demo.npz}
    assert (ctrl.T, ctrl.dU, ctrl.dX) == (500, 6, 18)
    with np.load(DATA / "walker_demo.npz", allow_pickle=False) as z:
        X_demo, U_demo, info = z["X"], z["U"], json.loads(str(z["info"]))
    assert info["command"].startswith("gpsexp-demo") and info["commit"]
    batch = sample_controller(walker, cond, ctrl, np.zeros((1, walker.T, walker.dU)))
    np.testing.assert_allclose(batch.X[0], X_demo, atol=1e-9)
    np.testing.assert_allclose(batch.U_cmd[0], U_demo, atol=1e-9)
    assert not walker.fallen(batch.X)[0]
    assert batch.metric[0] == pytest.approx(info["distance"], abs=1e-6)
    assert batch.metric[0] > 2.0  # metres in 5 s


def test_planner_reproduces_its_trajectory():
    cfg = OmegaConf.to_container(OmegaConf.load(CONF / "walker.yaml"))
    dcfg = demo.parse_args([], cfg["demo"])
    cfg["init"] = dcfg["init"]
    cfg["T"] = 12
    task = make_task(cfg)
    dcfg.update(horizon=6, replan=2, iters=1, init_iters=2)
    ctrl, X, U, info = demo.make_demo(task, task.conditions[0], dcfg)
    assert info["replay_max_abs_diff"] == 0.0  # the executed law, rolled out from x0, is the gait
    assert ctrl.K.shape == (12, 6, 18) and np.all(ctrl.cov[:, 0, 0] == dcfg["var"])


@pytest.mark.parametrize("args,match", [
    (["horizon"], "key=value"), (["bogus=1"], "bogus"), (["horizon=x"], "not a number"),
    (["replan=40", "horizon=35"], "below horizon"), (["plan.cost.0.wu=abc"], "not a number"),
])
def test_bad_arguments_one_line(args, match):
    with pytest.raises(ValueError, match=match) as exc:
        demo.parse_args(args)
    assert "\n" not in str(exc.value)


def test_main_reports_a_bad_task(capsys):
    assert demo.main(["task=nosuchtask"]) == 2
    assert "unknown task" in capsys.readouterr().err
