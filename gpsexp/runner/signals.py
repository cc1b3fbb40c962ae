"""Signals and interruption: Ctrl-C and SIGTERM stop the workers, mark the runs KILLED and print the resume command."""
from __future__ import annotations

import os
import signal
from typing import TYPE_CHECKING

from gpsexp.runner.common import TERMINAL, log
from gpsexp.runner.resume import resume_hint

if TYPE_CHECKING:  # pragma: no cover
    from gpsexp.runner.launch import Launch


def ignore_interrupts() -> None:
    """In the log-queue manager process: SIGINT and SIGTERM (sent to the whole process group) are
    left to the launching process, which stops the workers and then the manager."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)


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
