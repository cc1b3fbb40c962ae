"""gpsexp.watch (has a policy's curve stalled?) by hand, the runner's one-line warning, and the
summary table's policy columns."""
import logging
import types

import numpy as np

from gpsexp import runner, watch
from gpsexp.algos.base import IterationLog


def test_stalled_by_hand():
    # min goal, margin 0.05, window 3: the value 3 iterations ago against the best of the last 3
    assert not watch.stalled([1.0, 0.99, 0.98], "min", 0.05, 3)  # too short: 3 values, need 4
    assert watch.stalled([1.0, 0.99, 0.98, 0.97], "min", 0.05, 3)  # gained 0.03 < 0.05
    assert not watch.stalled([1.0, 0.99, 0.98, 0.94], "min", 0.05, 3)  # gained 0.06
    assert not watch.stalled([2.0, 1.0, 0.99, 0.98, 0.97], "min", 0.05, 3, success=1.0)  # reached 1.0
    assert watch.stalled([2.0, 1.01, 1.0, 1.0, 1.0], "min", 0.05, 3, success=0.5)
    # max goal (distance travelled): gains are increases
    assert watch.stalled([0.1, 0.12, 0.11, 0.13], "max", 0.1, 3)
    assert not watch.stalled([0.1, 0.12, 0.11, 0.25], "max", 0.1, 3)
    assert not watch.stalled([0.1, 3.5, 3.4, 3.4, 3.4], "max", 0.1, 3, success=3.0)
    assert not watch.stalled([1.0] * 10, "min", 0.05, 0)  # window 0: never
    msg = watch.stall_message("target_distance", [1.87, 1.7, 1.64], "min", 0.05, 2, 0.1, 0.03)
    assert msg.startswith("policy_target_distance has not improved by 0.05 in 2 iterations: 1.87 at the start, "
                          "best 1.64, now 1.64, short of 0.1 (its controllers: 0.03)")
    assert "\n" not in msg


class _Algo:
    """Iterations whose policy metric creeps down 0.005 per iteration from 1.87."""

    def __init__(self):
        self.i = 0

    def iterate(self):
        self.i += 1
        return IterationLog(self.i - 1, 5, {"target_distance": 1.0, "eval_target_distance": 0.03,
                                            "policy_target_distance": 1.87 - 0.005 * self.i})

    def state_dict(self):
        return {"i": self.i}


class _RunLog:
    def __getattr__(self, name):
        return lambda *a, **k: None


def test_runner_warns_once_when_the_policy_stalls(caplog):
    task = types.SimpleNamespace(metric_name="target_distance", metric_goal="min", metric_stall_margin=0.05,
                                 metric_success=0.1)
    resolved = {"iterations": 12, "stall_iterations": 5, "render_every": 0, "checkpoint_every": 0}
    with caplog.at_level(logging.INFO, logger="gpsexp"):
        runner.seed.run_iterations(resolved, task, _Algo(), _RunLog(), [], "seed 0")
    warns = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warns) == 1  # once: at iteration 6 (0.025 gained in 5 iterations), not again after
    assert warns[0].startswith("[seed 0] policy_target_distance has not improved by 0.05 in 5 iterations")
    assert "its controllers: 0.03" in warns[0]
    # a stall window of 0 never warns
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="gpsexp"):
        runner.seed.run_iterations({**resolved, "stall_iterations": 0}, task, _Algo(), _RunLog(), [], "seed 0")
    assert not [r for r in caplog.records if r.levelno == logging.WARNING]


def test_summary_has_the_policy_columns_and_the_stall_line():
    rows = [{"samples": 5 * (i + 1), "target_distance": 0.5 - 0.01 * i, "eval_target_distance": 0.04,
             "policy_target_distance": 1.8 - 0.001 * i, "test_target_distance": 1.9} for i in range(12)]
    ok = [{"samples": 5 * (i + 1), "target_distance": 0.5, "policy_target_distance": 0.05,
           "test_target_distance": 0.07} for i in range(12)]
    res = [runner.SeedResult(0, "a" * 32, "FINISHED", rows), runner.SeedResult(1, "b" * 32, "FINISHED", ok)]
    lines = runner.summary_lines(res, "target_distance", "min", {"margin": 0.05, "window": 10, "success": 0.1})
    assert lines[0].split()[-3:] == ["policy", "test", "samples"]
    assert lines[1].split()[4:7] == ["0.3900", "1.7890", "1.9000"]  # best of the samples' metric, policy, test
    assert lines[2].split()[5:7] == ["0.0500", "0.0700"]
    assert len(lines) == 4 and lines[3].startswith("seed 0: policy_target_distance has not improved by 0.05")
    # a run without a policy has neither column nor note
    plain = [runner.SeedResult(0, "c" * 32, "FINISHED", [{"samples": 5, "target_distance": 0.3}])]
    lines = runner.summary_lines(plain, "target_distance", "min", {"margin": 0.05, "window": 1, "success": 0.1})
    assert "policy" not in lines[0] and len(lines) == 2
    assert np.isclose(float(lines[1].split()[3]), 0.3)


def test_lagging_fires_while_the_policy_stays_short_of_its_controllers_and_not_once_it_caught_up():
    # the jam: the policy sits at the slot's mouth (0.15) while its controllers insert (0.002);
    # median shortfall 0.148 over the last 3 iterations, above the margin 0.05
    jam_p, jam_c = [0.9, 0.15, 0.15, 0.15], [0.9, 0.002, 0.002, 0.002]
    assert np.isclose(watch.lagging(jam_p, jam_c, "min", 0.05, 3), 0.148)
    assert watch.lagging(jam_p[:3], jam_c[:3], "min", 0.05, 3) is None  # 3 pairs: too short
    assert np.isclose(watch.lagging([0.9, 0.15, 0.15, 0.07], jam_c, "min", 0.05, 3), 0.148)  # 0.068 short now
    assert watch.lagging([0.9, 0.15, 0.15, 0.04], jam_c, "min", 0.05, 3) is None  # 0.038 short now: caught up
    # a walker: the policy fell (0 m) for two of the last three iterations, walks now: silent
    walk_c = [4.9, 4.9, 4.9, 4.9]
    assert watch.lagging([4.9, 0.0, 0.0, 5.1], walk_c, "max", 0.2, 3) is None
    assert np.isclose(watch.lagging([4.9, 0.0, 5.1, 0.0], walk_c, "max", 0.2, 3), 4.9)
    assert watch.lagging([4.9, 0.0, 0.0, 4.8], walk_c, "max", 0.2, 3) is None  # 0.1 short now: within the margin
    rows = [{"policy_target_distance": p, "eval_target_distance": c} for p, c in zip(jam_p, jam_c)]
    msg = watch.check_rows(rows, "target_distance", "min", {"margin": 0.05, "window": 3, "success": 0.1})
    assert msg.startswith("policy_target_distance has stayed short of its controllers for 3 iterations: "
                          "median shortfall 0.148 (now policy 0.15, controllers 0.002)")
