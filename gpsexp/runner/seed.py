"""One seed, in a worker process: build, (resume,) iterate, checkpoint, log, render."""
from __future__ import annotations

import signal
import time
import traceback

import numpy as np

from gpsexp import checkpoint, tracking, watch
from gpsexp.console import slow_step
from gpsexp.algos import make_algorithm
from gpsexp.tasks import make_task
from gpsexp.runner.common import ResumeError, STATE_SLOTS, SeedResult, limit_threads, one_line, log
from gpsexp.runner.resume import restore, state_bytes, sync_history
from gpsexp.runner.signals import exit_with_parent
from gpsexp.runner.summary import worker_logging, progress_line


try:  # compiles/loads the numba kernels once, before the seeds start (optional module)
    from gpsexp.warmup import warm_up
except ImportError:  # pragma: no cover - depends on the checkout
    warm_up = None


# -- one seed (runs in a worker process) -----------------------------------------------------
def render_iteration(task, rlog: tracking.RunLog, ilog, it: int) -> None:
    """PNGs of the last time step of the iteration's noise-free rollouts (the drawn point's path
    in red): ``eval`` as labelled, the policy's on the training conditions as policy_<label>."""
    from gpsexp.animation import point_path

    conds = task.conditions_by_label()
    shown = {**ilog.eval, **{f"policy_{k}": v for k, v in ilog.policy_eval.items()}}
    for label, batch in shown.items():
        cond = conds[label.removeprefix("policy_")]
        X = batch.X[0]
        img = task.render(X[-1], cond, point_path(task, cond, X))
        if img is not None:
            rlog.image(img, f"renders/{label}/iter_{it:04d}.png")


def _video(task, rlog: tracking.RunLog, ilog, it: int, stride) -> None:
    """Animated GIFs of the iteration's noise-free rollouts: a policy run's policy on the training
    (``policy_<label>``) and test conditions, else the controllers (``animations/<label>/iter_XXXX.gif``);
    skipped with one warning where nothing renders."""
    from gpsexp.animation import default_stride, rollout_gif

    conds = task.conditions_by_label()
    pol = ilog.policy_eval
    shown = ({**{f"policy_{k}": v for k, v in pol.items()}, **{k: v for k, v in ilog.eval.items() if k not in pol}}
             if pol else dict(ilog.eval))
    k = int(stride) if stride else default_stride(task.T)
    for label, batch in shown.items():
        gif = rollout_gif(task, conds[label.removeprefix("policy_")], batch.X[0], k)
        if gif is None:
            log.warning("animation skipped: offscreen rendering is unavailable")
            return
        rlog.bytes(gif, f"animations/{label}/iter_{it:04d}.gif")


def _record_failure(rlog: tracking.RunLog, message: str, tb: str) -> None:
    """Tag gpsexp.error (one line), artifact error.txt (traceback), status FAILED, where the
    store is reachable."""
    for action in (lambda: rlog.tags({"gpsexp.error": message[:5000]}), lambda: rlog.text(tb, "error.txt"),
                   lambda: rlog.status("FAILED")):
        try:
            action()
        except Exception:
            pass


def run_iterations(resolved: dict, task, algo, rlog: tracking.RunLog, rows: list, tag: str) -> None:
    """Iterate from len(rows) + 1 to K: state slot, metrics, controller checkpoint, curves, render."""
    render_every = int(resolved.get("render_every", 0))
    video_every = int(resolved.get("video_every") or 0)
    ckpt_every = int(resolved.get("checkpoint_every", 1))
    keep_every = int(resolved.get("checkpoint_keep_every", 0) or 0)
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
        rlog.bytes(state_bytes(state, rows), STATE_SLOTS[(it - 1) % 2])
        rlog.metrics(row, step=it)
        last = it == iterations or spent(total)
        if ckpt_every and (it % ckpt_every == 0 or last):
            ckpt = {"iteration": it, **(algo.snapshot() if hasattr(algo, "snapshot") else {"algo": state})}
            rlog.bytes(checkpoint.dumps(ckpt), f"checkpoints/iter_{it:04d}.ckpt")
            drop_checkpoints(rlog, it, ckpt_every, keep_every)
        rlog.text(tracking.csv_text([{"iteration": i, **r} for i, r in enumerate(rows, 1)]), "curves.csv")
        if render_every and (it % render_every == 0 or last):
            render_iteration(task, rlog, ilog, it)
        if video_every and (it % video_every == 0 or last):
            _video(task, rlog, ilog, it, resolved.get("video_stride"))
        log.info(progress_line(tag, it, iterations, row, metric))
        if not warned:
            msg = watch.check_rows(rows, metric, task.metric_goal, stall)
            if msg:
                log.warning(f"[{tag}] {msg}")
                warned = True


def kept_checkpoint(it: int, keep_every: int) -> bool:
    """Whether iteration ``it``'s checkpoint stays once a later one exists (every keep_every-th;
    keep_every 0: all)."""
    return keep_every <= 0 or it % keep_every == 0


def drop_checkpoints(rlog: tracking.RunLog, it: int, ckpt_every: int, keep_every: int) -> None:
    """After iteration ``it``'s checkpoint is written: remove the one before it unless it is kept
    (``kept_checkpoint``), so a run keeps its latest checkpoint and every keep_every-th."""
    prev = (it - 1) // ckpt_every * ckpt_every if ckpt_every > 0 else 0
    if prev >= 1 and not kept_checkpoint(prev, keep_every):
        _remove(rlog, f"checkpoints/iter_{prev:04d}.ckpt")


def drop_resume_state(rlog: tracking.RunLog) -> None:
    """Remove a FINISHED run's resume state (STATE_SLOTS: the full algorithm state, the largest
    files of a run; resume skips a finished run). Its checkpoints stay. Called after the status is
    FINISHED, so a kill in between leaves a run that can still resume."""
    for slot in STATE_SLOTS:
        _remove(rlog, slot)


def _remove(rlog: tracking.RunLog, artifact_file: str) -> None:
    """Delete an artifact; a failed delete costs disk, never the run: one warning."""
    try:
        rlog.delete(artifact_file)
    except Exception as exc:
        log.warning(f"could not remove {artifact_file}: {one_line(exc)}")


def _log_models(rlog: tracking.RunLog, algo) -> None:
    """The algorithm's final torch modules (e.g. the GPS policy) as MLflow PyTorch models
    (``models/<name>``, loadable with ``mlflow.pytorch.load_model``)."""
    if not hasattr(algo, "models"):
        return
    for name, (module, example) in algo.models().items():
        rlog.pytorch_model(module, name, example)


def run_seed(resolved: dict, seed: int, run_id: str, uri: str, resume: bool, log_queue=None,
             label: str = "", launcher: int | None = None) -> SeedResult:
    """One seed: build task and algorithm, (resume,) iterate, checkpoint and log every iteration.

    In a worker process (``log_queue`` given) Ctrl-C is left to the launcher, which stops the
    workers and marks the runs; the worker ends with the launcher (pid ``launcher``) if that dies
    without stopping it (``exit_with_parent``). BLAS is single-threaded (small matrices: threads
    only add contention between workers)."""
    if log_queue is not None:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        worker_logging(log_queue)
    if launcher is not None:
        exit_with_parent(launcher)
    limit_threads()
    tag = f"{label} seed {seed}".strip()
    rlog = tracking.RunLog(uri, run_id)
    rows: list[dict] = []
    try:
        if log_queue is not None and _uses_network(resolved):
            with slow_step(log, f"[{tag}] importing torch"):
                import torch  # noqa: F401
        with slow_step(log, f"[{tag}] building the task and the algorithm"):
            task = make_task(resolved["task"])
            algo = make_algorithm(task, resolved, np.random.default_rng(seed))
        limit_threads()  # again: the algorithm may have loaded torch
        if resume:
            rows, slot = restore(rlog, algo)
            n = sync_history(rlog, rows) if rows else 0
            if rows:
                log.info(f"[{tag}] resumed at iteration {len(rows) + 1} from {slot}"
                         f"{f' ({n} checkpointed iterations re-logged)' if n else ''}")
            rlog.running()
        if log_queue is not None:
            with slow_step(log, f"[{tag}] loading the compiled kernels"):
                warm_up_kernels()  # loads the kernels the launcher compiled: not inside iteration 1's timing
        run_iterations(resolved, task, algo, rlog, rows, tag)
        _log_models(rlog, algo)
        rlog.status("FINISHED")
        drop_resume_state(rlog)
        return SeedResult(seed, run_id, "FINISHED", rows)
    except Exception as exc:
        if isinstance(exc, ResumeError):
            msg = f"run {run_id} cannot resume: {exc}"
        else:
            msg = f"run {run_id} failed at iteration {len(rows) + 1}: {one_line(exc)}"
        _record_failure(rlog, msg, traceback.format_exc())
        log.error(f"[{tag}] FAILED: {msg}")
        return SeedResult(seed, run_id, "FAILED", rows, msg)


def _uses_network(resolved: dict) -> bool:
    """Whether the algorithm trains a network policy (its config has the network's options)."""
    algo = resolved.get("algo", {})
    return any(isinstance(algo.get(k), dict) and "hidden" in algo[k] for k in ("policy", "network"))


def warm_up_kernels() -> None:
    """Compile/load the numba kernels before any iteration is timed (gpsexp.warmup, if present)."""
    if warm_up is None:
        return
    try:
        warm_up()
    except Exception as exc:  # an optimization only: the kernels compile on first use instead
        log.warning(f"warm-up skipped: {one_line(exc)}")
