"""Console lines for the slow steps of a start: one line, only when a step takes longer than a second.

``with slow_step(log, "building the task and the algorithm"):`` logs the message (at INFO, as
``"<message> ..."``) if the block is still running after ``after`` seconds, and nothing if it
finished sooner, so a fast start stays quiet and a slow one says what it is doing while it does it.
"""
from __future__ import annotations

import contextlib
import threading
import time

__all__ = ["slow_step"]


@contextlib.contextmanager
def slow_step(log, message: str, after: float = 1.0):
    """Log ``message + " ..."`` with ``log.info`` once the block has run ``after`` seconds; yields
    a dict whose "announced" tells whether it did, and "seconds" the block's duration."""
    state = {"announced": False, "seconds": 0.0}

    def announce() -> None:
        state["announced"] = True
        log.info(f"{message} ...")

    timer = threading.Timer(after, announce)
    timer.daemon = True
    t0 = time.perf_counter()
    timer.start()
    try:
        yield state
    finally:
        timer.cancel()
        state["seconds"] = time.perf_counter() - t0
