"""The algorithms (``algo=``): each a class built as ``cls(task, algo_cfg, prior_cfg, samples, rng)``."""
from __future__ import annotations

__all__ = ["make_algorithm"]


def make_algorithm(task, resolved: dict, rng):
    """The algorithm of a resolved config on ``task``: its ``algo._target_`` class built with the
    ``algo`` and ``prior`` groups, ``samples`` and the generator ``rng``."""
    from gpsexp.tasks import resolve_target

    cls = resolve_target(resolved["algo"]["_target_"])
    return cls(task, dict(resolved["algo"]), dict(resolved["prior"]), resolved["samples"], rng)
