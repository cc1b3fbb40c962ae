"""The chaos check shared by tests/test_reliability.py (3 kill points) and benchmarks/chaos.py (10):
a GPS run on reach2d killed with SIGKILL at a kill point (``gpsexp.faults``), then resumed, against
the same run uninterrupted: every metric of every step (timings aside) and the final checkpoint's
policy and controllers, bit for bit. And ``group_alive``: the processes a launch left behind."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
from mlflow.tracking import MlflowClient

from gpsexp import checkpoint, faults

ITERATIONS = 4


def args(root: Path, iterations: int = ITERATIONS) -> list[str]:
    return [sys.executable, "-m", "gpsexp.cli", "task=reach2d", "samples=3", "algo=gps", "+preset=gps_dual", "seeds=1",
            f"iterations={iterations}", "render_every=0", f"output_root={root}"]


def env(kill_at: str | None = None) -> dict:
    e = {k: v for k, v in os.environ.items() if k not in ("MLFLOW_TRACKING_URI", faults.ENV)}
    if kill_at:
        e[faults.ENV] = kill_at
    return e


def outcome(root: Path, iterations: int = ITERATIONS) -> tuple[dict, dict, str]:
    """(histories {key: [(step, value bits)]} without timings, the final checkpoint, the seed run's
    status) of the launch under ``root``."""
    c = MlflowClient(f"sqlite:///{root / 'mlflow.db'}")
    exp = c.get_experiment_by_name("gpsexp")
    (run,) = [r for r in c.search_runs([exp.experiment_id]) if r.data.tags.get("gpsexp.role") == "seed"]
    rid = run.info.run_id
    hist = {k: sorted((m.step, np.float64(m.value).tobytes()) for m in c.get_metric_history(rid, k))
            for k in run.data.metrics if not k.startswith("time")}
    path = c.download_artifacts(rid, f"checkpoints/iter_{iterations:04d}.ckpt", str(root / "dl"))
    return hist, checkpoint.loads(Path(path).read_bytes()), run.info.status


def reference(root: Path, iterations: int = ITERATIONS) -> tuple[dict, dict, str]:
    p = subprocess.run(args(root, iterations), capture_output=True, text=True, env=env(), timeout=900)
    assert p.returncode == 0, p.stderr[-3000:]
    return outcome(root, iterations)


def kill_and_resume(root: Path, kill_at: str, iterations: int = ITERATIONS) -> tuple[int, dict, dict, str]:
    """(the killed launch's return code, then the resumed launch's outcome)."""
    killed = subprocess.run(args(root, iterations), capture_output=True, text=True, env=env(kill_at), timeout=900)
    p = subprocess.run(args(root, iterations) + ["resume=true"], capture_output=True, text=True, env=env(),
                       timeout=900)
    assert p.returncode == 0, p.stderr[-3000:]
    return (killed.returncode, *outcome(root, iterations))


def same(a: tuple, b: tuple) -> list[str]:
    """What differs between two outcomes (empty: bit-identical)."""
    (ha, ca, sa), (hb, cb, sb) = a, b
    bad = [] if sa == sb == "FINISHED" else [f"status {sa} / {sb}"]
    bad += [f"metric {k}" for k in sorted(set(ha) | set(hb)) if ha.get(k) != hb.get(k)]
    for part in ("policy",):
        for name, arr in (ca.get(part) or {}).items():
            if np.asarray(arr).tobytes() != np.asarray(cb[part][name]).tobytes():
                bad.append(f"checkpoint {part}.{name}")
    for i, (x, y) in enumerate(zip(ca.get("ctrl", []), cb.get("ctrl", []))):
        for name in ("K", "k", "cov"):
            if x[name].tobytes() != y[name].tobytes():
                bad.append(f"checkpoint ctrl[{i}].{name}")
    return bad


def group_alive(pgid: int) -> list[str]:
    """The live (not zombie) processes of process group pgid: 'pid cmd' strings."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
        except OSError:
            continue
        rest = stat.rsplit(")", 1)[1].split()
        state, pgrp = rest[0], int(rest[2])
        if pgrp == pgid and state != "Z":
            out.append(f"{d.name} {stat.split('(', 1)[1].split(')', 1)[0]}")
    return out
