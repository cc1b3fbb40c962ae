"""Seeds in parallel (joblib), checkpoints, resume, console progress (design.md sections 5, 7, 8).

``run(cfg)`` validates the config, builds the task once (bad task configs fail before any work),
creates the MLflow experiment, the parent run and one child run per seed in this process, then runs
the seeds in joblib worker processes (serially inside a Hydra multirun job: one level of
parallelism). Each iteration a seed first writes its resume checkpoint (algorithm state + the
curve so far), then logs the metrics: a killed run therefore resumes (``resume=true``) into the
same MLflow runs with no iteration lost or duplicated.
"""
from __future__ import annotations

import hashlib
import json
import os
import pickle
import sys
import time
import traceback
from dataclasses import dataclass, field

import numpy as np
from omegaconf import DictConfig, OmegaConf

from gpsexp import tracking
from gpsexp.config import ConfigError, validate
from gpsexp.tasks import make_task, resolve_target

__all__ = ["run", "run_seed", "SeedResult", "config_hash"]

STATE_ARTIFACT = "checkpoints/state.pkl"
_HASH_EXCLUDE = ("resume", "n_jobs", "iterations", "tags", "render_every", "checkpoint_every")


@dataclass
class SeedResult:
    seed: int
    run_id: str
    status: str
    rows: list = field(default_factory=list)
    error: str | None = None


def config_hash(resolved: dict) -> str:
    """Identity of an experiment for resume=true: the config without run-control keys."""
    core = {k: v for k, v in resolved.items() if k not in _HASH_EXCLUDE}
    return hashlib.sha1(json.dumps(core, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _git_commit() -> str:
    import subprocess

    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                              cwd=os.path.dirname(__file__), timeout=5).stdout.strip() or "unknown"
    except Exception:
        return "unknown"


def _limit_threads() -> None:
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = "1"
    try:
        from threadpoolctl import threadpool_limits

        threadpool_limits(1)
    except ImportError:  # pragma: no cover
        pass
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(1)


def _conditions_by_label(task) -> dict:
    return {c.label: c for c in list(task.conditions) + list(task.test_conditions)}


def _render(task, log: tracking.RunLog, ilog, it: int) -> None:
    conds = _conditions_by_label(task)
    for label, batch in ilog.eval.items():
        cond = conds[label]
        X = batch.X[:1]
        path = task.kinematics(X, cond, jacobian=False)["point"][0] if getattr(task, "point_sites", None) else None
        img = task.render(X[0, -1], cond, path)
        if img is not None:
            log.image(img, f"renders/{label}/iter_{it:04d}.png")


def _sync_history(log: tracking.RunLog, rows: list) -> int:
    """Log checkpointed iterations missing from MLflow (killed between checkpoint and log)."""
    logged = log.history("samples")
    missing = [i for i in range(len(rows)) if i not in logged]
    for i in missing:
        log.metrics(rows[i], step=i)
    return len(missing)


def run_seed(resolved: dict, seed: int, run_id: str, uri: str, resume: bool) -> SeedResult:
    """One seed: build task and algorithm, iterate, checkpoint and log every iteration.

    BLAS is single-threaded (small matrices: threads only add contention between workers)."""
    _limit_threads()
    log = tracking.RunLog(uri, run_id)
    rows: list[dict] = []
    try:
        task = make_task(resolved["task"])
        algo_cfg = dict(resolved["algo"])
        cls = resolve_target(algo_cfg["_target_"])
        rng = np.random.default_rng(seed)
        algo = cls(task, algo_cfg, dict(resolved["prior"]), resolved["samples"], rng)
        if resume:
            blob = log.download(STATE_ARTIFACT)
            if blob is not None:
                state = pickle.loads(blob)
                algo.load_state_dict(state["algo"])
                rows = list(state["rows"])
                n = _sync_history(log, rows)
                print(f"[seed {seed}] resumed at iteration {len(rows)}"
                      f"{f' ({n} checkpointed iterations re-logged)' if n else ''}", flush=True)
            log.client.update_run(run_id, status="RUNNING")
        render_every = int(resolved.get("render_every", 0))
        ckpt_every = int(resolved.get("checkpoint_every", 1))
        iterations = int(resolved["iterations"])
        name = task.metric_name
        for it in range(len(rows), iterations):
            t0 = time.perf_counter()
            ilog = algo.iterate()
            total = (rows[-1]["samples"] if rows else 0) + ilog.samples
            row = {"samples": total, **ilog.metrics, "time_iteration_s": time.perf_counter() - t0}
            rows.append(row)
            state = algo.state_dict()
            log.bytes(pickle.dumps({"algo": state, "rows": rows}, protocol=pickle.HIGHEST_PROTOCOL), STATE_ARTIFACT)
            log.metrics(row, step=it)
            if ckpt_every and ((it + 1) % ckpt_every == 0 or it == iterations - 1):
                ckpt = {"ctrl": state["ctrl"]} if "ctrl" in state else state
                log.bytes(pickle.dumps(ckpt, protocol=pickle.HIGHEST_PROTOCOL), f"checkpoints/iter_{it:04d}.pkl")
            log.text(tracking.csv_text([{"iteration": i, **r} for i, r in enumerate(rows)]), "curves.csv")
            if render_every and ((it + 1) % render_every == 0 or it == iterations - 1):
                _render(task, log, ilog, it)
            print(f"[seed {seed}] iter {it + 1:3d}/{iterations}  samples {total:5d}  {name} {row[name]:.4f}"
                  f"  eval {row.get('eval_' + name, float('nan')):.4f}  eta {row.get('eta', float('nan')):.3g}"
                  f"  {row['time_iteration_s']:.1f}s", flush=True)
        log.status("FINISHED")
        return SeedResult(seed, run_id, "FINISHED", rows)
    except KeyboardInterrupt:
        log.status("KILLED")
        raise
    except Exception as exc:
        tb = traceback.format_exc()
        try:
            log.text(tb, "error.txt")
            log.status("FAILED")
        except Exception:
            pass
        print(f"[seed {seed}] FAILED at iteration {len(rows)}: {type(exc).__name__}: {exc}", file=sys.stderr, flush=True)
        return SeedResult(seed, run_id, "FAILED", rows, f"{type(exc).__name__}: {exc}")


def _find_resumable(client, exp_id: str, resume, chash: str):
    """The parent run to resume: by id, or the latest unfinished parent with this config."""
    if isinstance(resume, str) and resume.lower() not in ("true", "latest"):
        try:
            run = client.get_run(resume)
        except Exception:
            raise ConfigError(f"resume={resume!r}: no such MLflow run") from None
        if run.data.tags.get("gpsexp.role") != "parent":
            raise ConfigError(f"resume={resume!r} is a seed run; give its parent run id")
        return run
    runs = client.search_runs([exp_id], filter_string=f"tags.`gpsexp.config_hash` = '{chash}' and "
                              f"tags.`gpsexp.role` = 'parent'", order_by=["attributes.start_time DESC"],
                              max_results=20)
    for r in runs:
        if r.info.status != "FINISHED":
            return r
    return None


def _children(client, exp_id: str, parent_id: str) -> dict:
    runs = client.search_runs([exp_id], filter_string=f"tags.`mlflow.parentRunId` = '{parent_id}'", max_results=1000)
    return {int(r.data.tags["seed"]): r.info.run_id for r in runs if "seed" in r.data.tags}


def _aggregate(results: list[SeedResult]) -> list[dict]:
    ok = [r.rows for r in results if r.rows]
    if not ok:
        return []
    n = min(len(r) for r in ok)
    out = []
    for i in range(n):
        row = {"iteration": i}
        for k in ok[0][i]:
            vals = np.array([r[i][k] for r in ok if k in r[i]], dtype=float)
            row[f"{k}_mean"] = float(vals.mean())
            row[f"{k}_std"] = float(vals.std())
        out.append(row)
    return out


def _in_parallel_multirun() -> bool:
    """True inside a Hydra multirun job whose launcher runs jobs in parallel (e.g. joblib):
    then the seeds run serially, one level of parallelism (nested pools would run serially anyway)."""
    try:
        from hydra.core.hydra_config import HydraConfig
        from hydra.types import RunMode

        if not (HydraConfig.initialized() and HydraConfig.get().mode == RunMode.MULTIRUN):
            return False
        return "BasicLauncher" not in str(HydraConfig.get().launcher.get("_target_", ""))
    except Exception:
        return False


def _open_runs(client, uri: str, exp_id: str, resolved: dict, seeds: list[int], parent) -> tuple[str, dict]:
    """Create (or, resuming, reuse) the parent run and one child run per seed, with tags, params
    and the resolved config; all in this process, before any worker starts."""
    tags = {"task": resolved["task"]["name"], "algo": resolved["algo"]["name"],
            "prior": resolved["prior"]["name"], "samples": str(resolved["samples"]),
            "git_commit": _git_commit(), "gpsexp.config_hash": config_hash(resolved),
            **{str(k): str(v) for k, v in (resolved.get("tags") or {}).items()}}
    if parent is None:
        name = f"{tags['task']}-{tags['algo']}-{tags['prior']}-n{resolved['samples']}"
        parent = client.create_run(exp_id, run_name=name, tags={**tags, "gpsexp.role": "parent"})
        children = {}
    else:
        children = _children(client, exp_id, parent.info.run_id)
        client.update_run(parent.info.run_id, status="RUNNING")
    parent_id = parent.info.run_id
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
    return parent_id, children


def _log_aggregate(plog: tracking.RunLog, results: list[SeedResult]) -> None:
    """Mean/std over seeds per iteration on the parent run (steps not logged yet only)."""
    agg = _aggregate(results)
    if not agg:
        return
    logged = plog.history("samples_mean")
    for row in agg:
        if row["iteration"] not in logged:
            plog.metrics({k: v for k, v in row.items() if k != "iteration"}, step=row["iteration"])
    plog.text(tracking.csv_text(agg), "curves.csv")


def run(cfg: DictConfig) -> list[SeedResult]:
    """Run all seeds of one experiment config; returns one SeedResult per seed."""
    from joblib import Parallel, delayed
    from mlflow.tracking import MlflowClient

    validate(cfg)
    resolved = OmegaConf.to_container(cfg, resolve=True)
    resolved.pop("hydra", None)
    try:  # build task and algorithm once: a bad task/algo/prior config fails before any run exists
        task = make_task(resolved["task"])
        cls = resolve_target(resolved["algo"]["_target_"])
        cls(task, dict(resolved["algo"]), dict(resolved["prior"]), resolved["samples"], np.random.default_rng(0))
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"task/algo/prior config: {exc}") from None
    uri = tracking.resolve_uri(resolved.get("tracking_uri"), resolved["output_root"])
    exp_id = tracking.init_store(uri, resolved["experiment"], resolved["output_root"])
    client = MlflowClient(uri)
    seeds = [resolved["seed"] + i for i in range(resolved["seeds"])]
    resume = resolved.get("resume", False) not in (False, None, "false")
    parent = _find_resumable(client, exp_id, resolved["resume"], config_hash(resolved)) if resume else None
    if resume and parent is None:
        print("resume: no unfinished run of this config found; starting a new one", flush=True)
    parent_id, children = _open_runs(client, uri, exp_id, resolved, seeds, parent)
    todo = [s for s in seeds if client.get_run(children[s]).info.status != "FINISHED"]
    n_jobs = 1 if _in_parallel_multirun() else min(len(todo) or 1, os.cpu_count() or 1,
                                                  resolved.get("n_jobs") or 10**6)
    print(f"gpsexp: {resolved['task']['name']} / {resolved['algo']['name']} / prior={resolved['prior']['name']}"
          f"  samples={resolved['samples']}  seeds={seeds}  iterations={resolved['iterations']}  workers={n_jobs}\n"
          f"MLflow: {uri}  experiment={resolved['experiment']}  parent run={parent_id}", flush=True)
    args = [(resolved, s, children[s], uri, resume) for s in todo]
    try:
        if n_jobs > 1:
            results = list(Parallel(n_jobs=n_jobs, backend="loky")(delayed(run_seed)(*a) for a in args))
        else:
            results = [run_seed(*a) for a in args]
    except KeyboardInterrupt:
        client.set_terminated(parent_id, "KILLED")
        raise
    for s in (s for s in seeds if s not in todo):  # finished earlier (resume): their curves
        blob = tracking.RunLog(uri, children[s]).download(STATE_ARTIFACT)
        results.append(SeedResult(s, children[s], "FINISHED", pickle.loads(blob)["rows"] if blob else []))
    results.sort(key=lambda r: r.seed)
    _log_aggregate(tracking.RunLog(uri, parent_id), results)
    client.set_terminated(parent_id, "FINISHED" if all(r.status == "FINISHED" for r in results) else "FAILED")
    _print_summary(results, task.metric_name, task.metric_goal, uri, parent_id)
    return results


def _print_summary(results: list[SeedResult], metric: str, goal: str, uri: str, parent_id: str) -> None:
    print(f"\n{'seed':>5}  {'status':<9} {'run id':<34} {'final ' + metric:>22} {'best':>10} {'samples':>8}")
    for r in results:
        vals = [row[metric] for row in r.rows]
        final = f"{vals[-1]:.4f}" if vals else "-"
        best = f"{(max if goal == 'max' else min)(vals):.4f}" if vals else "-"
        samples = r.rows[-1]["samples"] if r.rows else 0
        print(f"{r.seed:>5}  {r.status:<9} {r.run_id:<34} {final:>22} {best:>10} {samples:>8}")
        if r.error:
            print(f"       error: {r.error}")
    print(f"\nparent run {parent_id}; browse with: {tracking.ui_command(uri)}", flush=True)
