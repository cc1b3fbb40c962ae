"""Kill points for the chaos tests: SIGKILL this process at the n-th arrival at a named point.

Off unless ``$GPSEXP_KILL_AT`` is ``<point>:<n>`` (e.g. ``policy_step:3``); then the n-th call of
``point(<point>)`` in this process kills it with SIGKILL, as the OOM killer would. At
``artifact_write`` (inside an artifact's write, given the open file and its bytes) half the bytes
are written and flushed first, so the kill leaves a torn file behind. The points:
``policy_step`` (the S-step, before the network is trained), ``artifact_write`` (a checkpoint or
any artifact), ``metrics_write`` (an MLflow metrics batch).
"""
from __future__ import annotations

import os
import signal

__all__ = ["point", "ENV"]

ENV = "GPSEXP_KILL_AT"
_seen: dict[str, int] = {}


def point(name: str, file=None, data: bytes | None = None) -> None:
    """Arrive at kill point ``name`` (no-op unless $GPSEXP_KILL_AT names it)."""
    spec = os.environ.get(ENV)
    if not spec:
        return
    where, _, n = spec.partition(":")
    if where != name:
        return
    _seen[name] = _seen.get(name, 0) + 1
    if _seen[name] < int(n or 1):
        return
    if file is not None and data is not None:  # a torn write: half the bytes on disk
        file.write(data[: len(data) // 2])
        file.flush()
        os.fsync(file.fileno())
    os.kill(os.getpid(), signal.SIGKILL)
