"""Tasks of Appendix B. ``make_task(cfg)`` builds one from its config (``conf/task/*.yaml``)."""
from __future__ import annotations

import importlib
from typing import Any

from gpsexp.tasks.base import ASSETS, Condition, MujocoTask, SimulationError, Task

__all__ = ["make_task", "Task", "MujocoTask", "Condition", "SimulationError", "ASSETS", "resolve_target"]


def resolve_target(path: str) -> Any:
    """Import 'package.module.attr'; ValueError naming the path when it does not exist."""
    mod, _, attr = str(path).rpartition(".")
    try:
        return getattr(importlib.import_module(mod), attr)
    except (ImportError, AttributeError, ValueError):
        raise ValueError(f"cannot import {path!r}") from None


def make_task(cfg) -> Task:
    """Build a task from a mapping: {_target_ (default MujocoTask), model, T, dt, cost, ...}.

    ``model`` is an MJCF file in ``gpsexp/tasks/assets`` or {_target_: builder, **kwargs} whose
    builder returns an MJCF string (procedural models such as the octopus arm).
    """
    try:
        from omegaconf import OmegaConf

        if OmegaConf.is_config(cfg):
            cfg = OmegaConf.to_container(cfg, resolve=True)
    except ImportError:  # pragma: no cover
        pass
    cfg = dict(cfg)
    cls = resolve_target(cfg.pop("_target_", "gpsexp.tasks.base.MujocoTask"))
    model = cfg.get("model")
    if isinstance(model, dict):
        model = dict(model)
        builder = resolve_target(model.pop("_target_"))
        cfg["model"] = builder(**model)
    return cls(**cfg)
