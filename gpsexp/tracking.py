"""Everything MLflow (design.md section 7).

Store: ``tracking_uri`` from the config, else ``$MLFLOW_TRACKING_URI``, else a SQLite file
``<output_root>/mlflow.db`` with artifacts under ``<output_root>/mlartifacts``. The schema, the
experiment and all runs are created in the launching process before any worker starts, so
several workers writing one SQLite file never race on migrations or experiment creation.
One parent run per launch, one nested child run per seed (tag ``mlflow.parentRunId``).

Many writers: a SQLite store is switched to WAL journal mode (persistent in the file: readers
never block the writer, writers queue), MLflow itself sets ``PRAGMA busy_timeout = 20000`` on
every session (mlflow/store/db/utils.py), and a write that still fails with "database is locked"
(SQLite gives up at once when a read transaction cannot be upgraded) is retried with exponential
backoff by :class:`RunLog` (also through a tracking server whose own store is SQLite).
"""
from __future__ import annotations

from gpsexp import faults
from gpsexp.checks import one_line

import contextlib
import functools
import io
import logging
import os
import random
import sqlite3
import tempfile
import time
import urllib.error
import urllib.parse
import urllib.request
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")

__all__ = ["resolve_uri", "check_reachable", "init_store", "flatten", "RunLog", "StoreInitCallback",
           "ui_command", "TrackingError", "sqlite_path", "enable_wal", "is_locked", "retry_locked",
           "wait_for_schema",
           "EXPERIMENT_KIND_TAG", "EXPERIMENT_KIND", "ui_url", "UI_DEFAULT"]

# The experiment's kind for the MLflow UI. MLflow 3.18's UI no longer routes on it (see ui_url);
# it still marks the experiment as model training (no "experiment type" prompt, older 3.x UIs).
EXPERIMENT_KIND_TAG = "mlflow.experimentKind"
EXPERIMENT_KIND = "custom_model_development"
UI_DEFAULT = "http://127.0.0.1:5000"  # where `mlflow ui` listens unless given --host/--port

LOCK_RETRIES = 12          # attempts after the first for a write that finds the database locked
LOCK_BACKOFF_S = 0.05      # first wait; doubles per attempt (with jitter), capped at LOCK_BACKOFF_MAX_S
LOCK_BACKOFF_MAX_S = 4.0
_LOCKED = "database is locked"
STORE_INIT_WAIT_S = 120.0  # at most this long init_store waits for another process creating the same SQLite store
STORE_QUIET_S = 5.0        # ... or until the store has not changed for this long
STORE_POLL_S = 0.1


class TrackingError(RuntimeError):
    """The tracking store cannot be used (one-line message)."""


def resolve_uri(tracking_uri: str | None, output_root: str | os.PathLike) -> str:
    uri = tracking_uri or os.environ.get("MLFLOW_TRACKING_URI")
    if uri:
        return str(uri)
    root = Path(output_root).resolve()
    return f"sqlite:///{root / 'mlflow.db'}"


def ui_url(base: str, experiment_id: str | None = None) -> str:
    """The MLflow UI page of an experiment's runs table, in its "Model training" view.

    MLflow 3.18's UI takes the experiment kind from its sidebar switch "GenAI / Model training"
    (``workflowType``: the URL's query parameter, else the browser's localStorage, default GenAI),
    not from the experiment's ``mlflow.experimentKind`` tag: ``/#/experiments/<id>`` in a fresh
    browser redirects to the GenAI overview. ``?workflowType=machine_learning`` overrides the
    switch for that page. Without an experiment id: the home page (choose "Model training")."""
    base = base.rstrip("/")
    if experiment_id is None:
        return base + "/"
    return f"{base}/#/experiments/{experiment_id}/runs?workflowType=machine_learning"


def ui_command(uri: str, experiment_id: str | None = None) -> str:
    """How to browse the store: the command that serves the UI (none for a tracking server) and
    the page that opens the experiment's runs table (:func:`ui_url`)."""
    if uri.startswith(("http://", "https://")):
        return f"open {ui_url(uri, experiment_id)} in a browser"
    return f"mlflow ui --backend-store-uri {uri}, then open {ui_url(UI_DEFAULT, experiment_id)}"


def check_reachable(uri: str, timeout: float = 5.0) -> None:
    """Fail fast (TrackingError) when the store cannot be reached or created."""
    if uri.startswith(("http://", "https://")):
        try:
            with urllib.request.urlopen(uri.rstrip("/") + "/health", timeout=timeout) as r:
                if r.status != 200:
                    raise TrackingError(f"tracking URI {uri} answered /health with HTTP {r.status}")
        except (urllib.error.URLError, OSError, ValueError) as exc:
            reason = getattr(exc, "reason", exc)
            raise TrackingError(f"tracking URI {uri} is unreachable ({reason}); start the server or "
                                f"unset MLFLOW_TRACKING_URI to use the local SQLite store") from None
    elif uri.startswith("sqlite:///"):
        path = Path(uri[len("sqlite:///"):])
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise TrackingError(f"tracking URI {uri}: cannot create {path.parent} ({exc})") from None
        if not os.access(path.parent, os.W_OK):
            raise TrackingError(f"tracking URI {uri}: {path.parent} is not writable")
    elif uri.startswith(("file:", "/")) or "://" not in uri:
        path = Path(urllib.parse.urlparse(uri).path if uri.startswith("file:") else uri).expanduser()
        if path.exists() and not path.is_dir():
            raise TrackingError(f"tracking URI {uri}: {path} is a file, not a folder for a file store")
        existing = next((p for p in (path, *path.parents) if p.exists()), None)
        if existing is not None and not os.access(existing, os.W_OK):
            raise TrackingError(f"tracking URI {uri}: {existing} is not writable")
    elif not uri.startswith(("databricks", "postgresql", "mysql", "mssql")):
        raise TrackingError(f"tracking URI {uri!r}: unknown scheme; use sqlite:///path, http(s)://host:port "
                            f"or a path")


def sqlite_path(uri: str) -> Path | None:
    """The database file of a ``sqlite:///path`` URI (None for other stores or in-memory)."""
    if not uri.startswith("sqlite:///"):
        return None
    path = uri[len("sqlite:///"):].split("?", 1)[0]
    return Path(path) if path and path != ":memory:" else None


def enable_wal(path: str | os.PathLike, timeout: float = 30.0) -> str:
    """Switch the SQLite file at path (created if missing) to WAL journal mode; returns the mode.

    WAL is a property of the file: every later connection (each worker's engine) uses it."""
    try:
        con = sqlite3.connect(str(path), timeout=timeout)
        try:
            return str(con.execute("PRAGMA journal_mode=WAL").fetchone()[0]).lower()
        finally:
            con.close()
    except sqlite3.Error as exc:
        raise TrackingError(f"SQLite store {path}: cannot enable WAL journal mode ({exc})") from None


def _cache_dir() -> Path:
    env = os.environ.get("GPSEXP_CACHE_DIR")
    if env:
        return Path(env)
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "gpsexp"


@functools.lru_cache(maxsize=None)
def _schema_head() -> str:
    """The installed MLflow's schema head revision (reading alembic's scripts: about 0.1 s)."""
    from mlflow.store.db import utils as dbu

    return dbu._get_latest_schema_revision()


def _schema_template() -> Path | None:
    """An empty MLflow SQLite database at the schema head of the installed MLflow (tables, no
    experiment), made once per MLflow version in the cache dir; None if it cannot be made.

    Creating a store runs all of MLflow's migrations (about 3 s of CPU, every new output_root
    and every test); copying this file instead takes milliseconds."""
    import mlflow
    from mlflow.store.db import utils as dbu

    head = _schema_head()
    tpl = _cache_dir() / f"mlflow-{mlflow.__version__}-{head}-empty.db"
    if tpl.is_file():
        read = _read_schema(tpl)
        if read is not None and read[0] == head:
            return tpl
        tpl.unlink(missing_ok=True)  # damaged: make it again
    tpl.parent.mkdir(parents=True, exist_ok=True)
    tmp = tpl.with_name(f".{tpl.name}.{os.getpid()}.tmp")
    tmp.unlink(missing_ok=True)
    engine = dbu.create_sqlalchemy_engine(f"sqlite:///{tmp}")
    try:
        dbu._initialize_tables(engine)
        ok = dbu._get_schema_version(engine) == head
    finally:
        engine.dispose()
    if not ok:  # pragma: no cover - MLflow's own migrations did not reach its head
        tmp.unlink(missing_ok=True)
        return None
    os.replace(tmp, tpl)
    return tpl


def _seed_sqlite_store(path: Path) -> bool:
    """Create a new SQLite store at path as a copy of the schema template; False (MLflow then
    creates the schema itself) if the template is unavailable or path appeared meanwhile."""
    import shutil

    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tpl = _schema_template()
        if tpl is None:
            return False
        shutil.copyfile(tpl, tmp)
        os.link(tmp, path)  # atomic: a concurrent launcher's store is never overwritten
        return True
    except Exception:
        return False
    finally:
        tmp.unlink(missing_ok=True)


def init_store(uri: str, experiment: str, output_root: str | os.PathLike) -> str:
    """Create the schema (SQLite, in WAL mode) and the experiment if needed; returns its id.

    A new SQLite store starts as a copy of an empty database at the current schema (made once
    per MLflow version under ``$GPSEXP_CACHE_DIR``, default ``~/.cache/gpsexp``), instead of
    running all of MLflow's migrations again.  An existing SQLite store below the schema head may
    be one that another process is creating right now (``mlflow ui``, or a client opened on the
    new file, runs MLflow's migrations for seconds): it is left alone until it reaches the head
    or stops changing for ``STORE_QUIET_S`` (:func:`wait_for_schema`), because a second
    migration run on it fails in ways that depend on the interleaving (a table or column that
    already exists, a circular dependency while reflecting a half-made table).

    The experiment carries the tag ``mlflow.experimentKind = custom_model_development`` (added to
    an existing experiment that lacks it; a kind the user chose is kept). MLflow 3.18's UI does not
    route on that tag: open the experiment with :func:`ui_url` to land on its runs table."""
    check_reachable(uri)
    path = sqlite_path(uri)
    if path is not None:
        seeded = not path.exists() and _seed_sqlite_store(path)
        if not seeded:  # made by someone else, maybe being made right now
            wait_for_schema(path)
        retry_locked(enable_wal, path)
    return retry_locked(_init_experiment, uri, experiment, output_root)


def _read_schema(path: Path) -> tuple[str | None, int] | None:
    """(MLflow schema revision or None if it has none yet, number of tables) of the SQLite file at
    path, read-only; None if it cannot be read (locked, or not a database)."""
    try:
        con = sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=0.5)
        try:
            tables = con.execute("SELECT count(*) FROM sqlite_master WHERE type = 'table'").fetchone()[0]
            try:
                row = con.execute("SELECT version_num FROM alembic_version").fetchone()
            except sqlite3.OperationalError:  # no such table (yet)
                row = None
        finally:
            con.close()
    except sqlite3.Error:
        return None
    return (row[0] if row else None, tables)


def _schema_state(path: Path) -> tuple:
    """What changes while a store is being migrated: the schema revision, the number of tables,
    and the size and modification time of the file and its WAL; ("busy",) while it is locked."""
    files = []
    for f in (path, path.with_name(path.name + "-wal")):
        try:
            st = f.stat()
            files.append((st.st_size, st.st_mtime_ns))
        except FileNotFoundError:  # (the WAL comes and goes with the connections)
            files.append(None)
    return (_read_schema(path) or ("busy",)) + tuple(files)


def wait_for_schema(path: str | os.PathLike, wait_s: float | None = None, quiet_s: float | None = None) -> bool:
    """Wait until the SQLite store at path is at MLflow's schema head (True), or has not changed
    for quiet_s seconds (default ``STORE_QUIET_S``; an old store that needs ``mlflow db upgrade``,
    or an empty file) or wait_s passed (default ``STORE_INIT_WAIT_S``), or at once if there is
    no file (False: MLflow then does with it what it does with any such store)."""
    path = Path(path)
    wait_s = STORE_INIT_WAIT_S if wait_s is None else wait_s
    quiet_s = STORE_QUIET_S if quiet_s is None else quiet_s
    head = _schema_head()
    start = since = time.monotonic()
    last = None
    while True:
        if not path.exists():  # nobody is creating it (the template copy failed): MLflow will
            return False
        state = _schema_state(path)
        if state[0] == head:
            return True
        now = time.monotonic()
        if state != last:
            last, since = state, now
        elif now - since >= quiet_s:
            return False
        if now - start >= wait_s:
            return False
        time.sleep(STORE_POLL_S)


def _init_experiment(uri: str, experiment: str, output_root: str | os.PathLike) -> str:
    """The experiment's id, created (with its kind tag and, for SQLite, the artifact root under
    output_root) if missing, restored if deleted."""
    from mlflow.tracking import MlflowClient

    client = MlflowClient(uri)  # not mlflow.set_tracking_uri: that would also set $MLFLOW_TRACKING_URI (fluent_uri)
    exp = client.get_experiment_by_name(experiment)
    if exp is None:
        artifact_location = None
        if uri.startswith("sqlite:"):
            artifact_location = (Path(output_root).resolve() / "mlartifacts").as_uri()
        try:
            return client.create_experiment(experiment, artifact_location=artifact_location,
                                            tags={EXPERIMENT_KIND_TAG: EXPERIMENT_KIND})
        except Exception:  # created concurrently by another launcher: use it
            exp = client.get_experiment_by_name(experiment)
            if exp is None:
                raise
    if exp.lifecycle_stage == "deleted":
        client.restore_experiment(exp.experiment_id)
    if EXPERIMENT_KIND_TAG not in exp.tags:
        client.set_experiment_tag(exp.experiment_id, EXPERIMENT_KIND_TAG, EXPERIMENT_KIND)
    return exp.experiment_id


def flatten(cfg, prefix: str = "") -> dict:
    """Flatten a (resolved) config into {"a.b.0.c": value} for MLflow params."""
    if isinstance(cfg, DictConfig) or OmegaConf.is_config(cfg):
        cfg = OmegaConf.to_container(cfg, resolve=True)
    out = {}
    if isinstance(cfg, dict):
        for k, v in cfg.items():
            out.update(flatten(v, f"{prefix}{k}."))
    elif isinstance(cfg, (list, tuple)):
        if all(not isinstance(v, (dict, list, tuple)) for v in cfg):
            out[prefix[:-1]] = str(list(cfg))[:6000]
        else:
            for i, v in enumerate(cfg):
                out.update(flatten(v, f"{prefix}{i}."))
    else:
        out[prefix[:-1]] = "None" if cfg is None else str(cfg)[:6000]
    return out


def is_locked(exc: BaseException) -> bool:
    """True if exc (or an exception it was raised from) is SQLite's "database is locked"."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        if _LOCKED in str(exc).lower():
            return True
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return False


def retry_locked(fn, *args, retries: int | None = None, **kwargs):
    """fn(*args, **kwargs), retried with exponential backoff (jittered) while it fails with
    "database is locked"; any other exception, or the last attempt's, propagates."""
    retries = LOCK_RETRIES if retries is None else retries
    delay = LOCK_BACKOFF_S
    for attempt in range(retries + 1):
        try:
            return fn(*args, **kwargs)
        except Exception as exc:
            if attempt >= retries or not is_locked(exc):
                raise
        time.sleep(delay * (0.5 + random.random()))
        delay = min(2.0 * delay, LOCK_BACKOFF_MAX_S)


class _DropLockedRecords(logging.Filter):
    """MLflow logs a full traceback for every "database is locked" before it raises; RunLog retries
    those writes (and raises if they keep failing), so the tracebacks are noise."""

    def filter(self, record: logging.LogRecord) -> bool:
        try:
            return _LOCKED not in record.getMessage().lower()
        except Exception:  # pragma: no cover - a malformed record: keep it
            return True


def _quiet_lock_logging() -> None:
    log = logging.getLogger("mlflow.store.db.utils")
    if not any(isinstance(f, _DropLockedRecords) for f in log.filters):
        log.addFilter(_DropLockedRecords())


@contextlib.contextmanager
def fluent_uri(uri: str):
    """MLflow's fluent API (``mlflow.start_run``, ``mlflow.pytorch.load_model``) pointed at ``uri``
    for the block, then back: ``mlflow.set_tracking_uri`` also sets $MLFLOW_TRACKING_URI, which
    would send the next launch in the same process to this store."""
    import mlflow

    env, old = os.environ.get("MLFLOW_TRACKING_URI"), mlflow.get_tracking_uri()
    mlflow.set_tracking_uri(uri)
    try:
        yield
    finally:
        mlflow.set_tracking_uri(old)
        if env is None:
            os.environ.pop("MLFLOW_TRACKING_URI", None)
        else:
            os.environ["MLFLOW_TRACKING_URI"] = env


class RunLog:
    """Thin wrapper over MlflowClient for one existing run (usable from any process).

    Every store call is retried while it fails with "database is locked" (many writers on one
    SQLite store); other errors propagate unchanged, except in :meth:`download` (TrackingError)."""

    def __init__(self, uri: str, run_id: str, client=None):
        if client is None:
            from mlflow.tracking import MlflowClient

            client = MlflowClient(uri)
        self.uri, self.run_id = uri, run_id
        self.client = client
        _quiet_lock_logging()

    def _call(self, fn, *args, **kwargs):
        return retry_locked(fn, *args, **kwargs)

    def metrics(self, values: dict, step: int) -> None:
        from mlflow.entities import Metric

        ts = int(time.time() * 1000)  # fixed before any retry: a repeated write is a duplicate, dropped
        ms = [Metric(k, float(v), ts, int(step)) for k, v in values.items() if v is not None]
        for i in range(0, len(ms), 1000):
            faults.point("metrics_write")
            self._call(self.client.log_batch, self.run_id, metrics=ms[i : i + 1000])

    def params(self, values: dict) -> None:
        from mlflow.entities import Param

        existing = self._call(self.client.get_run, self.run_id).data.params
        ps = [Param(k, v) for k, v in values.items() if k not in existing]
        for i in range(0, len(ps), 100):
            self._call(self.client.log_batch, self.run_id, params=ps[i : i + 100])

    def tags(self, values: dict) -> None:
        from mlflow.entities import RunTag

        ts = [RunTag(k, str(v)) for k, v in values.items()]
        for i in range(0, len(ts), 100):
            self._call(self.client.log_batch, self.run_id, tags=ts[i : i + 100])

    def text(self, text: str, artifact_file: str) -> None:
        self._call(self.client.log_text, self.run_id, text, artifact_file)

    def file(self, path: str | os.PathLike, artifact_path: str | None = None) -> None:
        self._call(self.client.log_artifact, self.run_id, str(path), artifact_path)

    def image(self, image, artifact_file: str) -> None:
        self._call(self.client.log_image, self.run_id, image, artifact_file=artifact_file)

    def _local_dir(self) -> Path | None:
        """The run's artifact folder when the artifact store is a local folder (a SQLite or file
        store's default), else None (a tracking server's)."""
        if not hasattr(self, "_local"):
            from urllib.parse import unquote, urlparse

            uri = self._call(self.client.get_run, self.run_id).info.artifact_uri
            p = urlparse(uri)
            self._local = Path(unquote(p.path)) if p.scheme in ("", "file") else None
        return self._local

    def bytes(self, data: bytes, artifact_file: str) -> None:
        """Log raw bytes as an artifact at artifact_file (dir/name). In a local artifact folder the
        file is written whole or not at all (a hidden partial file, then an atomic rename), so a
        kill during the write never leaves a torn artifact; through a server, the upload."""
        sub, _, name = artifact_file.rpartition("/")
        local = self._local_dir()
        if local is not None:
            d = local / sub if sub else local
            d.mkdir(parents=True, exist_ok=True)
            part = d / f".{name}.partial-{os.getpid()}"
            with open(part, "wb") as f:
                faults.point("artifact_write", f, data)
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
            os.replace(part, d / name)
            for stale in d.glob(f".{name}.partial-*"):  # left by a writer killed mid-write
                with contextlib.suppress(OSError):
                    stale.unlink()
            return
        with tempfile.TemporaryDirectory() as tmp:
            p = Path(tmp) / name
            p.write_bytes(data)
            self._call(self.client.log_artifact, self.run_id, str(p), sub or None)

    def delete(self, artifact_file: str) -> None:
        """Remove the artifact at artifact_file (local folder, or the server's artifact store)."""
        local = self._local_dir()
        if local is not None:
            with contextlib.suppress(FileNotFoundError):
                (local / artifact_file).unlink()
            return
        from mlflow.store.artifact.artifact_repository_registry import get_artifact_repository

        uri = self._call(self.client.get_run, self.run_id).info.artifact_uri
        self._call(get_artifact_repository(uri).delete_artifacts, artifact_file)

    def exists(self, artifact_file: str) -> bool:
        """True if the run has a file artifact at artifact_file; TrackingError if the store
        cannot tell (unreachable server, unknown run, unreadable store)."""
        parent = artifact_file.rpartition("/")[0] or None
        try:
            listing = self._call(self.client.list_artifacts, self.run_id, parent)
        except Exception as exc:
            raise TrackingError(f"run {self.run_id}: cannot list artifacts under {parent or '/'!r} "
                                f"({one_line(exc, 400)})") from exc
        return any(a.path == artifact_file and not a.is_dir for a in listing)

    def pytorch_model(self, module, name: str, input_example) -> None:
        """Log a torch module as an MLflow PyTorch model ``name`` of this run (pt2 format; the
        input example fixes the batch size of the exported graph, so pass two rows for any)."""
        import mlflow
        import numpy as np

        example = np.repeat(np.asarray(input_example, dtype=np.float64)[:1], 2, axis=0)
        with fluent_uri(self.uri), mlflow.start_run(run_id=self.run_id):
            mlflow.pytorch.log_model(module, name=name, input_example=example, pip_requirements=["torch"])

    def download(self, artifact_file: str) -> bytes | None:
        """The artifact's bytes, or None if the run has no such artifact.

        Anything else (server down, unknown run, permission, corrupt store) raises TrackingError
        with one line naming the run, the artifact and the cause."""
        with tempfile.TemporaryDirectory() as tmp:
            try:
                local = self._call(self.client.download_artifacts, self.run_id, artifact_file, tmp)
                return Path(local).read_bytes()
            except Exception as exc:
                cause = exc
        # Decide "missing" by listing, not by the error: MLflow reports an unknown run and a
        # missing path with the same error code, and a dead server with anything.
        try:
            present = self.exists(artifact_file)
        except TrackingError:
            present = True  # the store cannot be read: report the download's own cause
        if not present:
            return None
        raise TrackingError(f"run {self.run_id}: cannot download artifact {artifact_file!r} "
                            f"({one_line(cause, 400)})") from cause

    def history(self, key: str) -> dict[int, float]:
        return {m.step: m.value for m in self._call(self.client.get_metric_history, self.run_id, key)}

    def status(self, status: str) -> None:
        """End the run with status (FINISHED, FAILED, KILLED)."""
        self._call(self.client.set_terminated, self.run_id, status)

    def running(self) -> None:
        """Mark the run RUNNING again (resume)."""
        self._call(self.client.update_run, self.run_id, status="RUNNING")


def csv_text(rows: list[dict]) -> str:
    """rows (list of flat dicts) -> CSV text with the union of keys as header."""
    import csv

    keys: list[str] = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=keys)
    w.writeheader()
    w.writerows(rows)
    return buf.getvalue()


try:
    from hydra.experimental.callback import Callback as _Callback
except ImportError:  # pragma: no cover
    _Callback = object


class StoreInitCallback(_Callback):
    """Hydra callback: before a multirun launches its jobs, create the store and experiment in the
    launcher process so that parallel jobs never race on a cold SQLite schema."""

    def on_multirun_start(self, config: DictConfig, **kwargs) -> None:
        uri = resolve_uri(config.get("tracking_uri"), config.get("output_root", "outputs"))
        init_store(uri, config.get("experiment", "gpsexp"), config.get("output_root", "outputs"))
