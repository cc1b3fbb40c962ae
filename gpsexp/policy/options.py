"""The network policy's options (``gpsexp.schema.PolicyConfig``, under algo.policy or algo.network)
turned into what the code calls: the network (``make_network``) and the keyword arguments of
``train_policy`` (``train_kwargs``). The options themselves, their defaults and their checks live in
the schema; this module loads without torch until a network is made.
"""
from __future__ import annotations

from gpsexp.schema.policy import ACTIVATIONS, NORMALIZATIONS, OPTIMIZERS, TRAIN_DTYPES, PolicyConfig

__all__ = ["ACTIVATIONS", "OPTIMIZERS", "TRAIN_DTYPES", "NORMALIZATIONS", "make_network", "train_kwargs"]


def make_network(p: PolicyConfig, dO: int, dU: int, seed: int, horizon: int | None = None):
    """The ``GaussianMLP`` of options ``p`` for dO observations and dU actions, its weights drawn
    from ``seed``; with ``p.clock`` its inputs are the observations and 2 p.clock clock features of
    a horizon of ``horizon`` steps (``gpsexp.policy.clock``)."""
    from gpsexp.policy.mlp import GaussianMLP

    n = int(p.clock)
    return GaussianMLP(dO + 2 * n, dU, hidden=tuple(p.hidden), activation=p.activation, init_std=p.init_std,
                       seed=seed, clock=n, horizon=horizon)


def train_kwargs(p: PolicyConfig, first: bool) -> dict:
    """train_policy's keyword arguments of options ``p`` (``first``: the first update's budget:
    LBFGS ``init_iterations`` / ``iterations`` or Adam ``init_steps`` / ``steps``)."""
    if p.optimizer == "adam":
        budget = p.init_steps if first else p.steps
    else:
        budget = p.init_iterations if first else p.iterations
    return {"iterations": budget, "optimizer": p.optimizer, "lr": p.lr, "weight_decay": p.weight_decay,
            "batch_size": p.batch_size, "tolerance": p.tolerance, "history": p.history,
            "train_dtype": p.train_dtype, "refit_normalization": p.normalization == "refit"}
