"""``hydra/launcher=ray``: every job of a multirun is one Ray task, on a local Ray instance or a
cluster (``hydra.launcher.ray.init.address=ray://head:10001`` or ``auto``); docs/cluster.md.

Ray itself is the only dependency (``pip install 'gpsexp[ray]'``). The config keys follow
hydra-ray-launcher's (``ray.init``: kwargs of ``ray.init``, ``ray.remote``: task options), whose
release pins ``cloudpickle<3`` and so downgrades joblib and cloudpickle. This module is imported
by Hydra's plugin scan at every start (before it is in sys.modules: no ``from __future__ import
annotations`` with dataclasses): it must not import Ray (``_core`` does, at launch).
"""
from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional, Sequence

from hydra.core.config_store import ConfigStore
from hydra.core.utils import JobReturn
from hydra.plugins.launcher import Launcher
from hydra.types import HydraContext, TaskFunction
from omegaconf import DictConfig


@dataclass
class RayConf:
    # kwargs of ray.init(): address null starts a local Ray instance (add num_cpus etc. with
    # +hydra.launcher.ray.init.num_cpus=2); "auto" or "ray://host:10001" joins a cluster
    init: Dict[str, Any] = field(default_factory=lambda: {"address": None})
    # options of each job's task (ray.remote): CPUs it reserves; max_calls 1: a fresh worker
    # process per job (no logging handlers, MLflow or Hydra state left from an earlier job)
    remote: Dict[str, Any] = field(default_factory=lambda: {"num_cpus": 1, "max_calls": 1})


@dataclass
class RayLauncherConf:
    _target_: str = "hydra_plugins.gpsexp_ray_launcher.ray_launcher.RayLauncher"
    ray: RayConf = field(default_factory=RayConf)
    # environment variables of the launching shell set in every job (a cluster's workers do not
    # inherit it); credentials are better in ~/.mlflow/credentials on the nodes (docs/cluster.md)
    env: List[str] = field(default_factory=lambda: ["MLFLOW_TRACKING_URI"])


ConfigStore.instance().store(group="hydra/launcher", name="ray", node=RayLauncherConf, provider="gpsexp")


class RayLauncher(Launcher):
    def __init__(self, ray: DictConfig, env: Optional[List[str]] = None) -> None:
        self.ray_cfg = ray
        self.env = list(env or [])
        self.hydra_context: Optional[HydraContext] = None
        self.task_function: Optional[TaskFunction] = None
        self.config: Optional[DictConfig] = None

    def setup(self, *, hydra_context: HydraContext, task_function: TaskFunction, config: DictConfig) -> None:
        self.hydra_context, self.task_function, self.config = hydra_context, task_function, config

    def launch(self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int) -> Sequence[JobReturn]:
        from ._core import launch

        return launch(self, job_overrides, initial_job_idx)
