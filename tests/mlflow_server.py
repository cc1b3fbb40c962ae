"""A real ``mlflow server`` on 127.0.0.1 for tests (started in its own session, stopped with it)."""
from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request

import pytest


def clean_env(**extra):
    """This environment without MLFLOW_TRACKING_URI (a test's processes use the store it gives),
    plus extra."""
    env = dict(os.environ)
    env.pop("MLFLOW_TRACKING_URI", None)
    env.update(extra)
    return env


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_server(root):
    port = free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "mlflow", "server", "--backend-store-uri", f"sqlite:///{root / 'server.db'}",
         "--default-artifact-root", str(root / "server_artifacts"), "--host", "127.0.0.1",
         "--port", str(port), "--workers", "1"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True, env=clean_env())
    uri = f"http://127.0.0.1:{port}"
    wait_healthy(uri, proc, 180, "mlflow server")
    return uri, proc


def wait_healthy(uri: str, proc, timeout: float, what: str, log_file=None) -> None:
    """Poll ``uri/health`` until it answers 200; if the process ends or ``timeout`` seconds pass,
    stop it and fail the test (with the end of ``log_file``, if given)."""
    t0 = time.time()
    while True:
        try:
            with urllib.request.urlopen(uri + "/health", timeout=30) as r:
                if r.status == 200:
                    return
        except OSError:
            pass
        if proc.poll() is not None or time.time() - t0 > timeout:
            stop_server(proc)
            pytest.fail(f"{what} did not come up" + (":\n" + log_file.read_text()[-3000:] if log_file else ""))
        time.sleep(0.5)


def stop_server(proc, timeout: float = 20):
    """SIGTERM to the process's session (it was started with start_new_session), SIGKILL after timeout."""
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
