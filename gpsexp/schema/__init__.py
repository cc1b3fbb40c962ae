"""The typed configuration: one dataclass per config group, registered with Hydra's ConfigStore.

Every default is written once, in these dataclasses; ``conf/`` holds only what a choice changes
(a task's model and conditions, a preset's values). Hydra itself rejects an unknown key or a value
of the wrong type (with the full key); ``check_tree`` runs the range checks a type cannot say
(``gpsexp.checks``). ``register()`` (``gpsexp.config`` runs it on import) stores

- ``config_schema``: the top level (``Config``, whose ``task`` is a ``TaskConfig``), the first
  entry of ``conf/config.yaml``'s defaults;
- ``algo/<name>``: ``ALGOS``; ``prior/<name>``: ``PRIORS``.

The dataclass modules are plain Python (the math core reads its defaults from them); Hydra is
imported by ``register`` only, OmegaConf by ``configure`` (``gpsexp.schema.build``).

A Python user builds any algorithm from its dataclass and gets the command line's defaults:

    from hydra.utils import instantiate
    algo = instantiate(GPSConfig(alpha=0.1), task=task, prior=GMMPriorConfig(), samples=5, rng=rng)
"""
from __future__ import annotations

from gpsexp.schema.algos import (CEMConfig, CEMNNConfig, EpisodicConfig, GPSConfig, ILQGConfig, LQRConfig,
                                 MDGPSConfig, PILCOConfig, PolicySearchConfig, REPSConfig, REPSPseudoConfig,
                                 RWRConfig, RWRNNConfig)
from gpsexp.schema.fields import check_tree, keys_of, opt, rows
from gpsexp.schema.policy import PolicyConfig
from gpsexp.schema.priors import GMMPriorConfig, NoPriorConfig, PriorConfig, WindowPriorConfig
from gpsexp.schema.tasks import TaskConfig
from gpsexp.schema.top import Config

__all__ = ["Config", "TaskConfig", "PolicyConfig", "PriorConfig", "NoPriorConfig", "GMMPriorConfig",
           "WindowPriorConfig", "LQRConfig", "PolicySearchConfig", "GPSConfig", "MDGPSConfig", "ILQGConfig",
           "EpisodicConfig", "REPSConfig", "REPSPseudoConfig", "RWRConfig", "RWRNNConfig", "CEMConfig",
           "CEMNNConfig", "PILCOConfig", "ALGOS", "PRIORS", "register", "check_tree", "configure", "rows",
           "keys_of", "omegaconf_error", "opt", "schema_of"]

ALGOS = {"lqr": LQRConfig, "gps": GPSConfig, "mdgps": MDGPSConfig, "ilqg": ILQGConfig, "reps": REPSConfig,
         "reps_pseudo": REPSPseudoConfig, "rwr": RWRConfig, "rwr_nn": RWRNNConfig, "cem": CEMConfig,
         "cem_nn": CEMNNConfig, "pilco": PILCOConfig}
PRIORS = {"none": NoPriorConfig, "gmm": GMMPriorConfig, "window": WindowPriorConfig}
GROUPS = {"algo": ALGOS, "prior": PRIORS}


def register() -> None:
    """Store the schema in Hydra's ConfigStore (idempotent)."""
    from hydra.core.config_store import ConfigStore

    cs = ConfigStore.instance()
    cs.store(name="config_schema", node=Config)
    for group, options in GROUPS.items():
        for name, node in options.items():
            cs.store(group=group, name=name, node=node)


def schema_of(group: str, name: str):
    """The dataclass of a group option (``algo``/``prior``), or None."""
    return GROUPS.get(group, {}).get(name)


def configure(schema: type, given=None, prefix: str = "", **overrides):
    """``gpsexp.schema.build.configure``: the config object of ``schema`` from ``given``."""
    from gpsexp.schema.build import configure as _configure

    return _configure(schema, given, prefix, **overrides)


def omegaconf_error(exc: Exception, prefix: str = "") -> str:
    """``gpsexp.schema.build.omegaconf_error``: one line for an OmegaConf error."""
    from gpsexp.schema.build import omegaconf_error as _error

    return _error(exc, prefix)
