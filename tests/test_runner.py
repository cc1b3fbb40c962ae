"""gpsexp.runner in-process: bit-exact resume, safe resume, aggregates over finished seeds by step,
errors recorded once, progress/summary formatting, the multirun summary callback."""
from __future__ import annotations

import json
import logging
import math
import os
import shutil

import numpy as np
import pytest
from mlflow.tracking import MlflowClient
from omegaconf import OmegaConf

from gpsexp import checkpoint, runner, tracking
from gpsexp.algos.lqr import LQR
from gpsexp.config import compose

SMOKE = ["task=reach2d", "samples=3", "render_every=0"]


def _cfg(root, *extra):
    # the URI explicitly: mlflow.set_tracking_uri (tracking.init_store) exports MLFLOW_TRACKING_URI,
    # which would send a second run() in this process to the first one's store
    return compose([*SMOKE, f"output_root={root}", f"tracking_uri=sqlite:///{root / 'mlflow.db'}", *extra])


@pytest.fixture(autouse=True)
def _no_exported_uri():
    """tracking.init_store -> mlflow.set_tracking_uri exports MLFLOW_TRACKING_URI: do not let it
    leak into later tests (which would then use this test's store)."""
    yield
    os.environ.pop("MLFLOW_TRACKING_URI", None)


def _store(root):
    c = MlflowClient(f"sqlite:///{root / 'mlflow.db'}")
    exp = c.get_experiment_by_name("gpsexp")
    runs = c.search_runs([exp.experiment_id])
    parents = [r for r in runs if r.data.tags.get("gpsexp.role") == "parent"]
    children = sorted((r for r in runs if r.data.tags.get("gpsexp.role") == "seed"),
                      key=lambda r: int(r.data.tags["seed"]))
    return c, parents, children


def _histories(c, run_id) -> dict:
    """{key: [(step, value bits)]} of every metric but timings."""
    out = {}
    for key in c.get_run(run_id).data.metrics:
        if key.startswith("time"):
            continue
        out[key] = sorted((m.step, np.float64(m.value).tobytes()) for m in c.get_metric_history(run_id, key))
    return out


def _checkpoint(c, run_id, it, root):
    """The run's checkpoints/iter_<it>.ckpt, read as data."""
    path = c.download_artifacts(run_id, f"checkpoints/iter_{it:04d}.ckpt", str(root / "dl"))
    return checkpoint.loads(open(path, "rb").read())


def _crash_at(monkeypatch, iteration, flag=lambda algo: True):
    """LQR.iterate raises once at the given 1-based iteration (for algorithms ``flag`` selects)."""
    real = LQR.iterate
    state = {"done": False}

    def iterate(self):
        if not state["done"] and self.iteration + 1 == iteration and flag(self):
            state["done"] = True
            raise RuntimeError("simulated crash")
        return real(self)

    monkeypatch.setattr(LQR, "iterate", iterate)


# -- pure helpers ----------------------------------------------------------------------------
def test_seed_workers():
    """Default min(seeds, CPUs); an explicit n_jobs is used (also above the CPU count), never more
    than the seeds left; one inside a parallel multirun's job."""
    assert runner.launch.seed_workers(3, None, 2) == 2
    assert runner.launch.seed_workers(1, None, 2) == 1
    assert runner.launch.seed_workers(3, 3, 2) == 3
    assert runner.launch.seed_workers(2, 8, 2) == 2
    assert runner.launch.seed_workers(5, 1, 8) == 1
    assert runner.launch.seed_workers(0, None, 2) == 1
    assert runner.launch.seed_workers(3, 3, 2, parallel_multirun=True) == 1


def test_aggregate_aligns_by_step_not_position():
    curves = {0: {1: {"a": 1.0, "b": 2.0}, 2: {"a": 3.0}, 3: {"a": 5.0}},
              1: {4: {"a": 1.0}, 3: {"a": 9.0}, 2: {"a": 7.0}}}  # seed 1 lacks step 1, has step 4
    agg = runner.aggregate(curves)
    assert [r["iteration"] for r in agg] == [2, 3]
    assert agg[0] == {"iteration": 2, "a_mean": 5.0, "a_std": 2.0}
    assert agg[1] == {"iteration": 3, "a_mean": 7.0, "a_std": 2.0}
    assert runner.aggregate({}) == []


def test_aggregate_std_of_huge_values_does_not_overflow():
    """A diverged diagnostic (1.75e156 on one seed, as diag/J_act in a 100-iteration MDGPS run)
    squared overflows: its std over seeds must be the true one (statistics.pstdev is exact)."""
    import statistics
    import warnings

    vals = [2.5, -1.0, 1.75e156]
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no "overflow encountered in square"
        (row,) = runner.aggregate({s: {1: {"J": v}} for s, v in enumerate(vals)})
    assert row["J_mean"] == pytest.approx(statistics.fmean(vals), rel=1e-12)
    assert row["J_std"] == pytest.approx(statistics.pstdev(vals), rel=1e-12)
    assert math.isfinite(row["J_std"])
    for plain in ([1.0, 3.0], [0.0, 0.0], [-2.0, 2.0, 5.0], [3.0, 7.0]):  # ordinary values: numpy's, exactly
        assert runner.summary.mean_std(np.array(plain)) == (float(np.mean(plain)), float(np.std(plain)))
    m, sd = runner.summary.mean_std(np.array([1.0, math.inf]))
    assert m == math.inf and math.isnan(sd)


def test_progress_line_prints_what_exists():
    row = {"samples": 15, "target_distance": 0.41129, "eval_target_distance": 0.44, "diag/eta": 0.0543,
           "time/iteration_s": 0.24}
    line = runner.progress_line("seed 0", 3, 20, row, "target_distance")
    assert line == "[seed 0] iter   3/20  samples    15  target_distance 0.4113  eval 0.4400  eta 0.0543  0.2s"
    del row["diag/eta"], row["eval_target_distance"]
    line = runner.progress_line("prior=none seed 1", 1, 2, row, "target_distance")
    assert line == "[prior=none seed 1] iter   1/2  samples    15  target_distance 0.4113  0.2s"


def test_resume_command_keeps_overrides_and_replaces_resume():
    cmd = runner.resume_command(["task=peg2d", "tags.note=a b", "resume=abc", "+preset=gmm5"])
    assert cmd.endswith("task=peg2d 'tags.note=a b' +preset=gmm5 resume=true")
    assert "resume=abc" not in cmd
    cmd = runner.resume_command(["iterations=3"], "/x/sweeps", "figure1")
    assert "--config-dir /x/sweeps --config-name figure1 iterations=3 resume=true" in cmd
    assert runner.resume_command([], None, "config").split()[-1] == "resume=true"


def test_summary_table_rows():
    res = {"label": "prior=gmm", "task": "reach2d", "algo": "lqr", "prior": "gmm", "samples": 3, "seeds": 2,
           "finished": 1, "metric": "target_distance", "final_mean": 0.25, "final_std": 0.0,
           "parent_run_id": "abc123", "status": "FAILED"}
    nan = {**res, "label": "prior=none", "prior": "none", "finished": 0, "final_mean": float("nan")}
    table = runner.summary.summary_table([res, nan, None], ["prior=gmm", "prior=none", "prior=window"]).splitlines()
    assert len(table) == 4
    assert "1/2" in table[1] and "target_distance 0.2500 +- 0.0000" in table[1] and "abc123" in table[1]
    assert "0/2" in table[2] and "+-" not in table[2]
    assert table[3].startswith("prior=window") and "no result" in table[3]


def test_multirun_summary_callback(tmp_path, capsys):
    cb = runner.MultirunSummary()
    sweep = tmp_path / "sweep"
    cfg = OmegaConf.create({"hydra": {"sweep": {"dir": str(sweep)},
                                      "overrides": {"task": ["prior=gmm,none", "samples=3", "task=reach2d"]},
                                      "sweeper": {"params": {"+preset": "gmm5,none20"}}}})
    cb.on_multirun_start(cfg)
    assert json.loads((sweep / runner.common.SWEEP_FILE).read_text()) == {"swept": ["preset", "prior"]}
    for num, prior in ((0, "gmm"), (1, "none")):
        (sweep / str(num) / ".hydra").mkdir(parents=True)
        OmegaConf.save(OmegaConf.create([f"prior={prior}", "samples=3"]), sweep / str(num) / ".hydra" / "overrides.yaml")
    (sweep / "0" / runner.RESULT_FILE).write_text(json.dumps(
        {"label": "prior=gmm", "task": "reach2d", "algo": "lqr", "prior": "gmm", "samples": 3, "seeds": 1,
         "finished": 1, "metric": "target_distance", "final_mean": 0.5, "final_std": 0.0,
         "parent_run_id": "p0", "status": "FINISHED"}))
    with pytest.raises(SystemExit) as exc:  # a job left no result: the multirun failed
        cb.on_multirun_end(cfg)
    assert exc.value.code == 1
    out = capsys.readouterr().out
    assert "multirun summary (2 jobs" in out
    assert "prior=gmm" in out and "p0" in out and "prior=none samples=3" in out and "no result" in out
    assert (sweep / "summary.txt").read_text().count("\n") == 3


# -- resume ----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted 4-iteration run (seed 0): the truth every resumed run must reproduce."""
    root = tmp_path_factory.mktemp("reference")
    try:
        res = runner.run(_cfg(root, "seeds=1", "iterations=4"))
    finally:
        os.environ.pop("MLFLOW_TRACKING_URI", None)
    assert res[0].status == "FINISHED"
    c, _, children = _store(root)
    rid = children[0].info.run_id
    ckpt = _checkpoint(c, rid, 4, root)
    return _histories(c, rid), ckpt


@pytest.mark.parametrize("where", ["in_iteration", "writing_state_slot"])
def test_resume_is_bit_exact(tmp_path, monkeypatch, reference, where):
    """Stopped in iteration 3 (the algorithm, or halfway through writing the state slot, which
    leaves a truncated file), then resumed: every metric of every step, and the final
    controllers, equal the uninterrupted run bit for bit."""
    hist_ref, ckpt_ref = reference
    if where == "in_iteration":
        _crash_at(monkeypatch, 3)
    else:
        real = tracking.RunLog.bytes
        state = {"done": False}

        def torn(self, data, artifact_file):
            if artifact_file == runner.STATE_SLOTS[0] and not state["done"] and \
                    checkpoint.loads(data)["iteration"] == 3:
                state["done"] = True
                real(self, data[: len(data) // 2], artifact_file)
                raise RuntimeError("killed while writing")
            return real(self, data, artifact_file)

        monkeypatch.setattr(tracking.RunLog, "bytes", torn)
    assert runner.run(_cfg(tmp_path, "seeds=1", "iterations=4"))[0].status == "FAILED"
    monkeypatch.undo()
    c, _, children = _store(tmp_path)
    assert sorted(m.step for m in c.get_metric_history(children[0].info.run_id, "samples")) == [1, 2]
    res = runner.run(_cfg(tmp_path, "seeds=1", "iterations=4", "resume=true"))
    assert res[0].status == "FINISHED"
    c, parents, children2 = _store(tmp_path)
    assert [r.info.run_id for r in children2] == [r.info.run_id for r in children]
    hist = _histories(c, children2[0].info.run_id)
    assert set(hist) == set(hist_ref)
    for key in hist_ref:
        assert hist[key] == hist_ref[key], key
    ckpt = _checkpoint(c, children2[0].info.run_id, 4, tmp_path)
    assert ckpt["iteration"] == 4
    for a, b in zip(ckpt["ctrl"], ckpt_ref["ctrl"]):
        for name in ("K", "k", "cov", "chol"):
            assert a[name].tobytes() == b[name].tobytes()
    assert parents[0].info.status == "FINISHED"


@pytest.mark.parametrize("damage", ["missing", "corrupt", "server_down"])
def test_resume_without_usable_checkpoint_stops_the_seed(tmp_path, monkeypatch, caplog, damage):
    """A seed run with logged steps whose checkpoints are missing, corrupt or cannot be
    downloaded stops with one line naming the run: never a fresh start at iteration 1."""
    caplog.set_level(logging.INFO, logger="gpsexp")
    _crash_at(monkeypatch, 3)
    runner.run(_cfg(tmp_path, "seeds=1", "iterations=4"))
    monkeypatch.undo()
    c, _, children = _store(tmp_path)
    rid = children[0].info.run_id
    if damage == "missing":
        art = c.get_run(rid).info.artifact_uri.removeprefix("file://")
        shutil.rmtree(f"{art}/checkpoints")
    elif damage == "corrupt":
        for slot in runner.STATE_SLOTS:
            tracking.RunLog(f"sqlite:///{tmp_path / 'mlflow.db'}", rid).bytes(b"PK\x03\x04garbage", slot)
    else:
        def down(self, artifact_file):
            raise tracking.TrackingError("tracking URI http://x is unreachable")

        monkeypatch.setattr(tracking.RunLog, "download", down)
    caplog.clear()
    res = runner.run(_cfg(tmp_path, "seeds=1", "iterations=4", "resume=true"))
    monkeypatch.undo()
    assert res[0].status == "FAILED" and res[0].run_id == rid
    msg = res[0].error
    assert "\n" not in msg and rid in msg and "cannot resume" in msg
    want = {"missing": "missing", "corrupt": "corrupt or truncated", "server_down": "cannot download"}[damage]
    assert want in msg, msg
    c, _, children = _store(tmp_path)
    hist = c.get_metric_history(rid, "samples")
    assert sorted((m.step, m.value) for m in hist) == [(1, 3.0), (2, 6.0)]  # nothing re-logged from 1
    assert children[0].info.status == "FAILED" and children[0].data.tags["gpsexp.error"] == msg
    assert "ResumeError" in open(c.download_artifacts(rid, "error.txt", str(tmp_path / "dl"))).read()
    errors = [r.getMessage() for r in caplog.records if r.levelno >= logging.ERROR]
    assert len(errors) == 1 and msg in errors[0]


def test_resume_before_any_checkpoint_starts_at_one(tmp_path, monkeypatch):
    """Killed before its first checkpoint and first metrics: nothing to lose, iteration 1."""
    _crash_at(monkeypatch, 1)
    runner.run(_cfg(tmp_path, "seeds=1", "iterations=2"))
    monkeypatch.undo()
    res = runner.run(_cfg(tmp_path, "seeds=1", "iterations=2", "resume=true"))
    assert res[0].status == "FINISHED"
    c, _, children = _store(tmp_path)
    assert sorted(m.step for m in c.get_metric_history(children[0].info.run_id, "samples")) == [1, 2]


# -- aggregates and errors -------------------------------------------------------------------
def test_failed_seed_is_left_out_of_the_aggregate_and_reported_once(tmp_path, monkeypatch, caplog):
    caplog.set_level(logging.INFO, logger="gpsexp")
    seed1 = np.random.default_rng(1).bit_generator.state
    real_init = LQR.__init__

    def init(self, task, cfg=None, prior=None, samples=None, rng=None, **options):
        self._is_seed1 = rng.bit_generator.state == seed1
        real_init(self, task, cfg, prior, samples, rng, **options)

    monkeypatch.setattr(LQR, "__init__", init)
    _crash_at(monkeypatch, 2, flag=lambda algo: algo._is_seed1)
    res = runner.run(_cfg(tmp_path, "seeds=2", "iterations=3", "n_jobs=1"))
    assert [r.status for r in res] == ["FINISHED", "FAILED"]
    c, parents, children = _store(tmp_path)
    parent = parents[0]
    assert parent.info.status == "FAILED"
    assert parent.data.tags["gpsexp.seeds_aggregated"] == "0" and parent.data.tags["gpsexp.seeds_missing"] == "1"
    mean = sorted((m.step, m.value) for m in c.get_metric_history(parent.info.run_id, "target_distance_mean"))
    seed0 = sorted((m.step, m.value) for m in c.get_metric_history(children[0].info.run_id, "target_distance"))
    assert mean == seed0 and len(mean) == 3  # the finished seed alone, not averaged with seed 1's step 1
    assert all(m.value == 0.0 for m in c.get_metric_history(parent.info.run_id, "target_distance_std"))
    failed = children[1]
    assert failed.info.status == "FAILED"
    assert failed.data.tags["gpsexp.error"] == res[1].error and "simulated crash" in res[1].error
    assert failed.info.run_id in res[1].error and "iteration 2" in res[1].error
    assert "Traceback" in open(c.download_artifacts(failed.info.run_id, "error.txt", str(tmp_path / "dl"))).read()
    text = "\n".join(r.getMessage() for r in caplog.records)
    assert text.count("simulated crash") == 1  # printed when it happened, not again in the summary


def test_warm_up_runs_once_before_the_first_iteration(tmp_path, monkeypatch):
    """gpsexp.warmup.warm_up (when present) runs in the launcher before any seed iterates, so
    kernel compilation never lands in an iteration's timing."""
    calls = []
    monkeypatch.setattr(runner.seed, "warm_up", lambda: calls.append("warm_up"))
    real = LQR.iterate
    monkeypatch.setattr(LQR, "iterate", lambda self: calls.append("iterate") or real(self))
    assert runner.run(_cfg(tmp_path, "seeds=2", "iterations=1", "n_jobs=1"))[0].status == "FINISHED"
    assert calls == ["warm_up", "iterate", "iterate"]
    monkeypatch.setattr(runner.seed, "warm_up", lambda: (_ for _ in ()).throw(RuntimeError("no compiler")))
    assert runner.run(_cfg(tmp_path, "seeds=1", "iterations=1", "seed=5"))[0].status == "FINISHED"


def test_config_hash_ignores_run_control_and_neutral_new_keys(tmp_path):
    """resume=true finds a launch by the config hash: run-control keys do not count, and a key
    added later (prior.stride) does not count at the value that reproduces the old behaviour, so
    a run launched before the key existed is still found; any other value is a new experiment."""
    base = OmegaConf.to_container(_cfg(tmp_path, "prior=gmm"), resolve=True)
    assert base["prior"]["stride"] == 1
    h = runner.config_hash(base)
    before = json.loads(json.dumps(base))
    del before["prior"]["stride"]  # the config as resolved before prior.stride existed
    assert runner.config_hash(before) == h
    control = json.loads(json.dumps(base))
    control.update(iterations=99, resume=True, n_jobs=3, max_samples=7)
    assert runner.config_hash(control) == h
    for key, value in (("stride", 4), ("max_clusters", 7)):
        changed = json.loads(json.dumps(base))
        changed["prior"][key] = value
        assert runner.config_hash(changed) != h, key


def test_config_hash_of_a_task_prior_default_is_that_of_the_prior_key(tmp_path):
    """peg3d's task.prior_defaults.gmm.stride (4) acts only through prior.stride: with
    prior.stride=1 the launch is the one made before the task default existed (same hash); the
    default itself is a different experiment. The GPS key augment_stride is neutral at 1 (its
    value before the key existed); its default, 4, is a different experiment."""
    resolved = OmegaConf.to_container(compose(["task=peg3d", "prior=gmm"]), resolve=True)
    assert resolved["prior"]["stride"] == 4 and resolved["task"]["prior_defaults"] == {"gmm": {"stride": 4}}
    one = OmegaConf.to_container(compose(["task=peg3d", "prior=gmm", "prior.stride=1"]), resolve=True)
    before = json.loads(json.dumps(one))
    del before["task"]["prior_defaults"], before["prior"]["stride"]  # as resolved before either existed
    assert runner.config_hash(one) == runner.config_hash(before) != runner.config_hash(resolved)
    gps = OmegaConf.to_container(compose(["task=reach2d", "algo=gps", "prior=gmm", "+preset=gps_dual"]), resolve=True)
    assert gps["algo"]["augment_stride"] == 4
    old = json.loads(json.dumps(gps))
    del old["algo"]["augment_stride"]
    assert runner.config_hash(gps) != runner.config_hash(old)
    gps["algo"]["augment_stride"] = 1
    assert runner.config_hash(gps) == runner.config_hash(old)


def test_the_octopus_em_tolerance_is_a_task_prior_default():
    """The octopus's task.prior_defaults.gmm.tol (1e-3) is its prior.tol; elsewhere 1e-4; an
    override of prior.tol wins; and the GMM prior built from it stops EM at that tolerance."""
    from gpsexp.algos.local import build_prior

    tol = {t: OmegaConf.to_container(compose([f"task={t}", "prior=gmm"]), resolve=True)["prior"]["tol"]
           for t in ("octopus", "swimmer", "peg3d")}
    assert tol == {"octopus": 1e-3, "swimmer": 1e-4, "peg3d": 1e-4}
    over = OmegaConf.to_container(compose(["task=octopus", "prior=gmm", "prior.tol=1e-4"]), resolve=True)
    assert over["prior"]["tol"] == 1e-4
    prior = build_prior(OmegaConf.to_container(compose(["task=octopus", "prior=gmm"]), resolve=True)["prior"],
                        np.random.default_rng(0))
    assert prior.gmm.tol == 1e-3


def test_a_tasks_samples_default_acts_through_samples_only():
    """The walker's task.samples_defaults.none (40, the paper's count without a prior) gives the
    presets gps_none and mdgps_none 40 samples there and 20 elsewhere; the key itself is left out
    of the hash, so gps_none on peg2d_holes is the launch gps_none20 made, and the walker's
    gps_none20 launches keep the hash they had before the key existed."""
    def resolved(*ov):
        return OmegaConf.to_container(compose(list(ov)), resolve=True)

    walker = resolved("task=walker", "+preset=gps_none")
    assert walker["samples"] == 40 and walker["task"]["samples_defaults"] == {"none": 40}
    assert resolved("task=walker", "+preset=mdgps_none")["samples"] == 40
    assert resolved("task=walker", "+preset=gps_none", "samples=40") == walker
    assert resolved("task=walker", "+preset=gps_none20")["samples"] == 20
    holes = resolved("task=peg2d_holes", "+preset=gps_none")
    assert holes["samples"] == 20 and runner.config_hash(holes) == runner.config_hash(resolved("task=peg2d_holes", "+preset=gps_none20"))
    w20 = resolved("task=walker", "+preset=gps_none20")
    before = json.loads(json.dumps(w20))
    del before["task"]["samples_defaults"]  # as resolved before the key existed
    assert runner.config_hash(w20) == runner.config_hash(before) != runner.config_hash(walker)
    from gpsexp.tasks import make_task

    assert make_task(walker["task"]).T == 500  # the task accepts the key


def test_resume_finds_a_launch_tagged_with_the_hash_that_kept_the_neutral_key(tmp_path):
    """Launches made between prior.stride's introduction and its neutral hashing carry the hash
    with prior.stride = 1 kept; resume=true finds them too (the newest of either)."""
    resolved = OmegaConf.to_container(_cfg(tmp_path, "prior=gmm"), resolve=True)
    new, legacy = runner.resume.config_hashes(resolved)
    assert new == runner.config_hash(resolved) and legacy == runner.config_hash(resolved, neutral=False)
    client = MlflowClient(f"sqlite:///{tmp_path / 'store.db'}")
    exp = client.create_experiment("e")
    old = client.create_run(exp, tags={"gpsexp.config_hash": legacy, "gpsexp.role": "parent"})
    client.create_run(exp, tags={"gpsexp.config_hash": "something-else", "gpsexp.role": "parent"})
    assert runner.resume.find_resumable(client, exp, True, runner.resume.config_hashes(resolved)).info.run_id == old.info.run_id
    newer = client.create_run(exp, tags={"gpsexp.config_hash": new, "gpsexp.role": "parent"})
    assert runner.resume.find_resumable(client, exp, True, runner.resume.config_hashes(resolved)).info.run_id == newer.info.run_id
    assert runner.resume.config_hashes({**resolved, "prior": {**resolved["prior"], "stride": 4}})[1:] == ()


def test_renders_show_the_controllers_and_the_policy_on_each_training_condition():
    """A GPS iteration's log holds the controllers' rollouts (eval) and the policy's on the training
    conditions (policy_eval): the runner renders both, the policy's under renders/policy_<label>/,
    each from its own final state."""
    from types import SimpleNamespace

    from gpsexp.algos.base import IterationLog
    from gpsexp.runner.seed import render_iteration

    from gpsexp.tasks import Task

    conds = [SimpleNamespace(label="train0"), SimpleNamespace(label="train1")]
    drawn = []

    class Drawn(Task):
        conditions, test_conditions, point_sites = conds, [SimpleNamespace(label="test0")], []

        def render(self, x, cond, path=None):
            drawn.append((float(x[0]), cond.label))
            return np.zeros((2, 2, 3))

    task = Drawn()
    logged = []
    rlog = SimpleNamespace(image=lambda img, name: logged.append(name))

    def batch(v):
        return SimpleNamespace(X=np.full((1, 5, 2), v))

    ilog = IterationLog(0, 2, {}, {"train0": batch(1.0), "train1": batch(2.0), "test0": batch(3.0)},
                        {"train0": batch(4.0), "train1": batch(5.0)})
    render_iteration(task, rlog, ilog, 7)
    assert sorted(logged) == sorted(f"renders/{k}/iter_0007.png" for k in
                                    ("train0", "train1", "test0", "policy_train0", "policy_train1"))
    assert sorted(drawn) == [(1.0, "train0"), (2.0, "train1"), (3.0, "test0"), (4.0, "train0"), (5.0, "train1")]


def test_slow_steps_say_what_they_do_and_fast_ones_stay_quiet():
    import time

    from gpsexp.console import slow_step

    class Log:
        lines = []

        def info(self, msg):
            self.lines.append(msg)

    lg = Log()
    with slow_step(lg, "fast step", after=0.5) as st:
        pass
    assert lg.lines == [] and not st["announced"]
    with slow_step(lg, "building the task", after=0.05) as st:
        time.sleep(0.3)
    assert lg.lines == ["building the task ..."] and st["announced"] and st["seconds"] >= 0.3
    time.sleep(0.1)
    assert len(lg.lines) == 1  # one line per step


def test_a_finished_launch_read_back_has_the_values_it_logged(tmp_path):
    """resume=true on a finished launch reads its seeds back from MLflow (_finished_earlier): the
    rows, the final metric and the objective a tuning sweep reads are the values the launch
    itself returned."""
    first = runner.run(_cfg(tmp_path, "seeds=2", "iterations=2", "n_jobs=1"))
    again = runner.run(_cfg(tmp_path, "seeds=2", "iterations=2", "n_jobs=1", "resume=true"))
    assert [r.seed for r in again] == [r.seed for r in first] and all(r.status == "FINISHED" for r in again)
    for a, b in zip(first, again):
        assert len(a.rows) == len(b.rows) == 2
        for ra, rb in zip(a.rows, b.rows):
            for key in ("samples", "target_distance", "eval_target_distance", "cost"):
                assert rb[key] == ra[key], key
    assert runner.objective(again) == runner.objective(first)
    assert runner.objective(first) == pytest.approx(np.mean([r.rows[-1]["target_distance"] for r in first]))


def test_print_summary_is_the_table_and_the_browse_line(caplog):
    import logging

    from gpsexp.runner import SeedResult, summary_lines
    from gpsexp.runner.summary import print_summary

    res = [SeedResult(0, "a" * 32, "FINISHED", [{"samples": 5, "target_distance": 0.5}, {"samples": 10, "target_distance": 0.25}]),
           SeedResult(1, "b" * 32, "FAILED", [{"samples": 5, "target_distance": 0.75}])]
    with caplog.at_level(logging.INFO, logger="gpsexp"):
        print_summary(res, "target_distance", "min", "sqlite:///x/mlflow.db", "p" * 32, "3")
    lines = [r.getMessage() for r in caplog.records if r.name == "gpsexp"]
    assert lines[1:-2] == summary_lines(res, "target_distance", "min")
    assert lines[0] == "" and lines[-2] == ""
    assert lines[-1].startswith(f"parent run {'p' * 32}; browse with: mlflow ui --backend-store-uri sqlite:///x/mlflow.db")
    assert "0.2500" in lines[2] and "0.5000" not in lines[2] and "FAILED" in lines[3]


@pytest.mark.parametrize("algo", ["gps", "mdgps"])
def test_policy_resume_is_bit_exact(tmp_path, monkeypatch, algo):
    """algo=gps and algo=mdgps through the runner: stopped in iteration 3, then resumed, every
    metric of every step, the final policy weights and the objective a tuning sweep reads equal
    an uninterrupted run's bit for bit."""
    from gpsexp.algos.gps import GPS
    from gpsexp.algos.mdgps import MDGPS

    cls = GPS if algo == "gps" else MDGPS
    args = (f"algo={algo}", "seeds=1", "iterations=4")
    if algo == "gps":  # its default S-step (Adam, perturbed states), on a smaller budget
        args += ("algo.policy.init_steps=200", "algo.policy.steps=100")
    ref_root = tmp_path / "ref"
    ref_root.mkdir()
    ref_res = runner.run(_cfg(ref_root, *args))
    assert ref_res[0].status == "FINISHED"
    c, _, kids = _store(ref_root)
    ref = _histories(c, kids[0].info.run_id)
    ref_ckpt = _checkpoint(c, kids[0].info.run_id, 4, ref_root)
    real, calls = cls.iterate, []

    def crash(self):
        calls.append(1)
        if len(calls) == 3:
            raise RuntimeError("stopped on purpose")
        return real(self)

    monkeypatch.setattr(cls, "iterate", crash)
    assert runner.run(_cfg(tmp_path, *args))[0].status == "FAILED"
    monkeypatch.undo()
    res = runner.run(_cfg(tmp_path, *args, "resume=true"))
    assert res[0].status == "FINISHED"
    assert runner.objective(res) == runner.objective(ref_res)
    assert [r["target_distance"] for r in res[0].rows] == [r["target_distance"] for r in ref_res[0].rows]
    c, _, kids = _store(tmp_path)
    hist = _histories(c, kids[0].info.run_id)
    assert set(hist) == set(ref)
    for key in ref:
        assert hist[key] == ref[key], key
    ckpt = _checkpoint(c, kids[0].info.run_id, 4, tmp_path)
    for name, arr in ref_ckpt["policy"].items():
        assert ckpt["policy"][name].tobytes() == arr.tobytes(), name
