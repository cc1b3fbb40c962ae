"""The Ray side of the launcher (imported at launch only: Hydra's plugin scan skips ``_`` modules)."""
from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Any, Sequence

from hydra.core.hydra_config import HydraConfig
from hydra.core.singleton import Singleton
from hydra.core.utils import JobReturn, configure_log, filter_overrides, run_job, setup_globals
from omegaconf import OmegaConf, open_dict

log = logging.getLogger(__name__)


def _job(hydra_context, sweep_config, task_function, singletons: dict[Any, Any]) -> JobReturn:
    """One job, in a Ray worker: Hydra's global state as in the launcher, then the job itself
    (its own output directory, logging, callbacks on_job_start/end)."""
    setup_globals()
    Singleton.set_state(singletons)
    HydraConfig.instance().set_config(sweep_config)
    return run_job(hydra_context=hydra_context, task_function=task_function, config=sweep_config,
                   job_dir_key="hydra.sweep.dir", job_subdir_key="hydra.sweep.subdir")


def _ray():
    try:
        import ray
    except ImportError:
        raise ImportError("hydra/launcher=ray needs Ray: pip install 'gpsexp[ray]'") from None
    return ray


def launch(launcher, job_overrides: Sequence[Sequence[str]], initial_job_idx: int) -> list[JobReturn]:
    ray = _ray()
    setup_globals()
    config = launcher.config
    configure_log(config.hydra.hydra_logging, config.hydra.verbose)
    # absolute, resolved once here: a worker's cwd (or clock, for ${now:}) is not the launcher's
    sweep_dir = Path(str(config.hydra.sweep.dir)).absolute()
    sweep_dir.mkdir(parents=True, exist_ok=True)
    init = OmegaConf.to_container(launcher.ray_cfg.init, resolve=True) or {}
    remote = OmegaConf.to_container(launcher.ray_cfg.remote, resolve=True) or {}
    env = {k: os.environ[k] for k in launcher.env if k in os.environ}
    if env:
        runtime_env = dict(remote.get("runtime_env") or {})
        runtime_env["env_vars"] = {**env, **(runtime_env.get("env_vars") or {})}
        remote["runtime_env"] = runtime_env
    started = not ray.is_initialized()
    if started:
        ray.init(**init)
    log.info(f"Ray launcher: {len(job_overrides)} jobs on {ray.get_runtime_context().gcs_address}, "
             f"sweep dir {sweep_dir}")
    try:
        task = ray.remote(**remote)(_job) if remote else ray.remote(_job)
        refs = []
        for idx, overrides in enumerate(job_overrides, initial_job_idx):
            log.info(f"\t#{idx} : {' '.join(filter_overrides(overrides))}")
            sweep_config = launcher.hydra_context.config_loader.load_sweep_config(config, list(overrides))
            with open_dict(sweep_config):
                sweep_config.hydra.job.id = f"ray_{idx}"
                sweep_config.hydra.job.num = idx
                sweep_config.hydra.sweep.dir = str(sweep_dir)
            refs.append(task.remote(launcher.hydra_context, sweep_config, launcher.task_function,
                                    Singleton.get_state()))
        return list(ray.get(refs))
    finally:
        if started:
            ray.shutdown()
