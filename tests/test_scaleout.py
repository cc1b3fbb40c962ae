"""Scale-out (docs/cluster.md): a two-job sweep through submitit's local executor and through a
local Ray instance (hydra/launcher=ray), each into a real ``mlflow server --app-name basic-auth``
on 127.0.0.1 with the credentials in the environment; every run arrives complete (parent and
nested seed runs FINISHED, every metric at steps 1..K). A run without or with wrong credentials is
refused before it does any work. And the serial/parallel-seeds rule of the runner per launcher."""
from __future__ import annotations

import csv
import importlib.util
import os
import subprocess
import sys
import tempfile

import pytest
from omegaconf import OmegaConf

from gpsexp import runner
from tests.mlflow_server import free_port, stop_server, wait_healthy

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ITERATIONS, SEEDS = 2, 2
SWEEP = ["-m", "task=reach2d", "samples=3", "prior=gmm,none", f"seeds={SEEDS}", f"iterations={ITERATIONS}",
         "render_every=0", "checkpoint_every=0"]
USER, PASSWORD = "gpsexp-runner", "runner-password-0123"
ADMIN_PASSWORD = "admin-password-0123"

needs_submitit = pytest.mark.skipif(importlib.util.find_spec("submitit") is None
                                    or importlib.util.find_spec("hydra_plugins.hydra_submitit_launcher") is None,
                                    reason="hydra-submitit-launcher not installed (pip install -e '.[slurm]')")
needs_ray = pytest.mark.skipif(importlib.util.find_spec("ray") is None,
                               reason="ray not installed (pip install -e '.[ray]')")
needs_auth = pytest.mark.skipif(importlib.util.find_spec("flask_wtf") is None,
                                reason="MLflow's basic-auth app needs Flask-WTF (pip install -e '.[server]')")


def _env(**extra):
    env = {k: v for k, v in os.environ.items() if not k.startswith("MLFLOW_")}
    env["PYTHONPATH"] = ROOT + os.pathsep + env.get("PYTHONPATH", "")  # this checkout in every job process
    env.update(extra)
    return env


@pytest.fixture(scope="module")
def auth_server(tmp_path_factory):
    """``mlflow server --app-name basic-auth`` on 127.0.0.1 (SQLite store, proxied artifacts, the
    auth database and config in tmp), with one non-admin user; yields its URI."""
    root = tmp_path_factory.mktemp("auth-server")
    ini = root / "basic_auth.ini"
    ini.write_text("[mlflow]\ndefault_permission = NO_PERMISSIONS\n"
                   f"database_uri = sqlite:///{root / 'basic_auth.db'}\nadmin_username = admin\n"
                   f"admin_password = {ADMIN_PASSWORD}\n"
                   "authorization_function = mlflow.server.auth:authenticate_request_basic_auth\n"
                   "auth_cache_ttl_seconds = 600\n")  # else a password hash check per request
    port = free_port()
    env = _env(MLFLOW_AUTH_CONFIG_PATH=str(ini), MLFLOW_FLASK_SERVER_SECRET_KEY="test-secret-key",
               MLFLOW_SERVER_ENABLE_JOB_EXECUTION="false")  # no job runner (GenAI scorers): 9 fewer processes
    proc = subprocess.Popen(
        [sys.executable, "-m", "mlflow", "server", "--app-name", "basic-auth",
         "--backend-store-uri", f"sqlite:///{root / 'server.db'}", "--artifacts-destination", str(root / "artifacts"),
         "--host", "127.0.0.1", "--port", str(port), "--workers", "1"],
        stdout=open(root / "server.log", "w"), stderr=subprocess.STDOUT, start_new_session=True, env=env)
    uri = f"http://127.0.0.1:{port}"
    wait_healthy(uri, proc, 900, "mlflow server --app-name basic-auth", root / "server.log")  # loaded: minutes
    try:
        from mlflow.server.auth.client import AuthServiceClient

        os.environ["MLFLOW_TRACKING_USERNAME"], os.environ["MLFLOW_TRACKING_PASSWORD"] = "admin", ADMIN_PASSWORD
        try:
            AuthServiceClient(uri).create_user(USER, PASSWORD)
        finally:
            del os.environ["MLFLOW_TRACKING_USERNAME"], os.environ["MLFLOW_TRACKING_PASSWORD"]
        yield uri
    finally:
        stop_server(proc)


def _client(uri, monkeypatch):
    from mlflow.tracking import MlflowClient

    monkeypatch.setenv("MLFLOW_TRACKING_USERNAME", USER)
    monkeypatch.setenv("MLFLOW_TRACKING_PASSWORD", PASSWORD)
    return MlflowClient(uri)


def _sweep(uri, tmp_path, experiment, launcher_args, **extra_env):
    env = _env(MLFLOW_TRACKING_URI=uri, MLFLOW_TRACKING_USERNAME=USER, MLFLOW_TRACKING_PASSWORD=PASSWORD, **extra_env)
    p = subprocess.run([sys.executable, "-m", "gpsexp.cli", *SWEEP, f"experiment={experiment}",
                        f"output_root={tmp_path / 'out'}", *launcher_args],
                       capture_output=True, text=True, env=env, cwd=ROOT, timeout=1500)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    assert not (tmp_path / "out" / "mlflow.db").exists()  # nothing went to a local store
    return p


def _check_complete(client, experiment):
    """Two jobs, each a FINISHED parent with SEEDS nested FINISHED seed runs; every metric of
    every seed at steps 1..K, the parent's aggregates too. Returns the job dirs' parent ids."""
    exp = client.get_experiment_by_name(experiment)
    runs = client.search_runs([exp.experiment_id])
    parents = [r for r in runs if r.data.tags.get("gpsexp.role") == "parent"]
    children = [r for r in runs if r.data.tags.get("gpsexp.role") == "seed"]
    assert len(runs) == 2 + 2 * SEEDS and len(parents) == 2
    assert sorted(r.data.tags["prior"] for r in parents) == ["gmm", "none"]
    steps = list(range(1, ITERATIONS + 1))
    for parent in parents:
        assert parent.info.status == "FINISHED"
        assert parent.data.tags["gpsexp.seeds_aggregated"] == ",".join(map(str, range(SEEDS)))
        assert [m.step for m in client.get_metric_history(parent.info.run_id, "samples_mean")] == steps
        mine = [c for c in children if c.data.tags["mlflow.parentRunId"] == parent.info.run_id]
        assert sorted(int(c.data.tags["seed"]) for c in mine) == list(range(SEEDS))
        for c in mine:
            assert c.info.status == "FINISHED"
            # the seed's own record of what it logged (curves.csv, rewritten every iteration)
            with tempfile.TemporaryDirectory() as tmp:
                with open(client.download_artifacts(c.info.run_id, "curves.csv", tmp)) as f:
                    rows = list(csv.DictReader(f))
            assert [int(r["iteration"]) for r in rows] == steps
            keys = set(rows[0]) - {"iteration"}
            assert {"samples", "target_distance", "cost", "time/iteration_s"} <= keys
            assert set(c.data.metrics) == keys
            for key in keys:  # every value at its step (diag/J_prev, say, exists from step 2 on)
                want = {int(r["iteration"]): float(r[key]) for r in rows if r[key] != ""}
                got = {m.step: m.value for m in client.get_metric_history(c.info.run_id, key)}
                assert got == pytest.approx(want, rel=1e-12), key
            for key in ("samples", "target_distance", "cost", "time/iteration_s"):
                assert sorted(m.step for m in client.get_metric_history(c.info.run_id, key)) == steps, key
            samples = sorted(client.get_metric_history(c.info.run_id, "samples"), key=lambda m: m.step)
            assert [m.value for m in samples] == [3.0 * i for i in steps]
    return {r.info.run_id for r in parents}


def _check_job_dirs(tmp_path, parent_ids):
    """Each job wrote its Hydra job directory under the one sweep directory: gpsexp.log with the
    progress lines of its seeds (run serially, labelled with the job's swept override), its
    result file (naming its parent run), and the multirun summary over both jobs."""
    import json

    (sweep,) = (tmp_path / "out" / "multirun").glob("*/*")
    results = [json.loads(f.read_text()) for f in sorted(sweep.glob("*/gpsexp_result.json"))]
    assert {r["parent_run_id"] for r in results} == parent_ids
    assert all(r["status"] == "FINISHED" and r["finished"] == SEEDS for r in results)
    for log in sweep.glob("*/gpsexp.log"):
        text = log.read_text()
        assert "workers=1" in text  # seeds serially inside a parallel multirun's job
        for s in range(SEEDS):
            assert text.count(f" seed {s}] iter ") == ITERATIONS, text[-2000:]
    summary = (sweep / "summary.txt").read_text().splitlines()
    assert len(summary) == 3 and all(pid in "\n".join(summary) for pid in parent_ids)
    return sweep


@needs_auth
@needs_submitit
def test_submitit_local_sweep_into_a_basic_auth_server(auth_server, tmp_path, monkeypatch):
    p = _sweep(auth_server, tmp_path, "scaleout-submitit", ["hydra/launcher=submitit_local",
                                                           "hydra.launcher.timeout_min=20"])
    assert "multirun summary (2 jobs" in p.stdout
    parent_ids = _check_complete(_client(auth_server, monkeypatch), "scaleout-submitit")
    sweep = _check_job_dirs(tmp_path, parent_ids)
    # the jobs ran as submitit jobs: their submitit folders with the pickled results
    assert len(list(sweep.glob(".submitit/*/*_result.pkl"))) == 2


@needs_auth
@needs_ray
def test_ray_sweep_into_a_basic_auth_server(auth_server, tmp_path, monkeypatch):
    p = _sweep(auth_server, tmp_path, "scaleout-ray",
               ["hydra/launcher=ray", "+hydra.launcher.ray.init.num_cpus=2",
                "+hydra.launcher.ray.init.include_dashboard=false"],
               # the raylet gives up (and dies) when its agent has not started within this; on a
               # loaded machine that takes minutes
               RAY_agent_register_timeout_ms="900000")
    assert "Ray launcher: 2 jobs" in p.stdout + p.stderr
    assert "(_job pid=" in p.stdout + p.stderr  # the progress lines came from Ray workers
    parent_ids = _check_complete(_client(auth_server, monkeypatch), "scaleout-ray")
    _check_job_dirs(tmp_path, parent_ids)


@needs_auth
@pytest.mark.parametrize("creds", [{}, {"MLFLOW_TRACKING_USERNAME": USER, "MLFLOW_TRACKING_PASSWORD": "wrong-password-0"}],
                         ids=["no-credentials", "wrong-password"])
def test_runs_without_valid_credentials_are_refused(auth_server, tmp_path, monkeypatch, creds):
    p = subprocess.run([sys.executable, "-m", "gpsexp.cli", "task=reach2d", "samples=3", "seeds=1", "iterations=1",
                        "render_every=0", "experiment=scaleout-refused", f"output_root={tmp_path}"],
                       capture_output=True, text=True, env=_env(MLFLOW_TRACKING_URI=auth_server, **creds),
                       cwd=ROOT, timeout=600)
    assert p.returncode != 0
    assert "401" in p.stderr or "Unauthorized" in p.stderr or "unauthorized" in p.stderr.lower(), p.stderr[-2000:]
    errors = [ln for ln in p.stderr.splitlines() if ln.startswith("gpsexp: error:")]
    assert len(errors) == 1 and "Traceback" not in p.stderr, p.stderr[-3000:]  # one line, no traceback
    assert " iter " not in p.stdout
    assert _client(auth_server, monkeypatch).get_experiment_by_name("scaleout-refused") is None


# ---------------------------------------------------------------- serial or parallel seeds

def _job(monkeypatch, launcher: dict, mode="MULTIRUN"):
    from hydra.types import RunMode

    hc = OmegaConf.create({"launcher": launcher})
    hc = type("HC", (), {"mode": getattr(RunMode, mode), "launcher": hc.launcher})()
    monkeypatch.setattr(runner.context, "hydra_cfg", lambda: hc)


@pytest.mark.parametrize("launcher, serial", [
    ({"_target_": "hydra._internal.core_plugins.basic_launcher.BasicLauncher"}, False),
    ({"_target_": "hydra_plugins.hydra_joblib_launcher.joblib_launcher.JoblibLauncher", "n_jobs": 4}, True),
    ({"_target_": "hydra_plugins.hydra_submitit_launcher.submitit_launcher.LocalLauncher", "cpus_per_task": None}, True),
    ({"_target_": "hydra_plugins.hydra_submitit_launcher.submitit_launcher.SlurmLauncher", "cpus_per_task": 1}, True),
    ({"_target_": "hydra_plugins.hydra_submitit_launcher.submitit_launcher.SlurmLauncher", "cpus_per_task": 3}, False),
    ({"_target_": "hydra_plugins.gpsexp_ray_launcher.ray_launcher.RayLauncher",
      "ray": {"init": {"address": None}, "remote": {"num_cpus": 1, "max_calls": 1}}}, True),
    ({"_target_": "hydra_plugins.gpsexp_ray_launcher.ray_launcher.RayLauncher",
      "ray": {"init": {"address": "auto"}, "remote": {"num_cpus": 3}}}, False),
    ({"_target_": "hydra_plugins.gpsexp_ray_launcher.ray_launcher.RayLauncher", "ray": {"remote": {}}}, True),
], ids=["basic", "joblib", "submitit-local", "slurm-1cpu", "slurm-3cpus", "ray-1cpu", "ray-3cpus", "ray-default"])
def test_seeds_run_serially_only_in_parallel_jobs_with_one_cpu(monkeypatch, launcher, serial):
    _job(monkeypatch, launcher)
    assert runner.context.in_parallel_multirun() is serial


def test_seeds_run_in_parallel_outside_a_multirun(monkeypatch):
    _job(monkeypatch, {"_target_": "hydra_plugins.hydra_joblib_launcher.joblib_launcher.JoblibLauncher"}, mode="RUN")
    assert runner.context.in_parallel_multirun() is False
    monkeypatch.setattr(runner.context, "hydra_cfg", lambda: None)
    assert runner.context.in_parallel_multirun() is False
