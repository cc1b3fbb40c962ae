"""The Hydra context of a launch: multirun or not, parallel or not, the job's label and program name."""
from __future__ import annotations

import json
import os
import sys
from pathlib import Path

from gpsexp.runner.common import SWEEP_FILE, RUN_CONTROL


# -- Hydra context ---------------------------------------------------------------------------
def hydra_cfg():
    try:
        from hydra.core.hydra_config import HydraConfig

        return HydraConfig.get() if HydraConfig.initialized() else None
    except Exception:
        return None


def in_multirun() -> bool:
    """True inside a job of a Hydra multirun (any launcher)."""
    hc = hydra_cfg()
    try:
        from hydra.types import RunMode

        return hc is not None and hc.mode == RunMode.MULTIRUN
    except Exception:
        return False


def in_parallel_multirun() -> bool:
    """True inside a Hydra multirun job whose launcher runs jobs in parallel (joblib, submitit,
    ray) with one CPU per job: then the seeds run serially, one level of parallelism (nested pools
    would run serially anyway). A job given several CPUs of its own (submitit ``cpus_per_task``,
    e.g. a SLURM allocation; ray ``ray.remote.num_cpus``) runs its seeds in parallel."""
    if not in_multirun():
        return False
    try:
        launcher = hydra_cfg().launcher
        if "BasicLauncher" in str(launcher.get("_target_", "")):
            return False
        cpus = launcher.get("cpus_per_task") or ((launcher.get("ray") or {}).get("remote") or {}).get("num_cpus")
        return not (cpus and float(cpus) > 1)
    except Exception:
        return False


def override_key(override: str) -> str:
    return override.split("=", 1)[0].lstrip("+~")


def job_label() -> str:
    """The overrides that tell this job apart from the other jobs of a parallel multirun
    (the swept keys the MultirunSummary callback recorded; else all but run-control keys)."""
    hc = hydra_cfg()
    if hc is None:
        return ""
    overrides = list(hc.overrides.task)
    swept = None
    try:
        swept = json.loads((Path(hc.runtime.output_dir).parent / SWEEP_FILE).read_text())["swept"]
    except Exception:
        pass
    keep = [o for o in overrides if (override_key(o) in swept if swept is not None
                                     else override_key(o) not in RUN_CONTROL)]
    return " ".join(keep)


def prog_name() -> str:
    """How this command was started: ``gpsexp`` (the console script) or ``python -m gpsexp.cli``."""
    return "gpsexp" if os.path.basename(sys.argv[0] or "") == "gpsexp" else "python -m gpsexp.cli"
