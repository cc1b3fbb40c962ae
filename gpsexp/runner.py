"""Seeds in parallel (joblib), checkpoints, resume, progress and summaries (design.md 5, 7, 8).

``run(cfg)`` validates the config, builds the task once (bad task configs fail before any work),
opens the MLflow parent run and one child run per seed in this process, launches the seeds in
joblib worker processes (serially inside a parallel Hydra multirun job: one level of
parallelism), aggregates the finished seeds on the parent and prints a summary.

Iterations are numbered 1..K everywhere (MLflow step, ``curves.csv``, artifact names). Each
iteration a seed first writes its resume state (algorithm state + the curve so far, a
``gpsexp.checkpoint`` file: data, no pickle) into one of two alternating slots
(``checkpoints/state_a.ckpt`` after odd iterations, ``state_b.ckpt`` after even ones), then logs the
metrics. A kill at any point (even halfway through writing a slot) leaves the other slot intact,
and every logged step is covered by a readable checkpoint; ``resume=true`` continues in the same
MLflow runs, with no iteration lost or duplicated, and never silently restarts a run that has
logged steps: without a readable checkpoint for them that seed stops with one line.

Progress lines go through the ``gpsexp`` logger (Hydra: console and ``gpsexp.log``); worker
processes send theirs to the launcher through a queue. Ctrl-C marks the parent and every
unfinished seed run KILLED and prints the command that resumes the launch.
"""
from __future__ import annotations

import hashlib
import json
import logging
import logging.handlers
import math
import os
import shlex
import signal
import sys
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from omegaconf import DictConfig, OmegaConf

for _name in ("OpenGL", "absl"):  # third-party INFO lines at import (before gpsexp.tasks loads them)
    logging.getLogger(_name).setLevel(logging.WARNING)

from gpsexp import checkpoint, provenance, tracking, watch  # noqa: E402
from gpsexp.config import ConfigError, validate  # noqa: E402
from gpsexp.algos import make_algorithm  # noqa: E402
from gpsexp.algos.base import conditions_by_label  # noqa: E402
from gpsexp.tasks import make_task  # noqa: E402

try:  # compiles/loads the numba kernels once, before the seeds start (optional module)
    from gpsexp.warmup import warm_up
except ImportError:  # pragma: no cover - depends on the checkout
    warm_up = None

try:
    from hydra.experimental.callback import Callback as _Callback
except ImportError:  # pragma: no cover
    _Callback = object

__all__ = ["run", "run_seed", "SeedResult", "config_hash", "aggregate", "progress_line", "resume_command",
           "MultirunSummary", "STATE_SLOTS", "RESULT_FILE"]

log = logging.getLogger("gpsexp")

STATE_SLOTS = ("checkpoints/state_a.ckpt", "checkpoints/state_b.ckpt")  # odd / even iterations
RESULT_FILE = "gpsexp_result.json"  # one-line JSON result in a Hydra job directory
SWEEP_FILE = "gpsexp_sweep.json"    # the swept keys of a multirun, in its sweep directory
_STATE_FORMAT = "gpsexp-run-state"
_HASH_EXCLUDE = ("resume", "n_jobs", "iterations", "max_samples", "tags", "render_every", "checkpoint_every",
                 "objective", "stall_iterations")
_RUN_CONTROL = _HASH_EXCLUDE + ("output_root", "tracking_uri", "experiment")
_QUIET_LOGGERS = ("OpenGL", "absl")  # third-party INFO lines (OpenGL_accelerate, MUJOCO_GL) at import
_TERMINAL = ("FINISHED", "FAILED", "KILLED")
MULTIRUN_FAILED = False  # set by MultirunSummary when a job of the multirun did not finish (exit code 1)


@dataclass
class SeedResult:
    seed: int
    run_id: str
    status: str
    rows: list = field(default_factory=list)  # rows[i]: the metrics of iteration i + 1
    error: str | None = None
    metric: str = ""  # the task's metric name and its better direction ("min" / "max"), set by run()
    goal: str = "min"


class ResumeError(RuntimeError):
    """A seed run cannot be continued from its checkpoints (one-line message)."""


# Keys added after runs existed, left out of the hash while they have the value that reproduces
# the behaviour from before they existed: a run launched before is still found by resume=true.
# A key is its path in the resolved config.
_HASH_NEUTRAL = {("prior", "stride"): 1, ("algo", "augment_stride"): 1, ("algo", "inner_iterations"): 1, ("algo", "relative_lambda"): False,
                 ("algo", "sample_on_policy"): False,
                 ("algo", "lg_step_schedule"): [1e-4, 1e-3, 1e-2, 1e-2],
                 ("algo", "policy", "optimizer"): "lbfgs", ("algo", "policy", "normalization"): "frozen",
                 ("algo", "policy", "lr"): 1e-3, ("algo", "policy", "weight_decay"): 0.0,
                 ("algo", "policy", "steps"): 2000, ("algo", "policy", "init_steps"): 4000}
# Keys whose whole effect is already in other resolved keys (a task's defaults for the prior's
# keys and for a preset's samples: the prior group and the preset interpolate them; a schedule's
# length: the iterations), or that only change what the console says (a metric's success and
# stall margin), left out of the hash.
_HASH_DERIVED = (("task", "prior_defaults"), ("task", "samples_defaults"), ("algo", "schedule_iterations"),
                 ("task", "metric", "success"), ("task", "metric", "stall_margin"))


def _without(d: dict, path: tuple, value=None, only_if: bool = False) -> dict:
    """d without the key at ``path`` (copies along the path; unchanged if it is not there, or,
    with only_if, if its value is not ``value``)."""
    head, *rest = path
    if not isinstance(d, dict) or head not in d:
        return d
    if rest:
        sub = _without(d[head], tuple(rest), value, only_if)
        return d if sub is d[head] else {**d, head: sub}
    if only_if and d[head] != value:
        return d
    return {k: v for k, v in d.items() if k != head}


def config_hash(resolved: dict, neutral: bool = True) -> str:
    """Identity of an experiment for resume=true: the config without run-control keys and the
    ``_HASH_DERIVED`` keys (and, with ``neutral``, without the ``_HASH_NEUTRAL`` keys at their
    neutral value)."""
    core = {k: v for k, v in resolved.items() if k not in _HASH_EXCLUDE}
    for path in _HASH_DERIVED:
        core = _without(core, path)
    for path, value in (_HASH_NEUTRAL.items() if neutral else ()):
        core = _without(core, path, value, only_if=True)
    return hashlib.sha1(json.dumps(core, sort_keys=True, default=str).encode()).hexdigest()[:16]


def config_hashes(resolved: dict) -> tuple[str, ...]:
    """The hashes a launch of this config may carry: ``config_hash`` first, then the one with the
    neutral keys kept (tagged by gpsexp 4d10722 and earlier commits that had prior.stride)."""
    h = (config_hash(resolved), config_hash(resolved, neutral=False))
    return h[:1] if h[0] == h[1] else h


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


def _one_line(exc: BaseException) -> str:
    msg = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {msg}" if msg else type(exc).__name__


# -- logging ---------------------------------------------------------------------------------
def _quiet_third_party() -> None:
    for name in _QUIET_LOGGERS:
        logging.getLogger(name).setLevel(logging.WARNING)


def _ensure_console() -> None:
    """Outside Hydra (run() called from Python) nobody configured logging: progress to stdout."""
    _quiet_third_party()
    if not logging.getLogger().handlers and not log.handlers:
        h = logging.StreamHandler(sys.stdout)
        h.setFormatter(logging.Formatter("%(message)s"))
        log.addHandler(h)
        log.setLevel(logging.INFO)


def _worker_logging(queue) -> None:
    """In a worker process: the gpsexp logger sends every record to the launcher's queue only."""
    for h in list(log.handlers):
        log.removeHandler(h)
    log.addHandler(logging.handlers.QueueHandler(queue))
    log.setLevel(logging.INFO)
    log.propagate = False
    _quiet_third_party()


class _ToLogger(logging.Handler):
    """In the launcher: hand records from the workers to the local logger of the same name
    (so they reach Hydra's console and log file handlers)."""

    def emit(self, record: logging.LogRecord) -> None:
        target = logging.getLogger(record.name)
        if target.isEnabledFor(record.levelno):
            target.handle(record)


def progress_line(tag: str, it: int, iterations: int, row: dict, metric: str) -> str:
    """``[seed 0] iter   3/20  samples    15  target_distance 0.4113  eval 0.4402  eta 0.054  0.2s``
    with whatever of the metric, its evaluation and diag/eta the row has."""
    parts = [f"[{tag}] iter {it:3d}/{iterations}", f"samples {int(row['samples']):5d}"]
    if metric in row:
        parts.append(f"{metric} {row[metric]:.4f}")
    if f"eval_{metric}" in row:
        parts.append(f"eval {row['eval_' + metric]:.4f}")
    for key, short in ((f"policy_{metric}", "policy"), (f"test_{metric}", "test")):
        if key in row:
            parts.append(f"{short} {row[key]:.4f}")
    if "diag/eta" in row:
        parts.append(f"eta {row['diag/eta']:.3g}")
    if "time/iteration_s" in row:
        parts.append(f"{row['time/iteration_s']:.1f}s")
    return "  ".join(parts)


# -- Hydra context ---------------------------------------------------------------------------
def _hydra_cfg():
    try:
        from hydra.core.hydra_config import HydraConfig

        return HydraConfig.get() if HydraConfig.initialized() else None
    except Exception:
        return None


def _in_multirun() -> bool:
    """True inside a job of a Hydra multirun (any launcher)."""
    hc = _hydra_cfg()
    try:
        from hydra.types import RunMode

        return hc is not None and hc.mode == RunMode.MULTIRUN
    except Exception:
        return False


def _in_parallel_multirun() -> bool:
    """True inside a Hydra multirun job whose launcher runs jobs in parallel (joblib, submitit,
    ray) with one CPU per job: then the seeds run serially, one level of parallelism (nested pools
    would run serially anyway). A job given several CPUs of its own (submitit ``cpus_per_task``,
    e.g. a SLURM allocation; ray ``ray.remote.num_cpus``) runs its seeds in parallel."""
    if not _in_multirun():
        return False
    try:
        launcher = _hydra_cfg().launcher
        if "BasicLauncher" in str(launcher.get("_target_", "")):
            return False
        cpus = launcher.get("cpus_per_task") or ((launcher.get("ray") or {}).get("remote") or {}).get("num_cpus")
        return not (cpus and float(cpus) > 1)
    except Exception:
        return False


def _override_key(override: str) -> str:
    return override.split("=", 1)[0].lstrip("+~")


def _job_label() -> str:
    """The overrides that tell this job apart from the other jobs of a parallel multirun
    (the swept keys the MultirunSummary callback recorded; else all but run-control keys)."""
    hc = _hydra_cfg()
    if hc is None:
        return ""
    overrides = list(hc.overrides.task)
    swept = None
    try:
        swept = json.loads((Path(hc.runtime.output_dir).parent / SWEEP_FILE).read_text())["swept"]
    except Exception:
        pass
    keep = [o for o in overrides if (_override_key(o) in swept if swept is not None
                                     else _override_key(o) not in _RUN_CONTROL)]
    return " ".join(keep)


def _prog() -> str:
    """How this command was started: ``gpsexp`` (the console script) or ``python -m gpsexp.cli``."""
    return "gpsexp" if os.path.basename(sys.argv[0] or "") == "gpsexp" else "python -m gpsexp.cli"


def resume_command(overrides: list[str] | None = None, config_dir: str | None = None,
                   config_name: str | None = None) -> str:
    """The command line that continues this job: the same overrides with resume=true."""
    head = [_prog()]
    if config_name and config_name != "config":
        if config_dir:
            head += ["--config-dir", shlex.quote(config_dir)]
        head += ["--config-name", shlex.quote(config_name)]
    keep = [shlex.quote(o) for o in (overrides or []) if _override_key(o) != "resume"]
    return " ".join(head + keep + ["resume=true"])


def _resume_hint(parent_id: str) -> str:
    hc = _hydra_cfg()
    if hc is None:
        return f"continue with the same config and resume={parent_id}"
    if _in_multirun():  # the whole sweep: finished jobs are skipped, this one resumes
        args = [shlex.quote(a) for a in sys.argv[1:] if _override_key(a) != "resume"]
        return "continue the sweep with: " + " ".join([_prog()] + args + ["resume=true"])
    config_dir = None
    try:
        for src in hc.runtime.config_sources:
            if src.provider == "command-line":
                config_dir = str(src.path).removeprefix("file://")
    except Exception:
        pass
    return "continue with: " + resume_command(list(hc.overrides.task), config_dir, hc.job.config_name)


# -- one seed (runs in a worker process) -----------------------------------------------------
def _render(task, rlog: tracking.RunLog, ilog, it: int) -> None:
    conds = conditions_by_label(task)
    shown = {**ilog.eval, **{f"policy_{k}": v for k, v in getattr(ilog, "policy_eval", {}).items()}}
    for label, batch in shown.items():
        cond = conds[label.removeprefix("policy_")]
        X = batch.X[:1]
        path = task.kinematics(X, cond, jacobian=False)["point"][0] if getattr(task, "point_sites", None) else None
        img = task.render(X[0, -1], cond, path)
        if img is not None:
            rlog.image(img, f"renders/{label}/iter_{it:04d}.png")


def _state_bytes(algo_state: dict, rows: list[dict]) -> bytes:
    return checkpoint.dumps({"format": _STATE_FORMAT, "iteration": len(rows), "algo": algo_state,
                             "rows": rows})


def _read_state(blob: bytes) -> dict:
    st = checkpoint.loads(blob)
    if (not isinstance(st, dict) or st.get("format") != _STATE_FORMAT or not isinstance(st.get("rows"), list)
            or not isinstance(st.get("algo"), dict) or st.get("iteration") != len(st["rows"])):
        raise checkpoint.CheckpointError("a gpsexp checkpoint, but not a run state")
    return st


def _restore(rlog: tracking.RunLog, algo) -> tuple[list[dict], str]:
    """Load the newest readable state slot into ``algo``; returns (rows, slot). ResumeError when
    the checkpoints cannot cover the steps MLflow already has (never a silent restart)."""
    try:
        logged = rlog.history("samples")
    except Exception as exc:
        raise ResumeError(f"cannot read its logged steps ({_one_line(exc)})") from None
    best, slot, problems = None, None, []
    for name in STATE_SLOTS:
        try:
            blob = rlog.download(name)
        except tracking.TrackingError as exc:
            raise ResumeError(f"cannot download {name} ({exc})") from None
        if blob is None:
            problems.append(f"{name} missing")
            continue
        try:
            st = _read_state(blob)
        except checkpoint.CheckpointError as exc:
            problems.append(f"{name}: {exc}")
            continue
        if best is None or len(st["rows"]) > len(best["rows"]):
            best, slot = st, name
    last_logged = max(logged, default=0)
    if best is None:
        if logged:
            raise ResumeError(f"no readable checkpoint ({'; '.join(problems)}) but MLflow has steps up to "
                              f"{last_logged}; not restarting it at iteration 1")
        return [], ""  # killed before its first checkpoint and first metrics: nothing to lose
    if last_logged > len(best["rows"]):
        raise ResumeError(f"its newest readable checkpoint ({slot}) ends at iteration {len(best['rows'])} "
                          f"but MLflow has steps up to {last_logged} ({'; '.join(problems) or 'no other slot'})")
    algo.load_state_dict(best["algo"])
    return list(best["rows"]), slot


def _sync_history(rlog: tracking.RunLog, rows: list) -> int:
    """Log checkpointed iterations missing from MLflow (killed between checkpoint and log)."""
    logged = rlog.history("samples")
    missing = [it for it in range(1, len(rows) + 1) if it not in logged]
    for it in missing:
        rlog.metrics(rows[it - 1], step=it)
    return len(missing)


def _record_failure(rlog: tracking.RunLog, message: str, tb: str) -> None:
    """Tag gpsexp.error (one line), artifact error.txt (traceback), status FAILED, where the
    store is reachable."""
    for action in (lambda: rlog.tags({"gpsexp.error": message[:5000]}), lambda: rlog.text(tb, "error.txt"),
                   lambda: rlog.status("FAILED")):
        try:
            action()
        except Exception:
            pass


def _iterations(resolved: dict, task, algo, rlog: tracking.RunLog, rows: list, tag: str) -> None:
    """Iterate from len(rows) + 1 to K: state slot, metrics, controller checkpoint, curves, render."""
    render_every = int(resolved.get("render_every", 0))
    ckpt_every = int(resolved.get("checkpoint_every", 1))
    iterations = int(resolved["iterations"])
    max_samples = resolved.get("max_samples")
    spent = (lambda n: False) if max_samples is None else (lambda n: n >= int(max_samples))  # the sample budget
    metric = task.metric_name
    stall = watch.settings(task, resolved)
    warned = False
    for it in range(len(rows) + 1, iterations + 1):
        if rows and spent(int(rows[-1]["samples"])):
            log.info(f"[{tag}] stopped after iteration {it - 1}: {rows[-1]['samples']} samples >= max_samples={max_samples}")
            break
        t0 = time.perf_counter()
        ilog = algo.iterate()
        total = (int(rows[-1]["samples"]) if rows else 0) + int(ilog.samples)
        row = {"samples": total, **ilog.metrics, "time/iteration_s": time.perf_counter() - t0}
        rows.append(row)
        state = algo.state_dict()
        rlog.bytes(_state_bytes(state, rows), STATE_SLOTS[(it - 1) % 2])
        rlog.metrics(row, step=it)
        last = it == iterations or spent(total)
        if ckpt_every and (it % ckpt_every == 0 or last):
            ckpt = {"iteration": it, **(algo.snapshot() if hasattr(algo, "snapshot") else {"algo": state})}
            rlog.bytes(checkpoint.dumps(ckpt), f"checkpoints/iter_{it:04d}.ckpt")
        rlog.text(tracking.csv_text([{"iteration": i, **r} for i, r in enumerate(rows, 1)]), "curves.csv")
        if render_every and (it % render_every == 0 or last):
            _render(task, rlog, ilog, it)
        log.info(progress_line(tag, it, iterations, row, metric))
        if not warned:
            msg = watch.check_rows(rows, metric, task.metric_goal, stall)
            if msg:
                log.warning(f"[{tag}] {msg}")
                warned = True


def _log_models(rlog: tracking.RunLog, algo) -> None:
    """The algorithm's final torch modules (e.g. the GPS policy) as MLflow PyTorch models
    (``models/<name>``, loadable with ``mlflow.pytorch.load_model``)."""
    if not hasattr(algo, "models"):
        return
    for name, (module, example) in algo.models().items():
        rlog.pytorch_model(module, name, example)


def run_seed(resolved: dict, seed: int, run_id: str, uri: str, resume: bool, log_queue=None,
             label: str = "") -> SeedResult:
    """One seed: build task and algorithm, (resume,) iterate, checkpoint and log every iteration.

    In a worker process (``log_queue`` given) Ctrl-C is left to the launcher, which stops the
    workers and marks the runs. BLAS is single-threaded (small matrices: threads only add
    contention between workers)."""
    if log_queue is not None:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        _worker_logging(log_queue)
    _limit_threads()
    tag = f"{label} seed {seed}".strip()
    rlog = tracking.RunLog(uri, run_id)
    rows: list[dict] = []
    try:
        task = make_task(resolved["task"])
        algo = make_algorithm(task, resolved, np.random.default_rng(seed))
        _limit_threads()  # again: the algorithm may have loaded torch
        if resume:
            rows, slot = _restore(rlog, algo)
            n = _sync_history(rlog, rows) if rows else 0
            if rows:
                log.info(f"[{tag}] resumed at iteration {len(rows) + 1} from {slot}"
                         f"{f' ({n} checkpointed iterations re-logged)' if n else ''}")
            rlog.running()
        if log_queue is not None:
            _warm_up()  # loads the kernels the launcher compiled: not inside iteration 1's timing
        _iterations(resolved, task, algo, rlog, rows, tag)
        _log_models(rlog, algo)
        rlog.status("FINISHED")
        return SeedResult(seed, run_id, "FINISHED", rows)
    except Exception as exc:
        if isinstance(exc, ResumeError):
            msg = f"run {run_id} cannot resume: {exc}"
        else:
            msg = f"run {run_id} failed at iteration {len(rows) + 1}: {_one_line(exc)}"
        _record_failure(rlog, msg, traceback.format_exc())
        log.error(f"[{tag}] FAILED: {msg}")
        return SeedResult(seed, run_id, "FAILED", rows, msg)


# -- the launch (runs in the launching process) ----------------------------------------------
def _find_resumable(client, exp_id: str, resume, chashes):
    """The parent run to resume: by id, or the latest parent tagged with one of the config's hashes
    (``config_hashes``; None: there is none).
    A FINISHED one is not run again (the caller skips it): a sweep started again with resume=true
    skips its finished jobs and resumes the interrupted one."""
    if isinstance(resume, str) and resume.lower() not in ("true", "latest"):
        try:
            run = client.get_run(resume)
        except Exception:
            raise ConfigError(f"resume={resume!r}: no such MLflow run") from None
        if run.data.tags.get("gpsexp.role") != "parent":
            raise ConfigError(f"resume={resume!r} is a seed run; give its parent run id")
        return run
    found = []
    for h in chashes:
        found += client.search_runs([exp_id], filter_string=f"tags.`gpsexp.config_hash` = '{h}' and "
                                    f"tags.`gpsexp.role` = 'parent'", order_by=["attributes.start_time DESC"],
                                    max_results=1)
    return max(found, key=lambda r: r.info.start_time) if found else None


def _children(client, exp_id: str, parent_id: str) -> dict:
    runs = client.search_runs([exp_id], filter_string=f"tags.`mlflow.parentRunId` = '{parent_id}'", max_results=1000)
    return {int(r.data.tags["seed"]): r.info.run_id for r in runs if "seed" in r.data.tags}


def _open_runs(client, uri: str, exp_id: str, resolved: dict, seeds: list[int], parent, launch: _Launch) -> None:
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
        launch.children.update(_children(client, exp_id, parent.info.run_id))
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


def _warm_up() -> None:
    """Compile/load the numba kernels before any iteration is timed (gpsexp.warmup, if present)."""
    if warm_up is None:
        return
    try:
        warm_up()
    except Exception as exc:  # an optimization only: the kernels compile on first use instead
        log.warning(f"warm-up skipped: {_one_line(exc)}")


def _ignore_interrupts() -> None:
    """In the log-queue manager process: SIGINT and SIGTERM (sent to the whole process group) are
    left to the launching process, which stops the workers and then the manager."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)


def _launch(args: list[tuple], n_jobs: int, label: str = "") -> list[SeedResult]:
    """Run the seeds: in this process (n_jobs 1) or in loky workers whose log records come back
    through a queue to this process's handlers (console, Hydra's gpsexp.log)."""
    _warm_up()
    if n_jobs <= 1:
        return [run_seed(*a, None, label) for a in args]
    import multiprocessing
    from multiprocessing.managers import SyncManager

    from joblib import Parallel, delayed

    manager = SyncManager(ctx=multiprocessing.get_context("fork"))
    manager.start(_ignore_interrupts)  # Ctrl-C and SIGTERM are the launcher's business
    try:
        queue = manager.Queue()
        listener = logging.handlers.QueueListener(queue, _ToLogger())
        listener.start()
        try:
            return list(Parallel(n_jobs=n_jobs, backend="loky")(delayed(run_seed)(*a, queue, label)
                                                                for a in args))
        finally:
            listener.stop()
    finally:
        manager.shutdown()


def _interrupted(launch: _Launch, what: str = "interrupted") -> None:
    """Ctrl-C / SIGTERM: parent and every unfinished seed run KILLED, one line with the resume command."""
    try:
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # a second Ctrl-C or SIGTERM must not cut this short
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
    except ValueError:  # not the main thread
        pass
    if launch.parent_id is None:
        log.warning(f"{what} before any run was created")
        return
    client, killed = launch.client, []
    for s, rid in sorted(launch.children.items()):
        try:
            if client.get_run(rid).info.status not in _TERMINAL:
                client.set_terminated(rid, "KILLED")
                killed.append(s)
        except Exception:
            pass
    try:
        client.set_terminated(launch.parent_id, "KILLED")
    except Exception:
        pass
    log.warning(f"{what}: parent run {launch.parent_id} and seed runs {killed or 'none'} marked KILLED; "
                f"{_resume_hint(launch.parent_id)}")


def _curve(client, run_id: str) -> dict[int, dict]:
    """{step: {key: value}} of one run, from MLflow."""
    out: dict[int, dict] = {}
    for key in client.get_run(run_id).data.metrics:
        for m in client.get_metric_history(run_id, key):
            out.setdefault(int(m.step), {})[key] = m.value
    return out


def aggregate(curves: dict[int, dict[int, dict]]) -> list[dict]:
    """Mean/std over seeds per iteration step: curves {seed: {step: {key: value}}}; the steps
    every seed has, the keys every seed has at that step. Rows {"iteration", "<k>_mean", "<k>_std"}."""
    if not curves:
        return []
    steps = sorted(set.intersection(*(set(c) for c in curves.values())))
    out = []
    for step in steps:
        rows = [c[step] for c in curves.values()]
        row: dict = {"iteration": step}
        for k in rows[0]:
            if all(k in r for r in rows):
                row[f"{k}_mean"], row[f"{k}_std"] = mean_std(np.array([r[k] for r in rows], dtype=float))
        out.append(row)
    return out


def mean_std(vals: np.ndarray) -> tuple[float, float]:
    """Mean and (population) std of vals (n,), numpy's, except for values whose squares would
    overflow (|v| > 1e150: a diagnostic such as ``diag/J_act`` of a diverged linearized forward
    pass, 1e156): those are computed on vals / max|vals| and scaled back, which gives their true
    std, not inf. A non-finite value gives a non-finite mean and std (silently)."""
    scale = float(np.max(np.abs(vals))) if vals.size else 0.0
    with np.errstate(all="ignore"):
        if not math.isfinite(scale) or scale <= 1e150:
            return float(vals.mean()), float(vals.std())
        v = vals / scale
        return float(v.mean() * scale), float(v.std() * scale)


def _aggregate_parent(client, uri: str, parent_id: str, seeds: list[int], children: dict) -> dict[int, dict]:
    """Mean/std curves over the FINISHED seeds on the parent, aligned by step; tags which seeds
    are in. Returns the curves of the finished seeds."""
    status = {s: client.get_run(children[s]).info.status for s in seeds}
    done = [s for s in seeds if status[s] == "FINISHED"]
    curves = {s: _curve(client, children[s]) for s in done}
    plog = tracking.RunLog(uri, parent_id)
    seeds_in = ",".join(map(str, done))
    previous = client.get_run(parent_id).data.tags.get("gpsexp.seeds_aggregated")
    plog.tags({"gpsexp.seeds_aggregated": seeds_in,
               "gpsexp.seeds_missing": ",".join(str(s) for s in seeds if s not in done)})
    agg = aggregate(curves)
    if agg:
        # the same seeds as a previous launch: only new steps; other seeds: all steps again (latest wins)
        logged = plog.history("samples_mean") if previous == seeds_in else {}
        for row in agg:
            if row["iteration"] not in logged:
                plog.metrics({k: v for k, v in row.items() if k != "iteration"}, step=row["iteration"])
        plog.text(tracking.csv_text(agg), "curves.csv")
    return curves


def _final_stats(results: list[SeedResult], metric: str) -> tuple[float, float, int]:
    finals = [r.rows[-1][metric] for r in results if r.status == "FINISHED" and r.rows and metric in r.rows[-1]]
    if not finals:
        return math.nan, math.nan, 0
    return (*mean_std(np.array(finals, dtype=float)), len(finals))


def _write_job_result(resolved: dict, results: list[SeedResult], metric: str, parent_id: str, status: str) -> None:
    """Inside a Hydra job: one-line JSON result in the job directory (read by MultirunSummary)."""
    hc = _hydra_cfg()
    if hc is None:
        return
    mean, std, n = _final_stats(results, metric)
    _write_result(hc, {"task": resolved["task"]["name"], "algo": resolved["algo"]["name"],
                       "prior": resolved["prior"]["name"], "samples": resolved["samples"], "seeds": len(results),
                       "finished": n, "metric": metric, "final_mean": mean, "final_std": std,
                       "parent_run_id": parent_id, "status": status})


def write_job_error(message: str) -> None:
    """Inside a Hydra multirun job that was refused before any run existed (a bad config for this
    combination, e.g. PILCO on the octopus): the error as the job's result, for MultirunSummary."""
    hc = _hydra_cfg()
    if hc is not None:
        _write_result(hc, {"status": "REFUSED", "error": message})


def _write_result(hc, res: dict) -> None:
    """The job's one-line JSON result (RESULT_FILE in its directory), labelled with its overrides."""
    res = {"label": _job_label() or " ".join(hc.overrides.task), **res}
    try:
        (Path(hc.runtime.output_dir) / RESULT_FILE).write_text(json.dumps(res) + "\n")
    except OSError as exc:
        log.warning(f"could not write {RESULT_FILE}: {exc}")


def _build_check(resolved: dict):
    """Build task and algorithm once: a bad task/algo/prior config fails before any run exists."""
    try:
        task = make_task(resolved["task"])
        make_algorithm(task, resolved, np.random.default_rng(0))
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"task/algo/prior config: {exc}") from None
    return task


@dataclass
class _Launch:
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


def _open(cfg: DictConfig, launch: _Launch) -> None:
    """Validate, build-check, init the store, find the run to resume, open parent and children."""
    from mlflow.tracking import MlflowClient

    validate(cfg)
    resolved = launch.resolved = OmegaConf.to_container(cfg, resolve=True)
    resolved.pop("hydra", None)
    launch.task = _build_check(resolved)
    launch.uri = tracking.resolve_uri(resolved.get("tracking_uri"), resolved["output_root"])
    exp_id = launch.experiment_id = tracking.init_store(launch.uri, resolved["experiment"], resolved["output_root"])
    client = launch.client = MlflowClient(launch.uri)
    launch.seeds = [resolved["seed"] + i for i in range(resolved["seeds"])]
    resume = resolved.get("resume", False) not in (False, None, "false")
    parent = _find_resumable(client, exp_id, resolved["resume"], config_hashes(resolved)) if resume else None
    if resume and parent is None:
        log.info("resume: no earlier run of this config found; starting a new one")
    if parent is not None and parent.info.status == "FINISHED":
        launch.parent_id = parent.info.run_id
        launch.children.update(_children(client, exp_id, parent.info.run_id))
        launch.skipped = True
        log.info(f"resume: parent run {parent.info.run_id} of this config has finished; nothing to do "
                 f"(without resume=true a new launch starts)")
        return
    _open_runs(client, launch.uri, exp_id, resolved, launch.seeds, parent, launch)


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


def _finish(launch: _Launch, results: list[SeedResult], todo: list[int]) -> list[SeedResult]:
    """Aggregate the finished seeds on the parent, close it, print the summary."""
    client, seeds, children = launch.client, launch.seeds, launch.children
    curves = _aggregate_parent(client, launch.uri, launch.parent_id, seeds, children)
    for s in (s for s in seeds if s not in todo):  # finished in an earlier launch: their curves
        results.append(SeedResult(s, children[s], "FINISHED", [curves[s][k] for k in sorted(curves.get(s, {}))]))
    results.sort(key=lambda r: r.seed)
    status = _status(results)
    client.set_terminated(launch.parent_id, status)
    metric = launch.task.metric_name
    _label_metric(results, launch.task, launch.resolved.get("objective") or "task")
    task = launch.task
    _print_summary(results, metric, task.metric_goal, launch.uri, launch.parent_id, launch.experiment_id,
                   watch.settings(task, launch.resolved))
    _write_job_result(launch.resolved, results, metric, launch.parent_id, status)
    return results


def _finished_earlier(launch: _Launch) -> list[SeedResult]:
    """A launch that finished before (resume=true): its seeds' results, read back from MLflow."""
    results = []
    for s, rid in sorted(launch.children.items()):
        curve = _curve(launch.client, rid)
        results.append(SeedResult(s, rid, launch.client.get_run(rid).info.status, [curve[k] for k in sorted(curve)]))
    _label_metric(results, launch.task, launch.resolved.get("objective") or "task")
    _write_job_result(launch.resolved, results, launch.task.metric_name, launch.parent_id, _status(results))
    return results


def _status(results: list[SeedResult]) -> str:
    """A launch's status from its seeds': FINISHED when all finished, else FAILED."""
    return "FINISHED" if all(r.status == "FINISHED" for r in results) else "FAILED"


class Terminated(KeyboardInterrupt):
    """SIGTERM (``kill``, a cluster scheduler's pre-emption or time limit), handled like Ctrl-C."""


def _stop_workers() -> None:
    """SIGTERM to this launch's loky workers: sent to the launching process alone (``kill <pid>``),
    joblib's abort would otherwise wait for a worker's whole seed run; a worker dies on SIGTERM,
    as it does when the signal goes to the process group."""
    try:
        from joblib.externals.loky import reusable_executor

        executor = reusable_executor._executor
        for proc in list((getattr(executor, "_processes", None) or {}).values()):
            os.kill(proc.pid, signal.SIGTERM)
    except Exception:  # no executor, or it is gone already
        pass


def _raise_terminated(signum, frame) -> None:
    _stop_workers()
    raise Terminated()


def _on_sigterm() -> None:
    """SIGTERM -> Terminated in this (main) thread; elsewhere the default is kept."""
    try:
        signal.signal(signal.SIGTERM, _raise_terminated)
    except ValueError:  # not the main thread
        pass


def objective(results: list[SeedResult]) -> float:
    """A launch's value for a hyperparameter search (the Optuna sweeper minimizes what the
    ``gpsexp`` app returns, sweeps/tune_*.yaml): the mean over the seeds of the task metric
    (``SeedResult.metric``) at the last iteration, negated when it is maximized (goal "max");
    +inf when a seed did not finish or has no value, so a setting that crashes or diverges ranks
    last."""
    if not results:
        return float("inf")
    mean, _, n = _final_stats(results, results[0].metric)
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
    _ensure_console()
    _on_sigterm()
    launch = _Launch(resolved={})
    try:
        _open(cfg, launch)
        resolved, client = launch.resolved, launch.client
        if launch.skipped:
            return _finished_earlier(launch)
        todo = [s for s in launch.seeds if client.get_run(launch.children[s]).info.status != "FINISHED"]
        parallel_multirun = _in_parallel_multirun()
        n_jobs = seed_workers(len(todo), resolved.get("n_jobs"), os.cpu_count() or 1, parallel_multirun)
        log.info(f"gpsexp: {resolved['task']['name']} / {resolved['algo']['name']} / prior={resolved['prior']['name']}"
                 f"  samples={resolved['samples']}  seeds={launch.seeds}  iterations={resolved['iterations']}"
                 f"  workers={n_jobs}")
        log.info(f"MLflow: {launch.uri}  experiment={resolved['experiment']}  parent run={launch.parent_id}")
        args = [(resolved, s, launch.children[s], launch.uri, s in launch.existed) for s in todo]
        results = _launch(args, n_jobs, _job_label() if parallel_multirun else "")
        return _finish(launch, results, todo)
    except KeyboardInterrupt as exc:
        _interrupted(launch, "terminated (SIGTERM)" if isinstance(exc, Terminated) else "interrupted")
        raise SystemExit(143 if isinstance(exc, Terminated) else 130) from None


def summary_lines(results: list[SeedResult], metric: str, goal: str, stall: dict | None = None) -> list[str]:
    """The per-seed table: final and best of the samples' metric, and, for a policy run, the
    policy's final noise-free metric on the training (``policy``) and test (``test``) conditions;
    then one line per seed whose policy stalled (``stall``: {"margin", "window", "success"},
    gpsexp.watch)."""
    extra = [(k, label) for k, label in ((f"policy_{metric}", "policy"), (f"test_{metric}", "test"))
             if any(k in row for r in results for row in r.rows)]
    head = f"{'seed':>5}  {'status':<9} {'run id':<34} {'final ' + metric:>22} {'best':>10}"
    head += "".join(f" {label:>10}" for _, label in extra) + f" {'samples':>8}"
    lines = [head]
    notes = []
    for r in results:
        vals = [row[metric] for row in r.rows if metric in row]
        final = f"{vals[-1]:.4f}" if vals else "-"
        best = f"{(max if goal == 'max' else min)(vals):.4f}" if vals else "-"
        samples = int(r.rows[-1]["samples"]) if r.rows else 0
        cols = "".join(f" {r.rows[-1][k]:>10.4f}" if r.rows and k in r.rows[-1] else f" {'-':>10}" for k, _ in extra)
        lines.append(f"{r.seed:>5}  {r.status:<9} {r.run_id:<34} {final:>22} {best:>10}{cols} {samples:>8}")
        msg = watch.check_rows(r.rows, metric, goal, stall)
        if msg:
            notes.append(f"seed {r.seed}: {msg}")
    return lines + notes


def _print_summary(results: list[SeedResult], metric: str, goal: str, uri: str, parent_id: str,
                   experiment_id: str | None = None, stall: dict | None = None) -> None:
    """Per-seed table (errors were printed once, when they happened, and are in the runs)."""
    lines = ["", *summary_lines(results, metric, goal, stall)]
    lines += ["", f"parent run {parent_id}; browse with: {tracking.ui_command(uri, experiment_id)}"]
    for line in lines:
        log.info(line)


# -- multirun summary ------------------------------------------------------------------------
def summary_table(results: list[dict | None], labels: list[str]) -> str:
    """One row per multirun job (results from the jobs' RESULT_FILE; None: job left no result)."""
    head = (f"{'job':<28} {'task':<10} {'algo':<6} {'prior':<7} {'samples':>7} {'seeds':>7} "
            f"{'final metric (mean +- std)':<36} parent run id")
    out = [head]
    for label, r in zip(labels, results):
        if r is None:
            out.append(f"{label:<28} (no result: the job failed or was interrupted)")
            continue
        if r.get("status") == "REFUSED":
            out.append(f"{r.get('label') or label:<28} REFUSED: {r.get('error', '')}")
            continue
        m = r["final_mean"]
        final = "-" if m is None or (isinstance(m, float) and math.isnan(m)) else \
            f"{r['metric']} {m:.4f} +- {r['final_std']:.4f}"
        out.append(f"{r.get('label') or label:<28} {r['task']:<10} {r['algo']:<6} {r['prior']:<7} "
                   f"{r['samples']:>7} {str(r['finished']) + '/' + str(r['seeds']):>7} {final:<36} "
                   f"{r['parent_run_id']}")
    return "\n".join(out)


class MultirunSummary(_Callback):
    """Hydra callback: records the swept keys (so parallel jobs can label their progress lines)
    and, when the multirun ends, prints one table over all its jobs (also ``summary.txt`` in the
    sweep directory)."""

    def __init__(self) -> None:
        self.sweep_dir: Path | None = None

    def on_multirun_start(self, config: DictConfig, **kwargs) -> None:
        try:
            from hydra.core.override_parser.overrides_parser import OverridesParser

            self.sweep_dir = Path(str(config.hydra.sweep.dir)).absolute()
            parsed = OverridesParser.create().parse_overrides(list(config.hydra.overrides.task))
            swept = [_override_key(o.input_line) for o in parsed if o.is_sweep_override()]
            swept += [_override_key(str(k)) for k in (config.hydra.sweeper.get("params") or {})]
            self.sweep_dir.mkdir(parents=True, exist_ok=True)
            (self.sweep_dir / SWEEP_FILE).write_text(json.dumps({"swept": sorted(set(swept))}) + "\n")
        except Exception as exc:  # labels fall back to the non-run-control overrides
            print(f"gpsexp: could not record the swept keys: {exc}", file=sys.stderr)

    def on_multirun_end(self, config: DictConfig, **kwargs) -> None:
        sweep_dir = self.sweep_dir or Path(str(config.hydra.sweep.dir)).absolute()
        jobs = sorted((d for d in sweep_dir.iterdir() if (d / ".hydra").is_dir()),
                      key=lambda d: (len(d.name), d.name)) if sweep_dir.is_dir() else []
        results, labels = [], []
        for d in jobs:
            try:
                results.append(json.loads((d / RESULT_FILE).read_text()))
            except (OSError, ValueError):
                results.append(None)
            try:
                labels.append(" ".join(OmegaConf.load(d / ".hydra" / "overrides.yaml")))
            except Exception:
                labels.append(d.name)
        if not jobs:
            return
        global MULTIRUN_FAILED
        MULTIRUN_FAILED = any(r is None or r.get("status") != "FINISHED" for r in results)
        table = summary_table(results, labels)
        print(f"\nmultirun summary ({len(jobs)} jobs, {sweep_dir}):\n{table}", flush=True)
        try:
            (sweep_dir / "summary.txt").write_text(table + "\n")
        except OSError:
            pass
