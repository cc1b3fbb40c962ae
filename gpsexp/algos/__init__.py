"""The algorithms (``algo=``): each a class built from its config (``gpsexp.schema.algos``) by
``hydra.utils.instantiate``."""
from __future__ import annotations

__all__ = ["make_algorithm"]


def make_algorithm(task, resolved, rng):
    """The algorithm of a composed config on ``task``: its ``algo`` group built with
    ``hydra.utils.instantiate`` from ``algo._target_``, given the ``prior`` group, ``samples`` and
    the generator ``rng``."""
    from gpsexp.tasks import build

    return build(resolved["algo"], task=task, prior=resolved["prior"], samples=resolved["samples"], rng=rng,
                 _recursive_=False)
