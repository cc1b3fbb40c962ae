"""Which process holds a parent run: one launch at a time writes into a run's seeds.

A launch tags its parent run ``gpsexp.holder`` = ``host:pid:start`` (``start``: the process's start
time, so a reused pid is not taken for the holder) and refreshes ``gpsexp.heartbeat`` (unix seconds)
every ``HEARTBEAT_S`` from a daemon thread; it clears the holder when it ends. A second launch on
the same parent (``resume=true``) is refused while the holder lives: on this host, while its pid
runs with that start time; on another host, while its heartbeat is younger than ``STALE_S``. A holder
that died (SIGKILL, a lost node) no longer blocks.
"""
from __future__ import annotations

import os
import socket
import threading
import time

from gpsexp.checks import ConfigError
from gpsexp.tracking import retry_locked

__all__ = ["HOLDER_TAG", "HEARTBEAT_TAG", "HEARTBEAT_S", "STALE_S", "me", "alive", "check_free", "Hold"]

HOLDER_TAG = "gpsexp.holder"
HEARTBEAT_TAG = "gpsexp.heartbeat"
HEARTBEAT_S = 30.0
STALE_S = 120.0


def _start_time(pid: int) -> str | None:
    """The process's start time in clock ticks since boot (/proc/<pid>/stat field 22), or None."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            stat = f.read().decode(errors="replace")
    except OSError:
        return None
    return stat.rsplit(")", 1)[1].split()[19]


def me() -> str:
    """This process as a holder: host:pid:start."""
    pid = os.getpid()
    return f"{socket.gethostname()}:{pid}:{_start_time(pid) or 'unknown'}"


def alive(holder: str, heartbeat: str | None, now: float | None = None) -> bool:
    """Whether the process ``holder`` (host:pid:start) still runs: by its pid and start time on this
    host, else by the age of its heartbeat."""
    try:
        host, pid, start = holder.rsplit(":", 2)
        pid = int(pid)
    except ValueError:
        return False
    if host == socket.gethostname() and os.path.isdir("/proc"):
        return _start_time(pid) == start
    try:
        return (time.time() if now is None else now) - float(heartbeat) < STALE_S
    except (TypeError, ValueError):
        return False


def check_free(run) -> None:
    """ConfigError (one line naming the holder) if another live launch holds the parent ``run``."""
    tags = run.data.tags
    holder = tags.get(HOLDER_TAG, "")
    if not holder or holder == me() or not alive(holder, tags.get(HEARTBEAT_TAG)):
        return
    host, pid, _ = holder.rsplit(":", 2)
    beat = tags.get(HEARTBEAT_TAG)
    age = f", heartbeat {time.time() - float(beat):.0f} s ago" if beat else ""
    raise ConfigError(f"parent run {run.info.run_id} is held by another launch (pid {pid} on host {host}{age}); "
                      f"stop that launch first (or wait until it ends), then resume")


class Hold:
    """Hold a parent run while a launch runs: tag it, keep the heartbeat, release on ``release``."""

    def __init__(self, client, run_id: str, heartbeat_s: float = HEARTBEAT_S):
        self.client, self.run_id = client, run_id
        self._stop = threading.Event()
        self._beat()
        retry_locked(client.set_tag, run_id, HOLDER_TAG, me())
        self._thread = threading.Thread(target=self._loop, args=(heartbeat_s,), name="gpsexp-heartbeat", daemon=True)
        self._thread.start()

    def _beat(self) -> None:
        retry_locked(self.client.set_tag, self.run_id, HEARTBEAT_TAG, f"{time.time():.0f}")

    def _loop(self, every: float) -> None:
        while not self._stop.wait(every):
            try:
                self._beat()
            except Exception:  # a busy store: the next beat
                pass

    def release(self) -> None:
        """Stop the heartbeat and clear the holder (best effort: a dead holder does not block)."""
        self._stop.set()
        try:
            retry_locked(self.client.set_tag, self.run_id, HOLDER_TAG, "")
        except Exception:
            pass
