"""Everything MLflow (design.md section 7).

Store: ``tracking_uri`` from the config, else ``$MLFLOW_TRACKING_URI``, else a SQLite file
``<output_root>/mlflow.db`` with artifacts under ``<output_root>/mlartifacts``. The schema, the
experiment and all runs are created in the launching process before any worker starts, so
several workers writing one SQLite file never race on migrations or experiment creation.
One parent run per launch, one nested child run per seed (tag ``mlflow.parentRunId``).
"""
from __future__ import annotations

import io
import os
import tempfile
import urllib.error
import urllib.request
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")

__all__ = ["resolve_uri", "check_reachable", "init_store", "flatten", "RunLog", "StoreInitCallback",
           "ui_command", "TrackingError"]


class TrackingError(RuntimeError):
    """The tracking store cannot be used (one-line message)."""


def resolve_uri(tracking_uri: str | None, output_root: str | os.PathLike) -> str:
    uri = tracking_uri or os.environ.get("MLFLOW_TRACKING_URI")
    if uri:
        return str(uri)
    root = Path(output_root).resolve()
    return f"sqlite:///{root / 'mlflow.db'}"


def ui_command(uri: str) -> str:
    if uri.startswith("sqlite:"):
        return f"mlflow ui --backend-store-uri {uri}"
    if uri.startswith(("http://", "https://")):
        return f"open {uri} in a browser"
    return f"mlflow ui --backend-store-uri {uri}"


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
        pass
    elif not uri.startswith(("databricks", "postgresql", "mysql", "mssql")):
        raise TrackingError(f"tracking URI {uri!r}: unknown scheme; use sqlite:///path, http(s)://host:port "
                            f"or a path")


def init_store(uri: str, experiment: str, output_root: str | os.PathLike) -> str:
    """Create the schema (SQLite) and the experiment if needed; returns the experiment id."""
    import mlflow
    from mlflow.tracking import MlflowClient

    check_reachable(uri)
    mlflow.set_tracking_uri(uri)
    client = MlflowClient(uri)
    exp = client.get_experiment_by_name(experiment)
    if exp is not None:
        if exp.lifecycle_stage == "deleted":
            client.restore_experiment(exp.experiment_id)
        return exp.experiment_id
    artifact_location = None
    if uri.startswith("sqlite:"):
        artifact_location = (Path(output_root).resolve() / "mlartifacts").as_uri()
    try:
        return client.create_experiment(experiment, artifact_location=artifact_location)
    except Exception:  # created concurrently by another launcher: use it
        exp = client.get_experiment_by_name(experiment)
        if exp is None:
            raise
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


class RunLog:
    """Thin wrapper over MlflowClient for one existing run (usable from any process)."""

    def __init__(self, uri: str, run_id: str):
        from mlflow.tracking import MlflowClient

        self.uri, self.run_id = uri, run_id
        self.client = MlflowClient(uri)

    def metrics(self, values: dict, step: int) -> None:
        import time

        from mlflow.entities import Metric

        ts = int(time.time() * 1000)
        ms = [Metric(k, float(v), ts, int(step)) for k, v in values.items() if v is not None]
        self.client.log_batch(self.run_id, metrics=ms)

    def params(self, values: dict) -> None:
        from mlflow.entities import Param

        existing = self.client.get_run(self.run_id).data.params
        ps = [Param(k, v) for k, v in values.items() if k not in existing]
        for i in range(0, len(ps), 100):
            self.client.log_batch(self.run_id, params=ps[i : i + 100])

    def tags(self, values: dict) -> None:
        for k, v in values.items():
            self.client.set_tag(self.run_id, k, str(v))

    def text(self, text: str, artifact_file: str) -> None:
        self.client.log_text(self.run_id, text, artifact_file)

    def file(self, path: str | os.PathLike, artifact_path: str | None = None) -> None:
        self.client.log_artifact(self.run_id, str(path), artifact_path)

    def image(self, image, artifact_file: str) -> None:
        self.client.log_image(self.run_id, image, artifact_file=artifact_file)

    def bytes(self, data: bytes, artifact_file: str) -> None:
        """Log raw bytes as an artifact at artifact_file (dir/name)."""
        sub, _, name = artifact_file.rpartition("/")
        with tempfile.TemporaryDirectory() as tmp:
            p = Path(tmp) / name
            p.write_bytes(data)
            self.client.log_artifact(self.run_id, str(p), sub or None)

    def pytorch_model(self, module, name: str, input_example) -> None:
        """Log a torch module as an MLflow PyTorch model ``name`` of this run (pt2 format; the
        input example fixes the batch size of the exported graph, so pass two rows for any)."""
        import mlflow
        import numpy as np

        example = np.repeat(np.asarray(input_example, dtype=np.float64)[:1], 2, axis=0)
        mlflow.set_tracking_uri(self.uri)
        with mlflow.start_run(run_id=self.run_id):
            mlflow.pytorch.log_model(module, name=name, input_example=example, pip_requirements=["torch"])

    def download(self, artifact_file: str) -> bytes | None:
        """The artifact's bytes, or None if it does not exist."""
        with tempfile.TemporaryDirectory() as tmp:
            try:
                local = self.client.download_artifacts(self.run_id, artifact_file, tmp)
            except Exception:
                return None
            p = Path(local)
            return p.read_bytes() if p.is_file() else None

    def history(self, key: str) -> dict[int, float]:
        return {m.step: m.value for m in self.client.get_metric_history(self.run_id, key)}

    def status(self, status: str) -> None:
        self.client.set_terminated(self.run_id, status)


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
