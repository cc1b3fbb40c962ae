"""Launching seeds: validate, open the runs, run the seeds in joblib workers, finish the launch."""
from __future__ import annotations

import logging
import logging.handlers
import os
from dataclasses import dataclass, field

import numpy as np
from omegaconf import DictConfig, OmegaConf

from gpsexp import provenance, tracking, watch
from gpsexp.console import announce_later, slow_step
from gpsexp.config import ConfigError, validate
from gpsexp.algos import make_algorithm
from gpsexp.tasks import make_task
from gpsexp.runner import holder
from gpsexp.runner.common import SeedResult, log
from gpsexp.runner.context import in_parallel_multirun, job_label
from gpsexp.runner.resume import child_runs, find_resumable, config_hash, config_hashes
from gpsexp.runner.seed import warm_up_kernels, run_seed
from gpsexp.runner.signals import Terminated, exit_with_parent, ignore_interrupts, interrupted, on_sigterm
from gpsexp.runner.summary import (
    ToLogger, aggregate_parent, seed_curve, ensure_console, final_stats, print_summary,
    write_job_result,
)


def _open_runs(client, uri: str, exp_id: str, resolved: dict, seeds: list[int], parent, launch: Launch) -> None:
    """Create (or, resuming, reuse) the parent run and one child run per seed, with tags, params
    and the resolved config; all in this process, before any worker starts. Fills in
    launch.parent_id, launch.children ({seed: child run id}) and launch.existed as it goes."""
    tags = {"task": resolved["task"]["name"], "algo": resolved["algo"]["name"],
            "prior": resolved["prior"]["name"], "samples": str(resolved["samples"]),
            "git_commit": provenance.git_commit(), "gpsexp.config_hash": config_hash(resolved),
            **{f"env.{k}": v for k, v in provenance.library_versions().items()},
            **{str(k): str(v) for k, v in (resolved.get("tags") or {}).items()}}
    if parent is None:
        name = f"{tags['task']}-{tags['algo']}-{tags['prior']}-n{resolved['samples']}"
        parent = client.create_run(exp_id, run_name=name, tags={**tags, "gpsexp.role": "parent"})
    else:
        launch.children.update(child_runs(client, exp_id, parent.info.run_id))
        client.update_run(parent.info.run_id, status="RUNNING")
    children = launch.children
    launch.existed = set(children)
    parent_id = launch.parent_id = parent.info.run_id
    params = tracking.flatten(resolved)
    plog = tracking.RunLog(uri, parent_id)
    plog.params(params)
    plog.text(OmegaConf.to_yaml(OmegaConf.create(resolved)), "config.yaml")
    for s in seeds:
        if s in children:
            continue
        r = client.create_run(exp_id, run_name=f"seed{s}", tags={
            **tags, "seed": str(s), "gpsexp.role": "seed", "mlflow.parentRunId": parent_id})
        children[s] = r.info.run_id
        clog = tracking.RunLog(uri, children[s])
        clog.params({**params, "seed": str(s)})
        clog.text(OmegaConf.to_yaml(OmegaConf.create({**resolved, "seed": s})), "config.yaml")


def _launch(args: list[tuple], n_jobs: int, label: str = "") -> list[SeedResult]:
    """Run the seeds: in this process (n_jobs 1) or in loky workers whose log records come back
    through a queue to this process's handlers (console, Hydra's gpsexp.log)."""
    with slow_step(log, "warming up the numba kernels"):
        warm_up_kernels()
    if n_jobs <= 1:
        return [run_seed(*a, None, label) for a in args]
    import multiprocessing
    from multiprocessing.managers import SyncManager

    from joblib import Parallel, delayed

    manager = SyncManager(ctx=multiprocessing.get_context("fork"))
    manager.start(ignore_interrupts, (os.getpid(),))  # Ctrl-C and SIGTERM are the launcher's business
    try:
        queue = manager.Queue()
        starting = announce_later(log, f"starting {n_jobs} seed workers")  # until a worker speaks
        listener = logging.handlers.QueueListener(queue, ToLogger(starting.cancel))
        listener.start()
        try:
            launcher = os.getpid()  # the workers end with it, whatever kills it
            return list(Parallel(n_jobs=n_jobs, backend="loky")(delayed(run_seed)(*a, queue, label, launcher)
                                                                for a in args))
        finally:
            starting.cancel()
            listener.stop()
    finally:
        manager.shutdown()


def _build_check(resolved: dict):
    """Build task and algorithm once: a bad task/algo/prior config fails before any run exists."""
    try:
        task = make_task(resolved["task"])
        make_algorithm(task, resolved, np.random.default_rng(0))
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"task/algo/prior config: {exc}") from None
    return task


@dataclass
class Launch:
    """What a launch has opened so far (filled in as it goes, so Ctrl-C can close it)."""

    resolved: dict
    task: object = None
    uri: str = ""
    client: object = None
    seeds: list = field(default_factory=list)
    parent_id: str | None = None
    children: dict = field(default_factory=dict)  # seed -> child run id
    existed: set = field(default_factory=set)     # seeds whose child run existed before (resume)
    skipped: bool = False                         # resume found this config FINISHED: nothing runs
    experiment_id: str | None = None
    hold: object = None                           # holder.Hold of the parent run while this launch runs


def _open(cfg: DictConfig, launch: Launch) -> None:
    """Validate, build-check, init the store, find the run to resume, open parent and children."""
    from mlflow.tracking import MlflowClient

    validate(cfg)
    resolved = launch.resolved = OmegaConf.to_container(cfg, resolve=True)
    resolved.pop("hydra", None)
    with slow_step(log, "building the task and the algorithm"):
        launch.task = _build_check(resolved)
    launch.uri = tracking.resolve_uri(resolved.get("tracking_uri"), resolved["output_root"])
    with slow_step(log, f"opening the MLflow store {launch.uri}"):
        exp_id = launch.experiment_id = tracking.init_store(launch.uri, resolved["experiment"], resolved["output_root"])
    client = launch.client = MlflowClient(launch.uri)
    launch.seeds = [resolved["seed"] + i for i in range(resolved["seeds"])]
    resume = resolved.get("resume", False) not in (False, None, "false")
    parent = find_resumable(client, exp_id, resolved["resume"], config_hashes(resolved)) if resume else None
    if resume and parent is None:
        log.info("resume: no earlier run of this config found; starting a new one")
    if parent is not None and parent.info.status != "FINISHED":
        holder.check_free(parent)  # one launch at a time writes into a run's seeds
    if parent is not None and parent.info.status == "FINISHED":
        launch.parent_id = parent.info.run_id
        launch.children.update(child_runs(client, exp_id, parent.info.run_id))
        launch.skipped = True
        log.info(f"resume: parent run {parent.info.run_id} of this config has finished; nothing to do "
                 f"(without resume=true a new launch starts)")
        return
    _open_runs(client, launch.uri, exp_id, resolved, launch.seeds, parent, launch)
    launch.hold = holder.Hold(client, launch.parent_id)


def objective_metric(task, which: str = "task") -> str:
    """The logged metric a tuning sweep's ``objective`` reads (config ``objective``): "task", the
    task metric of the samples (``task.metric_name``); "policy", the noise-free policy's on the
    held-out conditions where the task has them (``test_<metric>``), else on the training ones
    (``policy_<metric>``): what Figure 2 plots, for the algorithms that train a policy."""
    from gpsexp.config import objective_key

    return objective_key(task.metric_name, which, bool(task.test_conditions))


def _label_metric(results: list[SeedResult], task, which: str = "task") -> None:
    """Each seed result names the metric ``objective`` reads and its goal (the task's)."""
    for r in results:
        r.metric, r.goal = objective_metric(task, which), task.metric_goal


def _finish(launch: Launch, results: list[SeedResult], todo: list[int]) -> list[SeedResult]:
    """Aggregate the finished seeds on the parent, close it, print the summary."""
    client, seeds, children = launch.client, launch.seeds, launch.children
    curves = aggregate_parent(client, launch.uri, launch.parent_id, seeds, children)
    for s in (s for s in seeds if s not in todo):  # finished in an earlier launch: their curves
        results.append(SeedResult(s, children[s], "FINISHED", [curves[s][k] for k in sorted(curves.get(s, {}))]))
    results.sort(key=lambda r: r.seed)
    status = _status(results)
    client.set_terminated(launch.parent_id, status)
    metric = launch.task.metric_name
    _label_metric(results, launch.task, launch.resolved.get("objective") or "task")
    task = launch.task
    print_summary(results, metric, task.metric_goal, launch.uri, launch.parent_id, launch.experiment_id,
                   watch.settings(task, launch.resolved))
    write_job_result(launch.resolved, results, metric, launch.parent_id, status)
    return results


def finished_earlier(launch: Launch) -> list[SeedResult]:
    """A launch that finished before (resume=true): its seeds' results, read back from MLflow."""
    results = []
    for s, rid in sorted(launch.children.items()):
        curve = seed_curve(launch.client, rid)
        results.append(SeedResult(s, rid, launch.client.get_run(rid).info.status, [curve[k] for k in sorted(curve)]))
    _label_metric(results, launch.task, launch.resolved.get("objective") or "task")
    write_job_result(launch.resolved, results, launch.task.metric_name, launch.parent_id, _status(results))
    return results


def _status(results: list[SeedResult]) -> str:
    """A launch's status from its seeds': FINISHED when all finished, else FAILED."""
    return "FINISHED" if all(r.status == "FINISHED" for r in results) else "FAILED"


def objective(results: list[SeedResult]) -> float:
    """A launch's value for a hyperparameter search (the Optuna sweeper minimizes what the
    ``gpsexp`` app returns, sweeps/tune_*.yaml): the mean over the seeds of the task metric
    (``SeedResult.metric``) at the last iteration, negated when it is maximized (goal "max");
    +inf when a seed did not finish or has no value, so a setting that crashes or diverges ranks
    last."""
    if not results:
        return float("inf")
    mean, _, n = final_stats(results, results[0].metric)
    if n < len(results) or not np.isfinite(mean):
        return float("inf")
    return -mean if results[0].goal == "max" else mean


def seed_workers(n_seeds: int, requested: int | None, cpus: int, parallel_multirun: bool = False) -> int:
    """Seed worker processes: 1 inside a parallel multirun's job (the launcher parallelizes);
    else ``requested`` (config ``n_jobs``) or, if null, the CPU count; never more than the seeds.
    An explicit n_jobs above the CPU count is honoured: 3 seeds on 2 cores then take 1.5 instead
    of 2 seed-run times."""
    if parallel_multirun:
        return 1
    return max(1, min(n_seeds, requested if requested else cpus))


def run(cfg: DictConfig) -> list[SeedResult]:
    """Run all seeds of one experiment config; returns one SeedResult per seed.
    Ctrl-C or SIGTERM: runs marked KILLED, one line with the resume command, SystemExit(130 / 143)."""
    ensure_console()
    on_sigterm()
    launch = Launch(resolved={})
    try:
        _open(cfg, launch)
        resolved, client = launch.resolved, launch.client
        if launch.skipped:
            return finished_earlier(launch)
        todo = [s for s in launch.seeds if client.get_run(launch.children[s]).info.status != "FINISHED"]
        parallel_multirun = in_parallel_multirun()
        if parallel_multirun:  # a job in a worker of Hydra's joblib launcher: it ends with that launcher
            exit_with_parent()
        n_jobs = seed_workers(len(todo), resolved.get("n_jobs"), os.cpu_count() or 1, parallel_multirun)
        log.info(f"gpsexp: {resolved['task']['name']} / {resolved['algo']['name']} / prior={resolved['prior']['name']}"
                 f"  samples={resolved['samples']}  seeds={launch.seeds}  iterations={resolved['iterations']}"
                 f"  workers={n_jobs}")
        log.info(f"MLflow: {launch.uri}  experiment={resolved['experiment']}  parent run={launch.parent_id}")
        args = [(resolved, s, launch.children[s], launch.uri, s in launch.existed) for s in todo]
        results = _launch(args, n_jobs, job_label() if parallel_multirun else "")
        return _finish(launch, results, todo)
    except KeyboardInterrupt as exc:
        interrupted(launch, "terminated (SIGTERM)" if isinstance(exc, Terminated) else "interrupted")
        raise SystemExit(143 if isinstance(exc, Terminated) else 130) from None
    finally:
        if launch.hold is not None:
            launch.hold.release()
