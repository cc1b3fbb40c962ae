"""Console lines for the slow steps of a start: one line, only when a step takes longer than a second.

``with slow_step(log, "building the task and the algorithm"):`` logs the message (at INFO, as
``"<message> ..."``) if the block is still running after ``after`` seconds, and nothing if it
finished sooner, so a fast start stays quiet and a slow one says what it is doing while it does it.
"""
from __future__ import annotations

import contextlib
import threading
import time

__all__ = ["slow_step", "announce_later"]


class _Announcement:
    """A line logged ``after`` seconds from now unless cancelled first (``cancel`` is thread-safe)."""

    def __init__(self, log, message: str, after: float):
        self.announced = False
        self._log, self._message = log, message
        self._timer = threading.Timer(after, self._fire)
        self._timer.daemon = True
        self._timer.start()

    def _fire(self) -> None:
        self.announced = True
        self._log.info(f"{self._message} ...")

    def cancel(self) -> None:
        self._timer.cancel()


def announce_later(log, message: str, after: float = 1.0) -> _Announcement:
    """``message + " ..."`` logged after ``after`` seconds unless ``cancel()`` comes first: for a
    step that another thread sees end (the launcher: the first line of a worker)."""
    return _Announcement(log, message, after)


@contextlib.contextmanager
def slow_step(log, message: str, after: float = 1.0):
    """Log ``message + " ..."`` with ``log.info`` once the block has run ``after`` seconds; yields
    a dict whose "announced" tells whether it did, and "seconds" the block's duration."""
    state = {"announced": False, "seconds": 0.0}
    t0 = time.perf_counter()
    note = announce_later(log, message, after)
    try:
        yield state
    finally:
        note.cancel()
        state["announced"], state["seconds"] = note.announced, time.perf_counter() - t0
