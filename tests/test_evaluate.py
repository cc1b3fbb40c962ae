"""gpsexp-eval and the rollout animations, on tiny reach2d runs made in the test.

Truths: on the run's own training condition the evaluated noise-free metric is the run's logged
final policy metric (by run id and by model URI); on a moved target it is a direct rollout of the
checkpoint's policy computed here; a run that failed before its end is evaluated from its last
checkpoint and says so; algo=lqr runs are evaluated per controller on their own conditions only;
bad input is one line before any rollout; a GIF has the frames its stride asks for, frames that
change, and logs as an artifact in training and in the eval run.
"""
from __future__ import annotations

import numpy as np
import pytest
from mlflow.tracking import MlflowClient
from omegaconf import OmegaConf

from gpsexp import animation, checkpoint, cli, evaluate

SMOKE = ["task=reach2d", "samples=3", "seeds=1", "render_every=0"]


def _launch(tmp_path, *args):
    try:
        cli.main([*SMOKE, f"output_root={tmp_path}", *args])
    except SystemExit as exc:
        assert exc.code in (0, None, 1)
    c = MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}")
    exp = c.get_experiment_by_name("gpsexp")
    seeds = c.search_runs([exp.experiment_id], filter_string="tags.`gpsexp.role` = 'seed'",
                          order_by=["attributes.start_time DESC"])
    return c, seeds[0]


def _artifacts(c, run_id, path=None):
    out = []
    for a in c.list_artifacts(run_id, path):
        out += _artifacts(c, run_id, a.path) if a.is_dir else [a.path]
    return out


@pytest.fixture(scope="module")
def gps_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("gps")
    try:
        cli.main([*SMOKE, f"output_root={tmp}", "algo=gps", "+preset=gps_dual", "iterations=3", "video_every=3"])
    except SystemExit as exc:
        assert exc.code in (0, None)
    c = MlflowClient(f"sqlite:///{tmp / 'mlflow.db'}")
    exp = c.get_experiment_by_name("gpsexp")
    run = c.search_runs([exp.experiment_id], filter_string="tags.`gpsexp.role` = 'seed'")[0]
    return tmp, c, run


def _eval_run(c, source_id):
    exp = c.get_run(source_id).info.experiment_id
    runs = c.search_runs([exp], filter_string=f"tags.`gpsexp.evaluates` = '{source_id}'",
                         order_by=["attributes.start_time DESC"])
    return runs[0]


def test_by_run_id_and_model_uri_the_training_condition_is_the_logged_policy(gps_run, capsys):
    tmp, c, run = gps_run
    logged = c.get_metric_history(run.info.run_id, "policy_target_distance")
    final = max(logged, key=lambda m: m.step).value
    assert evaluate.main([f"run={run.info.run_id}", "rollouts=3", f"output_root={tmp}"]) == 0
    out, err = capsys.readouterr()
    assert "iteration 3 of 3;" in out and "(the run is" not in out
    ev = _eval_run(c, run.info.run_id)
    assert ev.data.metrics["eval_target_distance/train0"] == pytest.approx(final, rel=1e-12)
    assert {"eval_target_distance_mean/train0", "eval_target_distance_std/train0",
            "eval_target_distance_success/train0"} <= set(ev.data.metrics)
    assert ev.data.tags["gpsexp.role"] == "eval" and ev.data.tags["gpsexp.evaluated_iteration"] == "3"
    assert "train0" in out and "noise-free" in out  # the console table
    # progress: the count announced first, then a line per condition (and per animation) as it goes
    lines = out.splitlines()
    (plan,) = [i for i, ln in enumerate(lines) if "x (1 noise-free + 3 noisy) = " in ln]
    n_cond = int(lines[plan].split("gpsexp-eval: ")[1].split(" condition")[0])
    assert f"= {n_cond * 4} rollouts" in lines[plan]
    done = [i for i, ln in enumerate(lines) if ln.strip().startswith("rollouts ") and ln.rstrip().endswith(" s")]
    assert len(done) == n_cond and min(done) > plan and lines[done[-1]].strip().startswith(f"rollouts {n_cond}/{n_cond}")
    anim = [ln for ln in lines if ln.strip().startswith("animation ")]
    assert len(anim) == n_cond or "animations skipped" in err
    assert evaluate.main([f"run=runs:/{run.info.run_id}/policy", f"output_root={tmp}"]) == 0
    ev2 = _eval_run(c, run.info.run_id)
    assert ev2.info.run_id != ev.info.run_id
    assert ev2.data.metrics["eval_target_distance/train0"] == pytest.approx(final, rel=1e-9)


def test_a_moved_target_is_a_direct_rollout_of_the_checkpointed_policy(gps_run, capsys):
    from gpsexp.sampling import sample_policy
    from gpsexp.tasks import make_task

    tmp, c, run = gps_run
    rid = run.info.run_id
    assert evaluate.main([f"run={rid}", "target=[0.05,0.2,0]", "video=false", f"output_root={tmp}"]) == 0
    ev = _eval_run(c, rid)
    got = ev.data.metrics["eval_target_distance/test0"]
    cfg = OmegaConf.to_container(OmegaConf.load(c.download_artifacts(rid, "config.yaml", str(tmp))))
    task_cfg = {**cfg["task"], "test_conditions": [{**cfg["task"]["conditions"][0], "site_pos": {"target": [0.05, 0.2, 0.0]}}]}
    task = make_task(task_cfg)
    ckpt = checkpoint.loads(open(c.download_artifacts(rid, "checkpoints/iter_0003.ckpt", str(tmp)), "rb").read())
    npol = evaluate.load_policy(ckpt)
    direct = sample_policy(task, task.test_conditions[0], npol, np.zeros((1, task.T, task.dU))).metric[0]
    assert got == pytest.approx(float(direct), rel=1e-12)
    assert got != pytest.approx(ev.data.metrics["eval_target_distance/train0"], rel=1e-3)


def test_target_moves_what_the_training_conditions_move():
    holes = {"conditions": [{"qpos": [1, 2], "body_pos": {"hole": [0.6, 0, 0]}}, {"qpos": [1, 2], "body_pos": {"hole": [0.7, 0, 0]}}],
             "target_site": "target"}
    out = evaluate.target_conditions(holes, [[0.65, 0, 0], [0.9, 0, 0]])
    assert out == [{"qpos": [1, 2], "body_pos": {"hole": [0.65, 0.0, 0.0]}}, {"qpos": [1, 2], "body_pos": {"hole": [0.9, 0.0, 0.0]}}]
    site = {"conditions": [{"qpos": [0.3, 0.4]}], "target_site": "target"}
    assert evaluate.target_conditions(site, [0.1, 0.2, 0]) == [{"qpos": [0.3, 0.4], "site_pos": {"target": [0.1, 0.2, 0.0]}}]
    with pytest.raises(evaluate.EvalError, match="give one position"):
        evaluate.target_conditions(site, [[1, 2]])


def test_a_run_that_stopped_early_is_evaluated_from_its_last_checkpoint(tmp_path, monkeypatch, capsys):
    from gpsexp.algos.gps import GPS

    real, calls = GPS.iterate, []

    def failing(self):
        calls.append(1)
        if len(calls) == 3:
            raise RuntimeError("stopped on purpose")
        return real(self)

    monkeypatch.setattr(GPS, "iterate", failing)
    c, run = _launch(tmp_path, "algo=gps", "+preset=gps_dual", "iterations=4")
    monkeypatch.setattr(GPS, "iterate", real)
    assert run.info.status == "FAILED"
    logged = {m.step: m.value for m in c.get_metric_history(run.info.run_id, "policy_target_distance")}
    assert sorted(logged) == [1, 2]
    capsys.readouterr()
    assert evaluate.main([f"run={run.info.run_id}", "video=false", f"output_root={tmp_path}"]) == 0
    out = capsys.readouterr().out
    assert "iteration 2 of 4 (the run is FAILED: its last checkpoint)" in out
    ev = _eval_run(c, run.info.run_id)
    assert ev.data.metrics["eval_target_distance/train0"] == pytest.approx(logged[2], rel=1e-12)


def test_lqr_runs_are_evaluated_on_their_own_conditions_only(tmp_path, capsys):
    """(The logged eval_<metric> of iteration k is the controller that sampled in k; the checkpoint
    holds the one it produced, so the truth is that controller's noise-free rollout.)"""
    from gpsexp.lingauss import LinearGaussianController
    from gpsexp.sampling import sample_controller
    from gpsexp.tasks import make_task

    c, run = _launch(tmp_path, "algo=lqr", "iterations=2")
    rid = run.info.run_id
    assert evaluate.main([f"run={rid}", "video=false", f"output_root={tmp_path}"]) == 0
    ev = _eval_run(c, rid)
    cfg = OmegaConf.to_container(OmegaConf.load(c.download_artifacts(rid, "config.yaml", str(tmp_path))))
    task = make_task(cfg["task"])
    ckpt = checkpoint.loads(open(c.download_artifacts(rid, "checkpoints/iter_0002.ckpt", str(tmp_path)), "rb").read())
    ctrl = LinearGaussianController.from_state_dict(ckpt["ctrl"][0])
    direct = sample_controller(task, task.conditions[0], ctrl, np.zeros((1, task.T, task.dU))).metric[0]
    assert ev.data.metrics["eval_target_distance/train0"] == pytest.approx(float(direct), rel=1e-12)
    capsys.readouterr()
    assert evaluate.main([f"run={run.info.run_id}", "target=[0.1,0.1,0]", f"output_root={tmp_path}"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "one controller per training condition, no policy" in err


@pytest.mark.parametrize("args,match", [
    (["run=nope"], "not a run id"),
    (["run=0123456789abcdef0123456789abcdef"], "no such run"),
    (["run=models:/nosuch/1"], "no such registered model version"),
    (["rollouts=-1"], r"rollouts=-1 is not allowed"),
    (["task.bogus=1"], r"unknown override key 'task.bogus'"),
    (["task.conditions=[{qpos: [1]}]"], r"task config: "),
    (["target=[1,2]"], r"target=\[1, 2\] is not allowed: use one position \[x,y,z\] or a list of them"),
    (["target=abc"], r"target='abc' is not allowed: use one position"),
    (["target=[[0.65,0,0],[0.9,0]]"], r"target=\[\[0.65, 0, 0\], \[0.9, 0\]\] is not allowed"),
    (["bogus=1"], "unknown key 'bogus'"),
    (["video=maybe"], "video='maybe' is not allowed: use true or false"),
])
def test_bad_input_is_one_line_before_any_rollout(gps_run, args, match, capsys, monkeypatch):
    tmp, c, run = gps_run
    if not any(a.startswith("run=") for a in args):
        args = [f"run={run.info.run_id}", *args]
    monkeypatch.setattr(evaluate, "evaluate", lambda *a, **k: pytest.fail("rolled out before the check"))
    assert evaluate.main([*args, f"output_root={tmp}"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("gpsexp-eval: error: "), err
    import re

    assert re.search(match, err), err


def test_a_run_without_a_policy_or_checkpoint(gps_run, capsys):
    tmp, c, run = gps_run
    parent = run.data.tags["mlflow.parentRunId"]
    assert evaluate.main([f"run={parent}", f"output_root={tmp}"]) == 2
    assert "no checkpoints/iter_*.ckpt" in capsys.readouterr().err


# -- animations --------------------------------------------------------------------------------
def test_frame_steps_and_default_stride():
    assert animation.frame_steps(10, 4) == [0, 4, 8, 9]
    assert animation.frame_steps(9, 4) == [0, 4, 8]
    assert animation.default_stride(800) == 8 and animation.default_stride(50) == 1
    with pytest.raises(ValueError):
        animation.frame_steps(10, 0)


def test_gif_of_a_moving_rollout(gps_run):
    """Frames for the stride and horizon, changing over time, small; logged in training
    (video_every) for the policy and by gpsexp-eval per condition."""
    from gpsexp.config import compose
    from gpsexp.sampling import sample_controller
    from gpsexp.tasks import make_task

    task = make_task(OmegaConf.to_container(compose(["task=reach2d"]), resolve=True)["task"])
    cond = task.conditions[0]
    X = sample_controller(task, cond, task.init_controller(cond), np.zeros((1, task.T, task.dU))).X[0]
    X[:, 0] = np.linspace(0.0, 2.0, task.T)  # a joint that turns: every frame differs
    gif = animation.rollout_gif(task, cond, X, 10)
    if gif is None:
        pytest.skip("offscreen rendering unavailable here")
    frames = animation.gif_frames(gif)
    assert len(frames) == len(animation.frame_steps(task.T, 10))
    assert frames[0].shape[1] == 320 and len(gif) < 2_000_000
    assert all(np.abs(a.astype(int) - b.astype(int)).sum() > 0 for a, b in zip(frames, frames[1:]))
    tmp, c, run = gps_run
    arts = _artifacts(c, run.info.run_id)
    assert "animations/policy_train0/iter_0003.gif" in arts
    assert evaluate.main([f"run={run.info.run_id}", f"output_root={tmp}"]) == 0
    assert "animations/train0.gif" in _artifacts(c, _eval_run(c, run.info.run_id).info.run_id)


def test_no_renderer_means_a_warning_not_a_crash(monkeypatch):
    class NoRender:
        dt, T, point_sites = 0.05, 5, None

        def render(self, x, cond, path=None):
            return None

    assert animation.rollout_gif(NoRender(), None, np.zeros((5, 2)), 2) is None


def test_falls_are_counted_on_a_task_with_a_fall_rule():
    """evaluate() on the walker with its demonstration controller: the falls of the noisy rollouts
    are the task's own fall count of the same rollouts (none for a task without a fall rule)."""
    from gpsexp.config import compose
    from gpsexp.sampling import sample_controller, smooth_noise
    from gpsexp.tasks import make_task

    task = make_task(OmegaConf.to_container(compose(["task=walker"]), resolve=True)["task"])
    ctrl = task.init_controller(task.conditions[0])
    ctrl = type(ctrl)(ctrl.K, ctrl.k, ctrl.cov * 30.0)  # noisy enough that some fall
    res = evaluate.evaluate(task, None, [ctrl], rollouts=6, seed=4, sigma=2.0)["train0"]
    rng = np.random.default_rng(4)
    xi = np.concatenate([np.zeros((1, task.T, task.dU)), smooth_noise(rng, 6, task.T, task.dU, 2.0)])
    b = sample_controller(task, task.conditions[0], ctrl, xi)
    assert res["falls"] == int(task.fallen(b.X[1:]).sum()) and 0 < res["falls"] < 6
    np.testing.assert_allclose(res["noisy"], b.metric[1:])
    reach = make_task(OmegaConf.to_container(compose(["task=reach2d"]), resolve=True)["task"])
    c0 = reach.init_controller(reach.conditions[0])
    assert evaluate.evaluate(reach, None, [c0], rollouts=2, seed=0, sigma=2.0)["train0"]["falls"] is None
