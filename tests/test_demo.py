"""The walker demonstration (gpsexp/data/walker_demo.npz, made by ``gpsexp-demo task=walker``).

Truths: the TVLQR tracking gains equal scipy's discrete algebraic Riccati solution far from the
horizon end on a time-invariant system, and the one-step closed form at the end; the shipped file
is what conf/task/walker.yaml starts from, has the documented fields, and the noise-free rollout of
its controller on the true model reproduces the stored nominal trajectory and keeps the walker up
for all T steps while it walks forward; the planner's executed feedback law and the tracking law
reproduce their trajectory exactly (a short run); restabilizing a saved nominal keeps it; bad demo
arguments fail with one line.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg
from omegaconf import OmegaConf

from gpsexp import demo
from gpsexp.sampling import sample_controller, smooth_noise
from gpsexp.tasks import make_task
from gpsexp.tasks.base import DATA

CONF = Path(__file__).resolve().parents[1] / "conf" / "task"


@pytest.fixture(scope="module")
def walker():
    return make_task(OmegaConf.load(CONF / "walker.yaml"))


def _lti(seed=0, dX=4, dU=2):
    rng = np.random.default_rng(seed)
    A = np.eye(dX) + 0.1 * rng.standard_normal((dX, dX))  # open-loop unstable in general
    B = rng.standard_normal((dX, dU))
    M = rng.standard_normal((dX, dX))
    Q = M @ M.T + 0.1 * np.eye(dX)
    R = np.diag(rng.uniform(0.5, 2.0, dU))
    return A, B, Q, R


def test_tvlqr_gains_equal_the_discrete_riccati_solution_far_from_the_end():
    A, B, Q, R = _lti()
    T = 300
    K = demo.tvlqr_gains(np.repeat(A[None], T - 1, 0), np.repeat(B[None], T - 1, 0), Q, R)
    P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    K_inf = -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    np.testing.assert_allclose(K[0], K_inf, rtol=1e-8, atol=1e-10)
    assert np.abs(np.linalg.eigvals(A + B @ K[0])).max() < 1.0 < np.abs(np.linalg.eigvals(A)).max()
    # the horizon end: V_T = 0, so K_{T-1} = 0 and K_{T-2} = -(R + B^T Q B)^-1 B^T Q A
    np.testing.assert_array_equal(K[-1], 0.0)
    np.testing.assert_allclose(K[-2], -np.linalg.solve(R + B.T @ Q @ B, B.T @ Q @ A), rtol=1e-10)


def test_tvlqr_gains_time_varying_weights_and_bad_R():
    A, B, Q, R = _lti(1)
    T = 5
    Qs = np.stack([Q * (1 + t) for t in range(T)])
    K = demo.tvlqr_gains(np.repeat(A[None], T - 1, 0), np.repeat(B[None], T - 1, 0), Qs, R)
    # one step from the end by hand, with the weight of step T-1
    np.testing.assert_allclose(K[-2], -np.linalg.solve(R + B.T @ Qs[-1] @ B, B.T @ Qs[-1] @ A), rtol=1e-10)
    with pytest.raises(ValueError, match="positive definite"):
        demo.tvlqr_gains(np.repeat(A[None], T - 1, 0), np.repeat(B[None], T - 1, 0), Q, -R)


def test_tracking_weights_put_each_weight_on_its_coordinate():
    cfg = dict(q_pos=0.1, q_vel=0.01, q_height=2.0, q_pitch=10.0, q_x=0.0, r=1.0, height_index=0,
               pitch_index=2, x_index=1)
    Q, r = demo.tracking_weights(18, 9, cfg)
    np.testing.assert_array_equal(np.diag(Q), [2.0, 0.0, 10.0] + [0.1] * 6 + [0.01] * 9)
    assert r == 1.0 and np.count_nonzero(Q - np.diag(np.diag(Q))) == 0


def test_shipped_demo_has_the_documented_fields():
    with np.load(DATA / "walker_demo.npz", allow_pickle=False) as z:
        assert {"K", "k", "cov", "X", "U", "command", "commit", "info"} <= set(z.files)
        info = json.loads(str(z["info"]))
        assert str(z["command"]) == info["command"] and str(z["commit"]) == info["commit"]
        K, k, X, U = z["K"], z["k"], z["X"], z["U"]
    assert info["command"].startswith("gpsexp-demo") and info["commit"]
    assert info["settings"]["track"] == 1
    np.testing.assert_allclose(k, U - np.einsum("tux,tx->tu", K, X), atol=1e-9)  # u = U + K (x - X)
    rob = info["robustness"]["by_var"]
    assert {"1e-05", "0.0001", "0.001"} <= set(rob)
    assert all(0.0 <= r["fall_fraction"] <= 1.0 for r in rob.values())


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
    assert dcfg["track"] == 1 and info["nominal_max_abs_diff"] < 1e-9  # so is the tracking law
    assert ctrl.K.shape == (12, 6, 18) and np.all(ctrl.cov[:, 0, 0] == dcfg["var"])


def test_restabilizing_a_saved_nominal_keeps_it(tmp_path):
    cfg = OmegaConf.to_container(OmegaConf.load(CONF / "walker.yaml"))
    dcfg = demo.parse_args([], cfg["demo"])
    cfg["init"] = dcfg["init"]
    cfg["T"] = 10
    task = make_task(cfg)
    cond = task.conditions[0]
    dcfg.update(horizon=4, replan=2, iters=1, init_iters=1, track=0)
    ctrl0, X, U, _ = demo.make_demo(task, cond, dcfg)
    demo.save_demo(tmp_path / "d.npz", ctrl0, X, U, {"command": "gpsexp-demo test", "commit": "x"})
    ctrl, X1, U1, info = demo.make_demo(task, cond, {**dcfg, "track": 1, "nominal": str(tmp_path / "d.npz")})
    np.testing.assert_array_equal(X1, X)
    np.testing.assert_array_equal(U1, U)
    fx, fu = demo.linearize_along(task, cond, X, U, eps=dcfg["lin_eps"])
    Q, r = demo.tracking_weights(task.dX, task.nq, dcfg)
    np.testing.assert_allclose(ctrl.K, demo.tvlqr_gains(fx, fu, Q, r * np.eye(task.dU)), rtol=1e-12)
    batch = sample_controller(task, cond, ctrl, np.zeros((1, task.T, task.dU)))
    np.testing.assert_allclose(batch.X[0], X, atol=1e-9)
    with pytest.raises(ValueError, match="track=1"):
        demo.make_demo(task, cond, {**dcfg, "track": 0, "nominal": str(tmp_path / "d.npz")})


@pytest.mark.parametrize("args,match", [
    (["horizon"], "key=value"), (["bogus=1"], "unknown key 'bogus'"), (["horizon=x"], "horizon='x' is not allowed: use an integer"),
    (["replan=40", "horizon=35"], "below horizon"), (["plan.cost.0.wu=abc"], r"plan\.cost\.0\.wu='abc' is not allowed: use a number"),
    (["var=0"], r"var=0\.0 is not allowed: use a number > 0"), (["tune=-1"], "tune=-1 is not allowed: use an integer >= 0"),
    (["tune_n=0"], "tune_n=0 is not allowed: use an integer >= 1"), (["r=-1"], r"r=-1\.0 is not allowed: use a number > 0"),
    (["q_pitch=-2"], "q_pitch"), (["track=2"], "track=2 is not allowed: use one of 0, 1"),
])
def test_bad_arguments_one_line(args, match):
    with pytest.raises(ValueError, match=match) as exc:
        demo.parse_args(args)
    assert "\n" not in str(exc.value)


def test_main_reports_a_bad_task(capsys):
    assert demo.main(["task=nosuchtask"]) == 2
    assert capsys.readouterr().err.strip() == "gpsexp-demo: error: unknown task 'nosuchtask'"


def test_help_lists_every_key_with_its_default(capsys):
    from gpsexp.schema.commands import DemoConfig
    from gpsexp.schema.fields import keys_of

    assert demo.main(["--help"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("gpsexp-demo: ") and "examples:" in out and "gpsexp-demo task=walker" in out
    for key in keys_of(DemoConfig):
        assert f"\n  {key} " in out, key


def test_shipped_demo_survives_its_own_noise(walker):
    """At most 1 fall in 20 rollouts at the noise training samples with (the file's covariance),
    on noise (seed 2) that neither the weight search (seed 1) nor info.robustness (seed 0) saw;
    the hand-set weights the search replaced let several of the same 20 fall (the count can fail)."""
    cond = walker.conditions[0]
    ctrl = walker.init_controller(cond)
    with np.load(DATA / "walker_demo.npz", allow_pickle=False) as z:
        X, U = z["X"], z["U"]
    var = float(ctrl.cov[0, 0, 0])
    dcfg = demo.parse_args([], OmegaConf.to_container(OmegaConf.load(CONF / "walker.yaml"))["demo"])
    assert var == dcfg["var"] == 1e-3
    xi = smooth_noise(np.random.default_rng(2), 20, walker.T, walker.dU, 2.0)
    falls = int(walker.fallen(sample_controller(walker, cond, ctrl, xi).X).sum())
    assert falls <= 1
    hand = {**dcfg, "q_pos": 0.1, "q_vel": 0.01, "q_pitch": 10.0, "q_height": 0.0, "q_x": 0.0, "r": 1.0}
    Q, r = demo.tracking_weights(walker.dX, walker.nq, hand)
    K = demo.tvlqr_gains(*demo.linearize_along(walker, cond, X, U, eps=1e-2), Q, r * np.eye(walker.dU))
    hand_falls = int(walker.fallen(sample_controller(walker, cond, demo.tracking_controller(X, U, K, var), xi).X).sum())
    assert hand_falls >= falls + 2


def test_tune_tracking_keeps_the_best_setting(walker):
    """The search's first setting is the configured one; with more settings it never ends with more
    falls than that one, its score is the fall count of the chosen weights' own rollouts, and
    make_demo records it (a short horizon, noisy enough to fall)."""
    from gpsexp.sampling import smooth_noise as sn

    cfg = OmegaConf.to_container(OmegaConf.load(CONF / "walker.yaml"))
    cfg["T"] = 120
    task = make_task(cfg)
    cond = task.conditions[0]
    with np.load(DATA / "walker_demo.npz", allow_pickle=False) as z:
        X, U = z["X"][:120], z["U"][:120]
    dcfg = {**demo.parse_args([], cfg["demo"]), "var": 0.05}
    one, s1 = demo.tune_tracking(task, cond, X, U, dcfg, 1, seed=3, n=12)
    assert one == {k: dcfg[k] for k in demo.TUNED_KEYS} and s1["tried"] == 1
    best, s6 = demo.tune_tracking(task, cond, X, U, dcfg, 6, seed=3, n=12)
    assert s6["falls"] <= s1["falls"] and s6["tried"] == 6 and set(best) == set(demo.TUNED_KEYS)
    Q, r = demo.tracking_weights(task.dX, task.nq, {**dcfg, **best})
    K = demo.tvlqr_gains(*demo.linearize_along(task, cond, X, U, eps=best["lin_eps"]), Q, r * np.eye(task.dU))
    xi = sn(np.random.default_rng(3), 12, task.T, task.dU, 2.0)
    b = sample_controller(task, cond, demo.tracking_controller(X, U, K, dcfg["var"]), xi)
    assert int(task.fallen(b.X).sum()) == s6["falls"]
    assert float(b.metric.mean()) == pytest.approx(s6["metric"], rel=1e-12)
    with pytest.raises(ValueError, match="tune=... needs track=1"):
        demo.make_demo(task, cond, {**dcfg, "tune": 2, "track": 0, "nominal": None})
