"""Tasks of Appendix B. ``make_task(cfg)`` builds one from its config (``conf/task/*.yaml``)."""
from __future__ import annotations

import importlib
from typing import Any

from gpsexp.tasks.base import ASSETS, Condition, MujocoTask, SimulationError, Task

__all__ = ["make_task", "build", "Task", "MujocoTask", "Condition", "SimulationError", "ASSETS", "resolve_target"]


def resolve_target(path: str) -> Any:
    """Import 'package.module.attr'; ValueError naming the path when it does not exist."""
    mod, _, attr = str(path).rpartition(".")
    try:
        return getattr(importlib.import_module(mod), attr)
    except (ImportError, AttributeError, ValueError):
        raise ValueError(f"cannot import {path!r}") from None


def build(cfg, **kwargs):
    """``hydra.utils.instantiate(cfg, **kwargs)``, with the error the built object's constructor
    raised (a one-line ValueError) instead of Hydra's wrapper around it."""
    from hydra.errors import InstantiationException
    from hydra.utils import instantiate

    try:
        return instantiate(cfg, **kwargs)
    except InstantiationException as exc:
        cause = exc.__cause__
        if isinstance(cause, (ValueError, TypeError)):
            raise cause from None
        target = cfg.get("_target_") if hasattr(cfg, "get") else getattr(cfg, "_target_", None)
        raise ValueError(f"cannot build {target!r}: {str(exc).strip().splitlines()[0]}") from None


def make_task(cfg) -> Task:
    """Build a task from its config (``conf/task/*.yaml``; a dict, DictConfig or
    ``schema.TaskConfig``): the schema's defaults filled in and checked, then
    ``hydra.utils.instantiate`` from ``_target_`` (default ``MujocoTask``). A ``model`` of the form
    {_target_: builder, **kwargs} is built first (procedural models such as the octopus arm: the
    builder returns an MJCF string)."""
    from gpsexp.schema import TaskConfig, configure

    if isinstance(cfg, TaskConfig):
        spec = cfg
    else:
        try:
            from omegaconf import OmegaConf

            if OmegaConf.is_config(cfg):
                cfg = OmegaConf.to_container(cfg, resolve=True)
        except ImportError:  # pragma: no cover
            pass
        spec = configure(TaskConfig, cfg, "task.")
    return build(spec, _convert_="all")
