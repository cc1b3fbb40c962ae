"""End to end through the real CLI: parallel seeds, MLflow schema, kill + resume, a real server."""
from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request

import pytest
from mlflow.tracking import MlflowClient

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


def test_parallel_seeds_logged_to_sqlite(tmp_path):
    p = _gpsexp(["seeds=2", "iterations=3", "render_every=3"], tmp_path)
    assert p.returncode == 0, p.stderr[-3000:]
    out = p.stdout
    assert "workers=2" in out
    assert out.count("[seed 0] iter") == 3 and out.count("[seed 1] iter") == 3
    assert "mlflow ui --backend-store-uri sqlite:///" in out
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
        assert r.data.params["task.name"] == "reach2d" and r.data.params["samples"] == "3"
    for r in children:
        hist = c.get_metric_history(r.info.run_id, "target_distance")
        assert sorted(m.step for m in hist) == [0, 1, 2]
        samples = sorted((m.step, m.value) for m in c.get_metric_history(r.info.run_id, "samples"))
        assert [v for _, v in samples] == [3, 6, 9]
        for key in ("cost", "kl", "eta", "epsilon", "time_sample_s", "time_fit_s", "time_opt_s",
                    "eval_target_distance"):
            assert len(c.get_metric_history(r.info.run_id, key)) == 3, key
        arts = _artifacts(c, r.info.run_id)
        for a in ("config.yaml", "curves.csv", "checkpoints/state.pkl", "checkpoints/iter_0002.pkl"):
            assert a in arts
        assert any(a.startswith("renders/train0/iter_0002") for a in arts) or "rendering unavailable" in p.stderr
        csv = c.download_artifacts(r.info.run_id, "curves.csv", str(tmp_path / r.info.run_id))
        lines = open(csv).read().strip().splitlines()
        assert lines[0].startswith("iteration,samples,target_distance") and len(lines) == 4
    agg = c.get_metric_history(parent.info.run_id, "target_distance_mean")
    assert sorted(m.step for m in agg) == [0, 1, 2]
    assert "curves.csv" in _artifacts(c, parent.info.run_id)

    # the report command draws the curve and tabulates the group from these runs
    from gpsexp import report

    report.main(["--output-root", str(tmp_path), "--out", str(tmp_path / "fig")])
    assert (tmp_path / "fig" / "reach2d.png").stat().st_size > 1000
    table = (tmp_path / "fig" / "summary.csv").read_text().splitlines()
    assert table[0].startswith("task,algo,prior,samples_per_iter,seeds,iterations,total_samples,metric")
    assert table[1].startswith("reach2d,lqr,gmm,3,2,3,9,target_distance")


def _wait_for_metric(uri, key, n, proc, artifacts, timeout=300):
    """Poll the store, but only once the run has created it (a reader must not race the schema
    creation of a cold SQLite file): the first checkpoint artifact marks that."""
    t0 = time.time()
    while time.time() - t0 < timeout:
        if proc.poll() is not None:
            raise AssertionError(f"run ended (rc={proc.returncode}) before it could be killed: "
                                 f"{proc.stderr.read().decode()[-2000:]}")
        if not any(artifacts.glob("*/artifacts/checkpoints/state.pkl")):
            time.sleep(0.2)
            continue
        try:
            c, _, children = _runs(uri)
            if children and len(c.get_metric_history(children[0].info.run_id, key)) >= n:
                return
        except Exception:
            pass
        time.sleep(0.2)
    raise AssertionError("timed out waiting for the run to log")


def test_kill_and_resume_loses_and_duplicates_nothing(tmp_path):
    iters = 40
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    args = [sys.executable, "-m", "gpsexp.cli", *SMOKE, f"output_root={tmp_path}", "seeds=1",
            f"iterations={iters}", "render_every=0"]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=_env(),
                            start_new_session=True)
    try:
        _wait_for_metric(uri, "samples", 4, proc, tmp_path / "mlartifacts")
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    c, parents, children = _runs(uri)
    done_before = len(c.get_metric_history(children[0].info.run_id, "samples"))
    assert 4 <= done_before < iters
    p = subprocess.run(args + ["resume=true"], capture_output=True, text=True, env=_env(), timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    assert "resumed at iteration" in p.stdout
    c, parents2, children2 = _runs(uri)
    assert [r.info.run_id for r in parents2] == [r.info.run_id for r in parents]  # the same runs
    assert [r.info.run_id for r in children2] == [r.info.run_id for r in children]
    hist = c.get_metric_history(children2[0].info.run_id, "samples")
    steps = sorted(m.step for m in hist)
    assert steps == list(range(iters))  # none lost, none duplicated
    assert sorted(m.value for m in hist) == [3.0 * (i + 1) for i in range(iters)]
    assert children2[0].info.status == "FINISHED" and parents2[0].info.status == "FINISHED"


def test_crash_between_checkpoint_and_metrics_is_repaired(tmp_path, monkeypatch):
    """The window a kill can hit: checkpoint written, metrics not yet logged."""
    from gpsexp import runner, tracking
    from gpsexp.config import compose

    cfg = compose([*SMOKE, f"output_root={tmp_path}", "seeds=1", "iterations=5", "render_every=0"])
    real = tracking.RunLog.metrics
    calls = {"n": 0}

    def flaky(self, values, step):
        if "target_distance" in values and step == 2 and calls["n"] == 0:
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
    assert steps == [0, 1, 2, 3, 4]


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def mlflow_server(tmp_path):
    port = _free_port()
    art = tmp_path / "server_artifacts"
    proc = subprocess.Popen(
        [sys.executable, "-m", "mlflow", "server", "--backend-store-uri", f"sqlite:///{tmp_path / 'server.db'}",
         "--default-artifact-root", str(art), "--host", "127.0.0.1", "--port", str(port), "--workers", "1"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True, env=_env())
    uri = f"http://127.0.0.1:{port}"
    t0 = time.time()
    while True:
        try:
            with urllib.request.urlopen(uri + "/health", timeout=2) as r:
                if r.status == 200:
                    break
        except OSError:
            pass
        if proc.poll() is not None or time.time() - t0 > 180:
            os.killpg(proc.pid, signal.SIGKILL)
            pytest.fail("mlflow server did not come up")
        time.sleep(0.5)
    yield uri
    os.killpg(proc.pid, signal.SIGTERM)
    try:
        proc.wait(timeout=20)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)


def test_real_tracking_server(tmp_path, mlflow_server):
    p = _gpsexp(["seeds=2", "iterations=2", "render_every=0"], tmp_path, env=_env(MLFLOW_TRACKING_URI=mlflow_server))
    assert p.returncode == 0, p.stderr[-3000:]
    assert not (tmp_path / "mlflow.db").exists()  # nothing went to the local store
    c, parents, children = _runs(mlflow_server)
    assert len(parents) == 1 and len(children) == 2
    for r in children:
        vals = [m.value for m in sorted(c.get_metric_history(r.info.run_id, "samples"), key=lambda m: m.step)]
        assert vals == [3.0, 6.0]
        assert "checkpoints/state.pkl" in _artifacts(c, r.info.run_id)


def test_figure1_sweep_grid_pairs_prior_and_samples(tmp_path):
    """sweeps/figure1.yaml: each task with (GMM, 5 samples) and (no prior, 20 samples)."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    p = subprocess.run([sys.executable, "-m", "gpsexp.cli", "-m", "--config-dir", os.path.join(root, "sweeps"),
                        "--config-name", "figure1", "hydra.sweeper.params.task=reach2d", "iterations=1",
                        "seeds=1", "render_every=0", f"output_root={tmp_path}"],
                       capture_output=True, text=True, env=_env(), timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    _, parents, children = _runs(f"sqlite:///{tmp_path / 'mlflow.db'}")
    assert sorted((r.data.tags["prior"], r.data.tags["samples"]) for r in parents) == [("gmm", "5"), ("none", "20")]
    assert len(children) == 2
