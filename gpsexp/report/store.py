"""The MLflow store, read only: is it there, and which experiment."""
from __future__ import annotations

import urllib.parse
import urllib.request
from pathlib import Path

from gpsexp import tracking
from gpsexp.report.common import ReportError


# -- the store, read only ---------------------------------------------------------------------
def _local_path(uri: str) -> Path | None:
    """The local directory of a file store URI (``file:...`` or a plain path), else None."""
    if uri.startswith("file:"):
        return Path(urllib.request.url2pathname(urllib.parse.urlparse(uri).path))
    if "://" not in uri:
        return Path(uri)
    return None


def _what_exists(d: Path) -> str:
    """What in directory d looks like an MLflow store, for error messages."""
    if not d.is_dir():
        return f"{d} does not exist either" if not d.exists() else f"{d} is not a directory"
    found = sorted(p.name for p in d.glob("*.db")) + sorted(
        p.name + "/" for p in d.iterdir() if p.is_dir() and p.name == "mlruns")
    if not found:
        return f"{d} holds no *.db file and no mlruns/ directory"
    hints = []
    for name in found:
        if name.endswith(".db"):
            hints.append(f"--tracking-uri sqlite:///{(d / name).resolve()}")
        else:
            hints.append(f"--tracking-uri {(d / name).resolve()}")
    return f"found in {d}: {', '.join(found)} (e.g. {hints[0]})"


def check_store(uri: str) -> None:
    """ReportError unless uri names an existing MLflow store; never creates anything.

    MlflowClient would create a missing SQLite file (with schema) or file-store directory, so the
    checks run before any client exists: a sqlite file must exist and hold MLflow's tables, a file
    store directory must hold an experiment (``*/meta.yaml``), a server must answer ``/health``."""
    if uri.startswith(("http://", "https://")):
        try:
            tracking.check_reachable(uri)  # a GET of /health: no side effects
        except tracking.TrackingError as exc:
            raise ReportError(str(exc)) from None
        return
    if uri.startswith("sqlite:"):
        if not uri.startswith("sqlite:///") or uri == "sqlite:///:memory:":
            raise ReportError(f"tracking URI {uri}: not a SQLite file; use sqlite:///path/to/mlflow.db")
        path = Path(uri[len("sqlite:///"):])
        if not path.exists():
            raise ReportError(f"no MLflow store at {uri}: {path} does not exist; {_what_exists(path.parent)}")
        if not path.is_file():
            raise ReportError(f"no MLflow store at {uri}: {path} is not a file; {_what_exists(path)}")
        import sqlite3

        try:
            con = sqlite3.connect(f"{path.resolve().as_uri()}?mode=ro", uri=True)
            try:
                tables = {r[0] for r in con.execute("select name from sqlite_master where type='table'")}
            finally:
                con.close()
        except sqlite3.Error as exc:
            raise ReportError(f"no MLflow store at {uri}: {path} is not a SQLite database ({exc})") from None
        if "experiments" not in tables or "runs" not in tables:
            raise ReportError(f"no MLflow store at {uri}: {path} is a SQLite file without MLflow's tables")
        return
    path = _local_path(uri)
    if path is not None:
        if not path.is_dir():
            state = "does not exist" if not path.exists() else "is not a directory"
            raise ReportError(f"no MLflow store at {uri}: {path} {state}; {_what_exists(path.parent)}")
        if not any(path.glob("*/meta.yaml")):
            raise ReportError(f"no MLflow file store at {uri}: {path} holds no experiment (*/meta.yaml); "
                              f"{_what_exists(path)}")
    # other schemes (postgresql, mysql, databricks, ...): left to MLflow


def _client_and_experiment(uri: str, experiment: str):
    from mlflow.tracking import MlflowClient

    try:
        client = MlflowClient(uri)
        exp = client.get_experiment_by_name(experiment)
        if exp is None or exp.lifecycle_stage == "deleted":
            names = sorted(e.name for e in client.search_experiments())
            raise ReportError(f"no experiment {experiment!r} at {uri}; experiments there: "
                              f"{', '.join(names) if names else 'none'}")
    except ReportError:
        raise
    except Exception as exc:  # e.g. MLflow refusing a file store, an old schema
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ReportError(f"cannot read the MLflow store at {uri}: {first}") from None
    return client, exp
