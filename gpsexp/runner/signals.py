"""Signals and interruption: Ctrl-C and SIGTERM stop the workers, mark the runs KILLED and print the resume command."""
from __future__ import annotations

import os
import signal
import threading
import time
from typing import TYPE_CHECKING

from gpsexp.runner.common import TERMINAL, log
from gpsexp.runner.resume import resume_hint

if TYPE_CHECKING:  # pragma: no cover
    from gpsexp.runner.launch import Launch


def exit_with_parent(parent_pid: int | None = None, poll_s: float = 0.5) -> threading.Thread | None:
    """End this process within ``poll_s`` of its parent's death, by any signal (SIGKILL included):
    a daemon thread watches the parent pid (a dead parent's children are re-parented, so
    ``os.getppid()`` changes) and then kills this process with SIGKILL, as the parent's own
    death would have. Used by the seed workers and the log manager, which otherwise outlive a
    launcher killed by the OOM killer or a scheduler's hard limit. ``parent_pid``: the process to
    outlive no longer (default: the current parent). None when it is gone already."""
    parent = os.getppid() if parent_pid is None else int(parent_pid)
    if os.getppid() != parent:
        os.kill(os.getpid(), signal.SIGKILL)

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(poll_s)
        os.kill(os.getpid(), signal.SIGKILL)

    t = threading.Thread(target=watch, name="gpsexp-exit-with-parent", daemon=True)
    t.start()
    return t


def ignore_interrupts(parent_pid: int | None = None) -> None:
    """In the log-queue manager process: SIGINT and SIGTERM (sent to the whole process group) are
    left to the launching process, which stops the workers and then the manager; the manager ends
    with the launcher (``exit_with_parent``) when the launcher dies without stopping it."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    exit_with_parent(parent_pid)


def interrupted(launch: Launch, what: str = "interrupted") -> None:
    """Ctrl-C / SIGTERM: parent and every unfinished seed run KILLED, one line with the resume command."""
    try:
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # a second Ctrl-C or SIGTERM must not cut this short
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
    except ValueError:  # not the main thread
        pass
    if launch.parent_id is None:
        log.warning(f"{what} before any run was created")
        return
    client, killed = launch.client, []
    for s, rid in sorted(launch.children.items()):
        try:
            if client.get_run(rid).info.status not in TERMINAL:
                client.set_terminated(rid, "KILLED")
                killed.append(s)
        except Exception:
            pass
    try:
        client.set_terminated(launch.parent_id, "KILLED")
    except Exception:
        pass
    log.warning(f"{what}: parent run {launch.parent_id} and seed runs {killed or 'none'} marked KILLED; "
                f"{resume_hint(launch.parent_id)}")


class Terminated(KeyboardInterrupt):
    """SIGTERM (``kill``, a cluster scheduler's pre-emption or time limit), handled like Ctrl-C."""


def _stop_workers() -> None:
    """SIGTERM to this launch's loky workers: sent to the launching process alone (``kill <pid>``),
    joblib's abort would otherwise wait for a worker's whole seed run; a worker dies on SIGTERM,
    as it does when the signal goes to the process group."""
    try:
        from joblib.externals.loky import reusable_executor

        executor = reusable_executor._executor
        for proc in list((getattr(executor, "_processes", None) or {}).values()):
            os.kill(proc.pid, signal.SIGTERM)
    except Exception:  # no executor, or it is gone already
        pass


def _raise_terminated(signum, frame) -> None:
    _stop_workers()
    raise Terminated()


def on_sigterm() -> None:
    """SIGTERM -> Terminated in this (main) thread; elsewhere the default is kept."""
    try:
        signal.signal(signal.SIGTERM, _raise_terminated)
    except ValueError:  # not the main thread
        pass
