"""MLflow tracking: errors that are not swallowed, many concurrent writers, the experiment kind,
and the numba warm-up of the launching process."""
from __future__ import annotations

import multiprocessing as mp
import os
import sqlite3
import subprocess
import sys
import textwrap
import time

import pytest
import sqlalchemy.exc
from mlflow.exceptions import MlflowException
from mlflow.protos.databricks_pb2 import TEMPORARILY_UNAVAILABLE
from mlflow.tracking import MlflowClient

from gpsexp import tracking
from gpsexp.tracking import RunLog, TrackingError
from tests.mlflow_server import start_server, stop_server

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _env(**extra):
    env = dict(os.environ)
    env.pop("MLFLOW_TRACKING_URI", None)
    env.update(extra)
    return env


def _sqlite_store(tmp_path, experiment="gpsexp"):
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    exp_id = tracking.init_store(uri, experiment, tmp_path)
    return uri, exp_id


# ---------------------------------------------------------------- a real tracking server

@pytest.fixture(scope="module")
def server(tmp_path_factory):
    uri, proc = start_server(tmp_path_factory.mktemp("server"))
    yield uri
    stop_server(proc)


# ---------------------------------------------------------------- RunLog.download

def test_download_returns_bytes_or_none_when_missing(tmp_path):
    uri, exp_id = _sqlite_store(tmp_path)
    run_id = MlflowClient(uri).create_run(exp_id).info.run_id
    log = RunLog(uri, run_id)
    log.bytes(b"\x00state\xff", "checkpoints/state.pkl")
    assert log.download("checkpoints/state.pkl") == b"\x00state\xff"
    assert log.download("checkpoints/other.pkl") is None      # missing file, existing directory
    assert log.download("nowhere/state.pkl") is None          # missing directory
    assert log.download("missing.txt") is None                # missing at the root


def test_download_from_unknown_run_raises(tmp_path):
    uri, _ = _sqlite_store(tmp_path)
    ghost = "0123456789abcdef" * 2
    with pytest.raises(TrackingError) as exc:
        RunLog(uri, ghost).download("checkpoints/state.pkl")
    msg = str(exc.value)
    assert "\n" not in msg and ghost in msg and "'checkpoints/state.pkl'" in msg, msg


def test_download_from_corrupt_store_raises(tmp_path):
    """A damaged store (here its runs table is gone) is an error, not a missing checkpoint."""
    uri, exp_id = _sqlite_store(tmp_path)
    run_id = MlflowClient(uri).create_run(exp_id).info.run_id
    log = RunLog(uri, run_id)
    log.bytes(b"x", "checkpoints/state.pkl")
    con = sqlite3.connect(tmp_path / "mlflow.db")
    con.execute("ALTER TABLE runs RENAME TO runs_damaged")
    con.commit()
    con.close()
    with pytest.raises(TrackingError) as exc:
        log.download("checkpoints/state.pkl")
    msg = str(exc.value)
    assert "\n" not in msg and run_id in msg and "'checkpoints/state.pkl'" in msg, msg
    assert "runs" in msg  # the cause: no such table


def test_download_through_a_server_that_stops(tmp_path, monkeypatch):
    uri, proc = start_server(tmp_path)
    try:
        client = MlflowClient(uri)
        exp_id = tracking.init_store(uri, "gpsexp", tmp_path)
        run_id = client.create_run(exp_id).info.run_id
        log = RunLog(uri, run_id)
        log.bytes(b"ckpt", "checkpoints/state.pkl")
        assert log.download("checkpoints/state.pkl") == b"ckpt"
        assert log.download("checkpoints/missing.pkl") is None
    finally:
        stop_server(proc)
    monkeypatch.setenv("MLFLOW_HTTP_REQUEST_MAX_RETRIES", "0")  # fail now, not after minutes of backoff
    monkeypatch.setenv("MLFLOW_HTTP_REQUEST_TIMEOUT", "5")
    with pytest.raises(TrackingError) as exc:
        log.download("checkpoints/state.pkl")
    msg = str(exc.value)
    assert "\n" not in msg and run_id in msg and "'checkpoints/state.pkl'" in msg, msg
    assert "127.0.0.1" in msg  # the cause names the unreachable server
    with pytest.raises(TrackingError):  # a missing artifact cannot be told apart from a dead server
        log.download("checkpoints/missing.pkl")


# ---------------------------------------------------------------- store set-up

def test_sqlite_store_is_in_wal_mode(tmp_path):
    _sqlite_store(tmp_path)
    con = sqlite3.connect(tmp_path / "mlflow.db")
    assert con.execute("PRAGMA journal_mode").fetchone()[0].lower() == "wal"
    assert con.execute("SELECT count(*) FROM experiments WHERE name = 'gpsexp'").fetchone()[0] == 1
    con.close()


def test_existing_non_wal_store_is_switched_to_wal(tmp_path):
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    MlflowClient(uri).create_experiment("old")  # an MLflow-made store: rollback journal
    con = sqlite3.connect(tmp_path / "mlflow.db")
    assert con.execute("PRAGMA journal_mode").fetchone()[0].lower() == "delete"
    con.close()
    tracking.init_store(uri, "gpsexp", tmp_path)
    con = sqlite3.connect(tmp_path / "mlflow.db")
    assert con.execute("PRAGMA journal_mode").fetchone()[0].lower() == "wal"
    con.close()


def test_a_store_that_another_process_is_creating_is_waited_for(tmp_path):
    """Another process (here a thread standing in for ``mlflow ui`` or a client opened on the new
    file) is creating the store: it changes for 3 s, then runs MLflow's own migrations.
    init_store must leave it alone until it reaches the schema head (a second migration run on
    a half-made store fails with "table ... already exists" and the like), then use it."""
    import threading

    from mlflow.store.db import utils as dbu

    path = tmp_path / "mlflow.db"
    uri = f"sqlite:///{path}"
    errors, done = [], []
    begun = threading.Event()

    def create():
        try:
            con = sqlite3.connect(path)
            for i in range(12):  # a creator that keeps the store changing for 3 s
                con.execute(f"CREATE TABLE zz_step_{i} (x)")
                con.commit()
                begun.set()
                time.sleep(0.25)
            con.close()
            engine = dbu.create_sqlalchemy_engine(uri)
            try:
                dbu._initialize_tables(engine)
            finally:
                engine.dispose()
            done.append(time.monotonic())
        except Exception as exc:  # pragma: no cover - reported by the assertion below
            errors.append(exc)
            begun.set()

    t = threading.Thread(target=create)
    t.start()
    assert begun.wait(30)
    try:
        exp_id = tracking.init_store(uri, "gpsexp", tmp_path)
        returned = time.monotonic()
    finally:
        t.join(60)
    assert not errors, errors
    assert done and returned >= done[0]  # it waited for the other creator to finish
    assert MlflowClient(uri).get_experiment(exp_id).name == "gpsexp"
    con = sqlite3.connect(path)
    assert con.execute("SELECT version_num FROM alembic_version").fetchone()[0] == dbu._get_latest_schema_revision()
    assert con.execute("PRAGMA journal_mode").fetchone()[0].lower() == "wal"
    con.close()


def test_wait_for_schema_returns_on_a_store_at_the_head_or_one_that_does_not_change(tmp_path):
    from mlflow.store.db import utils as dbu

    uri, _ = _sqlite_store(tmp_path / "new")
    t0 = time.monotonic()
    assert tracking.wait_for_schema(tracking.sqlite_path(uri), quiet_s=5.0) is True
    assert time.monotonic() - t0 < 2.0  # at the head: no waiting
    old = tmp_path / "old.db"  # an old store nobody is migrating (it needs `mlflow db upgrade`)
    con = sqlite3.connect(old)
    con.execute("CREATE TABLE alembic_version (version_num VARCHAR(32) NOT NULL)")
    con.execute("INSERT INTO alembic_version VALUES ('451aebb31d03')")
    con.commit()
    con.close()
    assert dbu._get_latest_schema_revision() != "451aebb31d03"
    t0 = time.monotonic()
    assert tracking.wait_for_schema(old, quiet_s=0.5, wait_s=30.0) is False
    assert 0.4 < time.monotonic() - t0 < 10.0  # returned once it had been quiet for 0.5 s
    t0 = time.monotonic()
    assert tracking.wait_for_schema(tmp_path / "missing.db", quiet_s=5.0) is False
    assert time.monotonic() - t0 < 2.0  # no file: nobody to wait for


def test_new_stores_are_copies_of_an_empty_store_at_the_schema_head(tmp_path, monkeypatch):
    """The first store made with a fresh cache runs MLflow's migrations into the template; later
    stores are copies of it: at MLflow's schema head, independent, with their own experiments."""
    from mlflow.store.db.utils import _get_latest_schema_revision

    monkeypatch.setenv("GPSEXP_CACHE_DIR", str(tmp_path / "cache"))
    uri_a, exp_a = _sqlite_store(tmp_path / "a")
    (tpl,) = (tmp_path / "cache").glob("mlflow-*-empty.db")
    head = _get_latest_schema_revision()
    con = sqlite3.connect(tpl)
    assert con.execute("SELECT version_num FROM alembic_version").fetchone()[0] == head
    assert con.execute("SELECT count(*) FROM experiments").fetchone()[0] == 0
    con.close()
    uri_b, exp_b = _sqlite_store(tmp_path / "b")
    MlflowClient(uri_a).create_run(exp_a)
    tpl.write_bytes(b"not a database")  # a damaged template is rebuilt, never copied
    uri_c, exp_c = _sqlite_store(tmp_path / "c")
    for uri, n_runs in ((uri_a, 1), (uri_b, 0), (uri_c, 0)):
        c = MlflowClient(uri)
        names = sorted(e.name for e in c.search_experiments())
        assert names == ["Default", "gpsexp"], names
        exp = c.get_experiment_by_name("gpsexp")
        assert exp.tags["mlflow.experimentKind"] == "custom_model_development"
        assert len(c.search_runs([exp.experiment_id])) == n_runs
        con = sqlite3.connect(tracking.sqlite_path(uri))
        assert con.execute("SELECT version_num FROM alembic_version").fetchone()[0] == head
        assert con.execute("PRAGMA journal_mode").fetchone()[0].lower() == "wal"
        con.close()
    assert MlflowClient(uri_b).get_experiment(exp_b).artifact_location == (tmp_path / "b" / "mlartifacts").as_uri()
    con = sqlite3.connect(tpl)
    assert con.execute("SELECT version_num FROM alembic_version").fetchone()[0] == head  # rebuilt
    con.close()


def test_experiment_kind_tag_on_new_and_existing_experiments(tmp_path):
    uri, exp_id = _sqlite_store(tmp_path)
    client = MlflowClient(uri)
    assert client.get_experiment(exp_id).tags["mlflow.experimentKind"] == "custom_model_development"
    old_id = client.create_experiment("made-elsewhere")  # no kind tag
    assert "mlflow.experimentKind" not in client.get_experiment(old_id).tags
    assert tracking.init_store(uri, "made-elsewhere", tmp_path) == old_id
    assert client.get_experiment(old_id).tags["mlflow.experimentKind"] == "custom_model_development"
    # a kind chosen by the user is kept
    client.set_experiment_tag(old_id, "mlflow.experimentKind", "finetuning")
    tracking.init_store(uri, "made-elsewhere", tmp_path)
    assert client.get_experiment(old_id).tags["mlflow.experimentKind"] == "finetuning"


def test_experiment_kind_tag_through_a_server(server, tmp_path):
    exp_id = tracking.init_store(server, "kind-check", tmp_path)
    assert MlflowClient(server).get_experiment(exp_id).tags["mlflow.experimentKind"] == "custom_model_development"


def test_ui_command_opens_the_runs_table_in_model_training_view():
    """MLflow 3.18's UI picks GenAI vs model training from the URL's workflowType (else the
    browser's stored choice, default GenAI), not from the experiment's kind tag; the printed page
    must carry it (the browser check is tests/test_ui.py)."""
    page = "/#/experiments/7/runs?workflowType=machine_learning"
    assert tracking.ui_command("sqlite:////tmp/o/mlflow.db", "7") == (
        f"mlflow ui --backend-store-uri sqlite:////tmp/o/mlflow.db, then open http://127.0.0.1:5000{page}")
    assert tracking.ui_command("http://10.0.0.5:8080/", "7") == f"open http://10.0.0.5:8080{page} in a browser"
    assert tracking.ui_url("http://h:1") == "http://h:1/"  # no experiment: the home page


# ---------------------------------------------------------------- retries of locked writes

def _locked_error():
    """What MLflow's SQLAlchemy store raises when SQLite reports a lock (mlflow/store/db/utils.py)."""
    e = sqlalchemy.exc.OperationalError("INSERT INTO metrics ...", {}, sqlite3.OperationalError("database is locked"))
    try:
        raise MlflowException(message=e, error_code=TEMPORARILY_UNAVAILABLE) from e
    except MlflowException as exc:
        return exc


class _FlakyClient:
    """A real MlflowClient whose write methods raise the lock error `fails` times before each
    call that goes through."""

    def __init__(self, client, fails):
        self._client, self.fails, self.calls, self.streak = client, fails, {}, {}

    def __getattr__(self, name):
        real = getattr(self._client, name)
        if name not in ("log_batch", "log_artifact", "log_text", "set_terminated"):
            return real

        def call(*a, **kw):
            self.calls[name] = self.calls.get(name, 0) + 1
            if self.streak.get(name, 0) < self.fails:
                self.streak[name] = self.streak.get(name, 0) + 1
                raise _locked_error()
            self.streak[name] = 0
            return real(*a, **kw)

        return call


def test_locked_writes_are_retried_until_they_succeed(tmp_path, monkeypatch):
    monkeypatch.setattr(tracking, "LOCK_BACKOFF_S", 0.001)
    uri, exp_id = _sqlite_store(tmp_path)
    client = MlflowClient(uri)
    run_id = client.create_run(exp_id).info.run_id
    flaky = _FlakyClient(client, fails=3)
    log = RunLog(uri, run_id, client=flaky)
    log.metrics({"a": 1.0, "b": 2.0}, step=1)
    log.tags({"t": "v"})
    log.text("hello", "notes.txt")
    log.status("FINISHED")
    assert flaky.calls == {"log_batch": 8, "log_text": 4, "set_terminated": 4}
    run = client.get_run(run_id)
    assert run.data.metrics == {"a": 1.0, "b": 2.0} and run.data.tags["t"] == "v"
    assert run.info.status == "FINISHED"
    assert [m.step for m in client.get_metric_history(run_id, "a")] == [1]  # written once


def test_locked_writes_give_up_after_the_retries_and_other_errors_are_not_retried(tmp_path, monkeypatch):
    monkeypatch.setattr(tracking, "LOCK_BACKOFF_S", 0.001)
    monkeypatch.setattr(tracking, "LOCK_BACKOFF_MAX_S", 0.001)
    uri, exp_id = _sqlite_store(tmp_path)
    client = MlflowClient(uri)
    run_id = client.create_run(exp_id).info.run_id
    flaky = _FlakyClient(client, fails=10**6)
    with pytest.raises(MlflowException, match="database is locked"):
        RunLog(uri, run_id, client=flaky).metrics({"a": 1.0}, step=1)
    assert flaky.calls["log_batch"] == tracking.LOCK_RETRIES + 1
    calls = []

    def bad():
        calls.append(1)
        raise MlflowException("RESOURCE_DOES_NOT_EXIST: no such run")

    with pytest.raises(MlflowException, match="no such run"):
        tracking.retry_locked(bad)
    assert calls == [1]


# ---------------------------------------------------------------- many writers at once

N_WORKERS, N_STEPS, N_METRICS = 8, 50, 20


def _writer(uri, run_id, start, out):
    """One worker: N_STEPS batches of N_METRICS metrics into its own run, starting with the others."""
    try:
        log = RunLog(uri, run_id)
        start.wait(120)
        for step in range(1, N_STEPS + 1):
            log.metrics({f"m{j:02d}": 1000.0 * step + j for j in range(N_METRICS)}, step=step)
        log.tags({"writer": "done"})
        log.status("FINISHED")
        out.put((run_id, "ok"))
    except BaseException as exc:  # reported to the test, not lost in a child's stderr
        out.put((run_id, f"{type(exc).__name__}: {exc}"))


def _run_writers(uri, exp_id):
    """N_WORKERS processes (forked from a server that has imported MLflow once) write at the
    same time, each into its own run; returns the run ids."""
    client = MlflowClient(uri)
    run_ids = [client.create_run(exp_id, run_name=f"w{i}").info.run_id for i in range(N_WORKERS)]
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(["mlflow.tracking", "mlflow.entities", "gpsexp.tracking", "sqlalchemy"])
    start, out = ctx.Event(), ctx.Queue()
    procs = [ctx.Process(target=_writer, args=(uri, r, start, out)) for r in run_ids]
    for p in procs:
        p.start()
    start.set()
    results = dict(out.get(timeout=300) for _ in procs)
    for p in procs:
        p.join(60)
    assert results == {r: "ok" for r in run_ids}, results
    assert all(p.exitcode == 0 for p in procs)
    return run_ids


def _check_every_point(client, run_ids):
    for r in run_ids:
        run = client.get_run(r)
        assert run.info.status == "FINISHED" and run.data.tags["writer"] == "done"
        for j in (0, N_METRICS - 1):
            hist = client.get_metric_history(r, f"m{j:02d}")
            assert sorted((m.step, m.value) for m in hist) == [(s, 1000.0 * s + j) for s in range(1, N_STEPS + 1)]
        assert len(run.data.metrics) == N_METRICS


def test_many_processes_write_one_sqlite_store(tmp_path):
    """8 writers at once while a reader (an `mlflow ui`, a report, a polling test) holds a read
    transaction open all along: with a rollback journal the writers would wait for the reader
    (busy timeout) and fail; in WAL mode readers never block the writer."""
    uri, exp_id = _sqlite_store(tmp_path)
    reader = sqlite3.connect(tmp_path / "mlflow.db", isolation_level=None)
    reader.execute("BEGIN")
    assert reader.execute("SELECT count(*) FROM runs").fetchone()[0] == 0
    try:
        run_ids = _run_writers(uri, exp_id)
        assert reader.execute("SELECT count(*) FROM metrics").fetchone()[0] == 0  # its snapshot
    finally:
        reader.execute("COMMIT")
        reader.close()
    con = sqlite3.connect(tmp_path / "mlflow.db")  # count the rows themselves, not through MLflow
    rows = dict(con.execute("SELECT run_uuid, count(*) FROM metrics GROUP BY run_uuid").fetchall())
    distinct = con.execute("SELECT count(*) FROM (SELECT DISTINCT run_uuid, key, step FROM metrics)").fetchone()[0]
    con.close()
    assert rows == {r: N_STEPS * N_METRICS for r in run_ids}
    assert distinct == N_WORKERS * N_STEPS * N_METRICS
    _check_every_point(MlflowClient(uri), run_ids)


def test_many_processes_write_through_a_tracking_server(server, tmp_path):
    exp_id = tracking.init_store(server, "writers", tmp_path)
    run_ids = _run_writers(server, exp_id)
    client = MlflowClient(server)
    total = 0
    for r in run_ids:
        for j in range(N_METRICS):
            total += len(client.get_metric_history(r, f"m{j:02d}"))
    assert total == N_WORKERS * N_STEPS * N_METRICS
    _check_every_point(client, run_ids)


# ---------------------------------------------------------------- numba warm-up

_WARM = "from gpsexp.warmup import warm_up; warm_up()"

_ITERATE = textwrap.dedent("""
    import numpy as np
    from numba.core import event
    from gpsexp.config import compose
    from gpsexp.tasks import make_task, resolve_target
    from omegaconf import OmegaConf

    for prior in ("gmm", "none"):
        cfg = OmegaConf.to_container(compose(["task=reach2d", "prior=" + prior, "samples=3"]), resolve=True)
        task = make_task(cfg["task"])
        algo = resolve_target(cfg["algo"]["_target_"])(task, cfg["algo"], cfg["prior"], cfg["samples"],
                                                       np.random.default_rng(0))
        rec = event.RecordingListener()
        with event.install_listener("numba:compile", rec):
            for _ in range(2):
                algo.iterate()
        names = sorted({e.data["dispatcher"].py_func.__name__ for _, e in rec.buffer})
        print(prior, "compiled:", names)
""")


def test_warm_up_compiles_once_and_covers_every_kernel_of_an_iteration(tmp_path):
    """First process on an empty cache: the note, once. Second: a cache load, silent. A third
    process that runs real lqr iterations (GMM and no prior) compiles nothing: the warm-up
    reached every kernel with the argument types the algorithm uses."""
    env = _env(NUMBA_CACHE_DIR=str(tmp_path / "numba"))
    run = lambda code: subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True,
                                      text=True, timeout=900)
    first = run(_WARM)
    assert first.returncode == 0, first.stderr[-2000:]
    assert first.stdout.count("compiling the LQG kernels (first run only, ~15 s)...") == 1, first.stdout
    second = run(_WARM)
    assert second.returncode == 0, second.stderr[-2000:]
    assert "compiling" not in second.stdout, second.stdout
    third = run(_ITERATE)
    assert third.returncode == 0, third.stderr[-2000:]
    assert "gmm compiled: []" in third.stdout and "none compiled: []" in third.stdout, third.stdout


def test_warm_up_in_process_returns_seconds_and_is_silent_once_loaded():
    from gpsexp.warmup import warm_up

    warm_up(log=lambda m: None)  # compiled or loaded by now
    notes = []
    seconds = warm_up(log=notes.append)
    assert notes == [] and seconds >= 0.0


def test_fluent_uri_leaves_the_process_store_as_it_was(monkeypatch, tmp_path):
    """Logging a model points MLflow's fluent API at the run's store only for that block: the
    environment (which the next launch in the same process reads) is unchanged."""
    import os

    import mlflow

    from gpsexp.tracking import fluent_uri

    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    before = mlflow.get_tracking_uri()
    with fluent_uri(f"sqlite:///{tmp_path / 'a.db'}"):
        assert mlflow.get_tracking_uri().endswith("a.db")
    assert "MLFLOW_TRACKING_URI" not in os.environ and mlflow.get_tracking_uri() == before
    monkeypatch.setenv("MLFLOW_TRACKING_URI", "http://example:5000")
    with fluent_uri(f"sqlite:///{tmp_path / 'b.db'}"):
        pass
    assert os.environ["MLFLOW_TRACKING_URI"] == "http://example:5000"
