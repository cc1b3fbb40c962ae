"""End to end through the real CLI: parallel seeds, MLflow schema, logs, SIGKILL + resume, Ctrl-C,
parallel multirun summary, a real server."""
from __future__ import annotations

import os
import platform
import signal
import subprocess
import sys
import time

import mujoco
import numpy as np
import pytest
import torch
from mlflow.tracking import MlflowClient

from tests.mlflow_server import start_server, stop_server

SMOKE = ["task=reach2d", "samples=3"]


def _env(**extra):
    env = dict(os.environ)
    env.pop("MLFLOW_TRACKING_URI", None)
    env.update(extra)
    return env


def _gpsexp(args, tmp_path, env=None, **kw):
    return subprocess.run([sys.executable, "-m", "gpsexp.cli", *SMOKE, f"output_root={tmp_path}", *args],
                          capture_output=True, text=True, env=env or _env(), timeout=600, **kw)


def _runs(uri):
    c = MlflowClient(uri)
    exp = c.get_experiment_by_name("gpsexp")
    runs = c.search_runs([exp.experiment_id])
    parents = [r for r in runs if r.data.tags.get("gpsexp.role") == "parent"]
    children = [r for r in runs if r.data.tags.get("gpsexp.role") == "seed"]
    return c, parents, children


def _artifacts(c, run_id, path=None):
    out = []
    for a in c.list_artifacts(run_id, path):
        out += _artifacts(c, run_id, a.path) if a.is_dir else [a.path]
    return out


def _key(c, run_id, new, old):
    """The metric name the algorithm logs: the new convention (diag/..., time/...) or, until the
    algorithm's rename lands, the old one; exactly one of them exists."""
    have = [k for k in (new, old) if c.get_metric_history(run_id, k)]
    assert len(have) == 1, (new, old, have)
    return have[0]


def _hydra_log(tmp_path):
    logs = sorted((tmp_path / "hydra").glob("*/*/gpsexp.log"))
    assert logs, "no Hydra run directory with gpsexp.log"
    return logs[-1].read_text()


def test_parallel_seeds_logged_to_sqlite(tmp_path, monkeypatch):
    p = _gpsexp(["seeds=2", "iterations=3", "render_every=3"], tmp_path)
    assert p.returncode == 0, p.stderr[-3000:]
    out = p.stdout
    assert "workers=2" in out
    assert out.count("[seed 0] iter") == 3 and out.count("[seed 1] iter") == 3  # workers' lines, once
    assert "[seed 0] iter   1/3" in out and "[seed 1] iter   3/3" in out  # 1-based
    assert "mlflow ui --backend-store-uri sqlite:///" in out
    assert "OpenGL_accelerate" not in out + p.stderr and "INFO:absl" not in out + p.stderr
    logfile = _hydra_log(tmp_path)  # the same progress lines in the Hydra run directory's log
    assert logfile.count("[seed 0] iter") == 3 and logfile.count("[seed 1] iter") == 3
    assert "parent run" in logfile
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    c, parents, children = _runs(uri)
    assert len(parents) == 1 and len(children) == 2
    parent = parents[0]
    assert {r.data.tags["mlflow.parentRunId"] for r in children} == {parent.info.run_id}
    assert sorted(r.data.tags["seed"] for r in children) == ["0", "1"]
    for r in children + parents:
        assert r.info.status == "FINISHED"
        for tag in ("task", "algo", "prior", "samples", "git_commit"):
            assert tag in r.data.tags
        # the library versions that computed the numbers, on every run
        assert r.data.tags["env.mujoco"] == mujoco.__version__ and r.data.tags["env.numpy"] == np.__version__
        assert r.data.tags["env.torch"] == torch.__version__ and r.data.tags["env.python"] == platform.python_version()
        assert r.data.params["task.name"] == "reach2d" and r.data.params["samples"] == "3"
    for r in children:
        rid = r.info.run_id
        hist = c.get_metric_history(rid, "target_distance")
        assert sorted(m.step for m in hist) == [1, 2, 3]
        samples = sorted((m.step, m.value) for m in c.get_metric_history(rid, "samples"))
        assert [v for _, v in samples] == [3, 6, 9]
        keys = ["cost", "eval_target_distance", "time/iteration_s"] + [
            _key(c, rid, f"diag/{k}", k) for k in ("kl", "eta", "epsilon")] + [
            _key(c, rid, f"time/{k}_s", f"time_{k}_s") for k in ("sample", "fit", "opt")]
        for key in keys:
            assert sorted(m.step for m in c.get_metric_history(rid, key)) == [1, 2, 3], key
        assert not c.get_metric_history(rid, "time_iteration_s")
        arts = _artifacts(c, rid)
        for a in ("config.yaml", "curves.csv", "checkpoints/iter_0003.ckpt"):
            assert a in arts, a
        # a FINISHED run has nothing to resume: its resume state (the largest files) is gone
        assert "checkpoints/state_a.ckpt" not in arts and "checkpoints/state_b.ckpt" not in arts, arts
        # checkpoint_keep_every=10: the latest checkpoint stays, iterations 1 and 2 were removed
        assert "checkpoints/iter_0001.ckpt" not in arts and "checkpoints/iter_0002.ckpt" not in arts, arts
        assert not any(".partial" in a for a in arts), arts
        assert not any(a.endswith(".pkl") or "iter_0000" in a for a in arts), arts
        assert any(a.startswith("renders/train0/iter_0003") for a in arts) or "rendering unavailable" in p.stderr
        csv = c.download_artifacts(rid, "curves.csv", str(tmp_path / rid))
        lines = open(csv).read().strip().splitlines()
        assert lines[0].startswith("iteration,samples,target_distance") and len(lines) == 4
        assert [ln.split(",")[0] for ln in lines[1:]] == ["1", "2", "3"]
        # the checkpoint is data: it loads without pickle and holds the controllers
        from gpsexp import checkpoint

        st = checkpoint.loads(open(c.download_artifacts(rid, "checkpoints/iter_0003.ckpt",
                                                        str(tmp_path / rid)), "rb").read())
        assert st["iteration"] == 3 and len(st["ctrl"]) >= 1 and st["ctrl"][0]["K"].ndim == 3
    agg = c.get_metric_history(parent.info.run_id, "target_distance_mean")
    assert sorted(m.step for m in agg) == [1, 2, 3]
    assert parent.data.tags["gpsexp.seeds_aggregated"] == "0,1" and parent.data.tags["gpsexp.seeds_missing"] == ""
    assert "curves.csv" in _artifacts(c, parent.info.run_id)

    # the report command draws the curve and tabulates the group from these runs
    from gpsexp import report

    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)  # an in-process run may have exported one
    report.main(["output_root=" + str(tmp_path), "out=" + str(tmp_path / "fig")])
    assert (tmp_path / "fig" / "reach2d.png").stat().st_size > 1000
    table = (tmp_path / "fig" / "summary.csv").read_text().splitlines()
    assert table[0].startswith("task,algo,prior,samples_per_iter,seeds,iterations,total_samples,metric")
    assert table[1].startswith("reach2d,lqr,gmm,3,2,3,9,target_distance")


def _wait_for_steps(uri, n, proc, artifacts, timeout=400):
    """Poll the store until every seed run has logged step n, but only once the run has created
    the store (a reader must not race the schema creation of a cold SQLite file): the first
    state checkpoint artifact marks that."""
    t0 = time.time()
    while time.time() - t0 < timeout:
        if proc.poll() is not None:
            raise AssertionError(f"run ended (rc={proc.returncode}) before it could be killed: "
                                 f"{proc.stderr.read().decode()[-2000:]}")
        if not any(artifacts.glob("*/artifacts/checkpoints/state_a.ckpt")):
            time.sleep(0.2)
            continue
        try:
            c, _, children = _runs(uri)
            if children and all(n in {m.step for m in c.get_metric_history(r.info.run_id, "samples")}
                                for r in children):
                return
        except Exception:
            pass
        time.sleep(0.2)
    raise AssertionError("timed out waiting for the run to log")


def _assert_complete(uri, parents, children, iters):
    """The same runs as before, every step 1..K logged exactly once, all FINISHED."""
    c, parents2, children2 = _runs(uri)
    assert [r.info.run_id for r in parents2] == [r.info.run_id for r in parents]  # the same runs
    assert sorted(r.info.run_id for r in children2) == sorted(r.info.run_id for r in children)
    for r in children2:
        hist = c.get_metric_history(r.info.run_id, "samples")
        assert sorted(m.step for m in hist) == list(range(1, iters + 1))  # none lost, none duplicated
        assert sorted(m.value for m in hist) == [3.0 * i for i in range(1, iters + 1)]
        assert r.info.status == "FINISHED"
    assert parents2[0].info.status == "FINISHED"
    return c, parents2, children2


@pytest.mark.parametrize("delay_seed", [0])
def test_sigkill_mid_iteration_and_resume_loses_and_duplicates_nothing(tmp_path, delay_seed):
    """SIGKILL the whole process group at a random moment inside an iteration (sampling, fitting,
    writing a state slot or logging), with two parallel seed workers; resume=true continues."""
    import random

    iters = 40
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    args = [sys.executable, "-m", "gpsexp.cli", *SMOKE, f"output_root={tmp_path}", "seeds=2",
            f"iterations={iters}", "render_every=0"]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=_env(),
                            start_new_session=True)
    try:
        _wait_for_steps(uri, 3, proc, tmp_path / "mlartifacts")
        time.sleep(random.Random(delay_seed).uniform(0.0, 0.6))  # reach2d: ~0.2-0.5 s per iteration
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    c, parents, children = _runs(uri)
    done_before = [len(c.get_metric_history(r.info.run_id, "samples")) for r in children]
    assert all(n >= 3 for n in done_before) and any(n < iters for n in done_before), done_before
    p = subprocess.run(args + ["resume=true"], capture_output=True, text=True, env=_env(), timeout=900)
    assert p.returncode == 0, p.stderr[-3000:]
    assert p.stdout.count("resumed at iteration") == sum(r.info.status != "FINISHED" for r in children)
    _assert_complete(uri, parents, children, iters)


@pytest.mark.parametrize("sig,rc,word,group", [(signal.SIGINT, 130, "interrupted", True),
                                               (signal.SIGTERM, 143, "terminated (SIGTERM)", True),
                                               (signal.SIGTERM, 143, "terminated (SIGTERM)", False)],
                         ids=["ctrl_c", "sigterm", "sigterm_parent_only"])
def test_ctrl_c_marks_runs_killed_and_prints_the_resume_command(tmp_path, sig, rc, word, group):
    """SIGINT to the process group (what Ctrl-C in a terminal sends), or SIGTERM to it (what
    ``kill``, SLURM's scancel or a time limit send), during a parallel launch: one line, no
    traceback, parent and unfinished seed runs KILLED, and the printed command continues the
    launch into the same runs. (Enough iterations that the seeds cannot finish between the poll
    that sees step 2 and the signal: the kernels are warm, iterations are fast.)"""
    iters = 60
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    args = [*SMOKE, f"output_root={tmp_path}", "seeds=2", f"iterations={iters}", "render_every=0"]
    # preexec: SIGINT back to its default disposition. A launcher that starts the tests as a background
    # job of a non-interactive shell hands them SIGINT ignored, and Python then installs no
    # KeyboardInterrupt handler (the CLI would run to the end, as nohup intends); a terminal does not.
    proc = subprocess.Popen([sys.executable, "-m", "gpsexp.cli", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, env=_env(), start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        _wait_for_steps(uri, 2, proc, tmp_path / "mlartifacts")
        (os.killpg if group else os.kill)(proc.pid, sig)  # parent only: `kill <pid>`; the workers must stop too
        out, err = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    out, err = out.decode(), err.decode()
    assert proc.returncode == rc, err[-3000:]
    from tests.chaos import group_alive

    t0, left = time.time(), group_alive(proc.pid)  # every process of the launch ends within 10 s
    while left and time.time() - t0 < 10.0:
        time.sleep(0.25)
        left = group_alive(proc.pid)
    assert not left, left
    assert "Traceback" not in out + err and "KeyboardInterrupt" not in out + err, (out + err)[-3000:]
    lines = [ln for ln in (out + err).splitlines() if word in ln]
    assert len(lines) == 1, lines
    c, parents, children = _runs(uri)
    assert parents[0].info.status == "KILLED"
    assert all(r.info.status == "KILLED" for r in children)
    assert parents[0].info.run_id in lines[0]
    cmd = lines[0].split("continue with: ", 1)[1].split()
    assert cmd[:3] == ["python", "-m", "gpsexp.cli"] and cmd[-1] == "resume=true"
    assert cmd[3:-1] == args  # the same overrides
    p = subprocess.run([sys.executable, *cmd[1:]], capture_output=True, text=True, env=_env(), timeout=900)
    assert p.returncode == 0, p.stderr[-3000:]
    _assert_complete(uri, parents, children, iters)


def test_crash_between_checkpoint_and_metrics_is_repaired(tmp_path, monkeypatch):
    """The window a kill can hit: checkpoint written, metrics not yet logged."""
    from gpsexp import runner, tracking
    from gpsexp.config import compose

    monkeypatch.setenv("MLFLOW_TRACKING_URI", "")  # run() exports one: unset again after the test
    monkeypatch.delenv("MLFLOW_TRACKING_URI")

    cfg = compose([*SMOKE, f"output_root={tmp_path}", "seeds=1", "iterations=5", "render_every=0"])
    real = tracking.RunLog.metrics
    calls = {"n": 0}

    def flaky(self, values, step):
        if "target_distance" in values and step == 3 and calls["n"] == 0:
            calls["n"] += 1
            raise RuntimeError("simulated crash")
        return real(self, values, step)

    monkeypatch.setattr(tracking.RunLog, "metrics", flaky)
    res = runner.run(cfg)
    assert res[0].status == "FAILED"
    cfg2 = compose([*SMOKE, f"output_root={tmp_path}", "seeds=1", "iterations=5", "render_every=0", "resume=true"])
    res2 = runner.run(cfg2)
    assert res2[0].status == "FINISHED"
    c, _, children = _runs(f"sqlite:///{tmp_path / 'mlflow.db'}")
    steps = sorted(m.step for m in c.get_metric_history(children[0].info.run_id, "target_distance"))
    assert steps == [1, 2, 3, 4, 5]


def test_parallel_multirun_labels_lines_and_prints_one_summary(tmp_path):
    """hydra/launcher=joblib: jobs in parallel, every progress line prefixed with the job's
    swept overrides, each job's gpsexp.log with its lines, one summary table over all jobs."""
    p = subprocess.run([sys.executable, "-m", "gpsexp.cli", "-m", *SMOKE, "prior=gmm,none", "hydra/launcher=joblib",
                        "hydra.launcher.n_jobs=2", "seeds=1", "iterations=2", "render_every=0",
                        f"output_root={tmp_path}"], capture_output=True, text=True, env=_env(), timeout=900)
    assert p.returncode == 0, p.stderr[-3000:]
    out = p.stdout
    progress = [ln for ln in out.splitlines() if " iter " in ln and "/2" in ln]
    assert len(progress) == 4 and all(ln.startswith(("[prior=gmm seed 0] iter", "[prior=none seed 0] iter"))
                                      for ln in progress), progress
    summary = out.split("multirun summary (2 jobs", 1)[1].splitlines()
    _, parents, children = _runs(f"sqlite:///{tmp_path / 'mlflow.db'}")
    assert len(parents) == 2 and len(children) == 2
    rows = [ln for ln in summary if ln.startswith("prior=")]
    assert len(rows) == 2 and sorted(r.split()[0] for r in rows) == ["prior=gmm", "prior=none"]
    for r in parents:
        row = next(ln for ln in rows if ln.startswith(f"prior={r.data.tags['prior']} "))
        assert r.info.run_id in row and " 1/1 " in row and "target_distance" in row and "+-" in row
    logs = sorted((tmp_path / "multirun").glob("*/*/*/gpsexp.log"))
    assert len(logs) == 2
    for f in logs:
        assert f.read_text().count("seed 0] iter") == 2


@pytest.fixture
def mlflow_server(tmp_path):
    uri, proc = start_server(tmp_path)
    yield uri
    stop_server(proc)


def test_real_tracking_server(tmp_path, mlflow_server):
    p = _gpsexp(["seeds=2", "iterations=2", "render_every=0"], tmp_path, env=_env(MLFLOW_TRACKING_URI=mlflow_server))
    assert p.returncode == 0, p.stderr[-3000:]
    assert not (tmp_path / "mlflow.db").exists()  # nothing went to the local store
    c, parents, children = _runs(mlflow_server)
    assert len(parents) == 1 and len(children) == 2
    for r in children:
        vals = [m.value for m in sorted(c.get_metric_history(r.info.run_id, "samples"), key=lambda m: m.step)]
        assert vals == [3.0, 6.0]
        assert sorted(m.step for m in c.get_metric_history(r.info.run_id, "samples")) == [1, 2]
        arts = set(_artifacts(c, r.info.run_id))
        assert "checkpoints/iter_0002.ckpt" in arts  # the resume state of the FINISHED run is removed
        assert not {"checkpoints/state_a.ckpt", "checkpoints/state_b.ckpt"} & arts, arts


def test_gps_end_to_end_logs_policy_metrics_and_a_loadable_model(tmp_path):
    """algo=gps through the CLI: policy metrics per step, the final policy as an MLflow PyTorch
    model that runs on a batch of observations without gpsexp, checkpoints with the policy."""
    import numpy as np

    conds = ["task.conditions=[{qpos:[0.3,0.4]},{qpos:[-0.2,0.9]}]", "task.test_conditions=[{qpos:[0.05,0.65]}]"]
    p = _gpsexp(["algo=gps", "algo.policy.init_steps=200", "algo.policy.steps=100", "seeds=1", "iterations=2",
                 "render_every=0", *conds], tmp_path)
    assert p.returncode == 0, p.stderr[-2000:]
    assert "policy" in p.stdout and "test" in p.stdout
    c, parents, children = _runs(f"sqlite:///{tmp_path}/mlflow.db")
    (child,) = children
    for key in ("policy_target_distance", "test_target_distance", "policy_kl", "diag/lambda",
                "time/policy_s", "test_target_distance/test0"):
        assert [m.step for m in c.get_metric_history(child.info.run_id, key)] == [1, 2], key
    arts = _artifacts(c, child.info.run_id)
    assert "checkpoints/iter_0002.ckpt" in arts
    (model,) = c.search_logged_models([child.info.experiment_id], filter_string=f"source_run_id = '{child.info.run_id}'")
    assert model.name == "policy"
    code = ("import sys, mlflow, torch, numpy as np; mlflow.set_tracking_uri(sys.argv[1]); "
            "m = mlflow.pytorch.load_model(sys.argv[2]); "
            "out = m(torch.zeros((2, 12), dtype=torch.float64)); print(tuple(out.shape))")  # 4 obs + 8 clock features
    q = subprocess.run([sys.executable, "-c", code, f"sqlite:///{tmp_path}/mlflow.db",
                        f"runs:/{child.info.run_id}/policy"], capture_output=True, text=True, env=_env(),
                       timeout=600, cwd=tmp_path)
    assert q.returncode == 0, q.stderr[-2000:]
    assert q.stdout.strip().splitlines()[-1] == "(2, 2)"
    from gpsexp.checkpoint import loads

    local = c.download_artifacts(child.info.run_id, "checkpoints/iter_0002.ckpt", str(tmp_path))
    with open(local, "rb") as f:
        ckpt = loads(f.read())
    assert ckpt["iteration"] == 2 and len(ckpt["ctrl"]) == 2 and "policy" in ckpt
    assert np.all(np.isfinite(ckpt["lam"]))
