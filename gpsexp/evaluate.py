"""``gpsexp-eval``: a trained policy (or a run's controllers) evaluated on any conditions, logged to MLflow.

    gpsexp-eval run=<run id | runs:/<id>/policy | models:/<name>/<version>> [rollouts=K] [seed=0]
                [target=[x,y,z] | target=[[x,y,z],...]] ['task.test_conditions=[...]'] [task.<key>=...]
                [video=true] [video_stride=null] [tracking_uri=...] [output_root=outputs]

1. The run: a seed run id, or a model URI, whose run is found through MLflow. The task is the
   one in that run's logged ``config.yaml``; ``task.<key>=value`` overrides change it with the
   keys ``gpsexp`` takes (an unknown key is an error). ``target=`` is the short form for "move the
   target": test conditions copied from the first training condition, each with the target at
   one of the given positions (where the training conditions move a body, as the holes of
   ``peg2d_holes``, that body; otherwise the task's ``target_site``).
2. The policy: the network of the run's last checkpoint (``checkpoints/iter_XXXX.ckpt``: a killed
   run is evaluated from its last checkpointed iteration, and the console says so); with a model
   URI, the logged MLflow model gives the mean action and the checkpoint its noise. An
   ``algo=lqr`` run has no single policy: each controller is evaluated on its own training
   condition, and another condition is an error.
3. Per condition (the training ones, then the test ones): one noise-free rollout, and ``rollouts``
   more with the policy's own noise (smoothed as in training, ``algo.noise_sigma``). Reported:
   the noise-free metric; over the noisy rollouts the mean, std and the share that meet the task's
   ``metric.success``; the walker's falls.
4. A new MLflow run in the run's experiment (tags ``gpsexp.role=eval``, ``gpsexp.evaluates=<run id>``,
   ``gpsexp.evaluated_iteration``): params the evaluated task config, metrics
   ``eval_<metric>/<label>`` (noise-free), ``eval_<metric>_mean/<label>``, ``_std``, ``_success``,
   ``eval_falls/<label>``, the ``config.yaml`` evaluated, and with ``video`` an animated GIF per
   condition (``animations/<label>.gif``). The console prints a table.

Bad input is one line before any rollout: an unknown run or model, a run without a policy or
checkpoint, a malformed condition, an override key the task does not have, ``rollouts`` < 0.
"""
from __future__ import annotations

import re
import sys
import time

import numpy as np

__all__ = ["EvalError", "parse_args", "main", "evaluate", "target_conditions", "load_policy"]

class EvalError(ValueError):
    """Bad input or an unusable run: one line."""


EXAMPLES = ["gpsexp-eval run=<seed run id> rollouts=10",
            "gpsexp-eval run=<seed run id> target=[[0.65,0,0],[0.9,0,0]] video=false",
            "gpsexp-eval run=models:/<name>/<version> 'task.test_conditions=[...]'"]


def parse_args(argv: list[str]) -> tuple[dict, list[str]]:
    """(settings, task overrides) from ``key=value`` arguments (``schema.EvalConfig``; values in
    OmegaConf's syntax; ``task.<key>=value`` arguments are the task overrides)."""
    from gpsexp.checks import ConfigError
    from gpsexp.commandline import parse
    from gpsexp.schema.commands import EvalConfig

    try:
        cfg, task_over = parse(EvalConfig, argv, "gpsexp-eval", passthrough=("task.",))
    except ConfigError as exc:
        if str(exc).startswith("run: a value is required"):
            raise EvalError("run=<run id | runs:/<id>/policy | models:/<name>/<version>> is required") from None
        raise EvalError(str(exc)) from None
    opts = {f: getattr(cfg, f) for f in cfg.__dataclass_fields__}
    if opts["target"] is not None:
        _check_target(opts["target"])
    return opts, task_over


def _check_target(targets) -> None:
    """target=: one position [x, y, z] or a list of them (finite numbers), else one line."""
    def point(p):
        return isinstance(p, (list, tuple)) and len(p) == 3 and all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v) for v in p)

    if not (point(targets) or (isinstance(targets, (list, tuple)) and targets and all(point(p) for p in targets))):
        raise EvalError(f"target={targets!r} is not allowed: use one position [x,y,z] or a list of them")


def resolve_run(client, ref: str) -> tuple[str, str | None]:
    """(run id, model URI or None) of ``ref``: a run id, ``runs:/<id>/<path>`` or ``models:/<name>/<version|alias>``."""
    model_uri = None
    if ref.startswith("runs:/"):
        run_id, model_uri = ref[len("runs:/"):].split("/", 1)[0], ref
    elif ref.startswith("models:/"):
        rest = ref[len("models:/"):]
        name, _, ver = rest.partition("/")
        if not name or not ver:
            raise EvalError(f"run={ref}: a model URI is models:/<name>/<version or alias>")
        try:
            mv = (client.get_model_version(name, ver) if ver.isdigit() else
                  client.get_model_version_by_alias(name, ver.lstrip("@")))
        except Exception:
            raise EvalError(f"run={ref}: no such registered model version") from None
        run_id, model_uri = mv.run_id, ref
    else:
        run_id = ref
    if not re.fullmatch(r"[0-9a-f]{32}", run_id or ""):
        raise EvalError(f"run={ref}: not a run id (32 hex digits) or a runs:/ or models:/ URI")
    try:
        client.get_run(run_id)
    except Exception:
        raise EvalError(f"run={ref}: no such run in the store") from None
    return run_id, model_uri


def _run_config(rlog) -> dict:
    from omegaconf import OmegaConf

    blob = rlog.download("config.yaml")
    if blob is None:
        raise EvalError(f"run {rlog.run_id} has no config.yaml: not a gpsexp seed run")
    cfg = OmegaConf.to_container(OmegaConf.create(blob.decode()), resolve=True)
    if not isinstance(cfg, dict) or "task" not in cfg or "algo" not in cfg:
        raise EvalError(f"run {rlog.run_id}: its config.yaml has no task and algo: not a gpsexp seed run")
    return cfg


def _checkpoint(client, rlog, iteration: int | None = None) -> tuple[int, dict]:
    """(iteration, contents) of the run's checkpoints/iter_XXXX.ckpt of ``iteration`` (None: the
    last one)."""
    from gpsexp import checkpoint

    try:
        names = [a.path for a in client.list_artifacts(rlog.run_id, "checkpoints")]
    except Exception as exc:
        raise EvalError(f"run {rlog.run_id}: cannot list its checkpoints ({exc})") from None
    its = sorted(int(m.group(1)) for p in names if (m := re.search(r"iter_(\d+)\.ckpt$", p)))
    if not its:
        raise EvalError(f"run {rlog.run_id} has no checkpoints/iter_*.ckpt: nothing to evaluate")
    if iteration is not None and iteration not in its:
        shown = ", ".join(map(str, its)) if len(its) <= 12 else ", ".join(map(str, its[:5] + ["..."] + its[-5:]))
        raise EvalError(f"iteration={iteration} is not allowed: run {rlog.run_id} keeps the checkpoints of "
                        f"iterations {shown}")
    it = its[-1] if iteration is None else iteration
    return it, checkpoint.loads(rlog.download(f"checkpoints/iter_{it:04d}.ckpt"))


class _ModelPolicy:
    """The logged MLflow model's mean action plus the checkpoint's noise: act(obs, xi)."""

    def __init__(self, module, std: np.ndarray, dO: int):
        import torch

        self.module, self.std, self.torch = module, np.asarray(std, dtype=np.float64), torch
        self.dO, self.dU, self.cov = int(dO), len(self.std), np.diag(self.std ** 2)

    def mean(self, obs: np.ndarray) -> np.ndarray:
        """Mean actions for obs (dO,) -> (1, dU), or (..., dO) -> (..., dU)."""
        obs = np.asarray(obs, dtype=np.float64)
        o = obs.reshape(-1, obs.shape[-1])
        x = np.repeat(o, 2, axis=0) if o.shape[0] == 1 else o  # the exported graph's batch size is fixed at 2
        with self.torch.no_grad():
            out = self.module(self.torch.as_tensor(x))
        u = np.asarray(out.detach().numpy() if hasattr(out, "detach") else out, dtype=np.float64)[: o.shape[0]]
        return u if obs.ndim < 2 else u.reshape(obs.shape[:-1] + (self.dU,))

    def act(self, obs: np.ndarray, xi: np.ndarray | None = None) -> np.ndarray:
        u = self.mean(obs)[0]
        return u if xi is None else u + self.std * np.asarray(xi)


def load_policy(ckpt: dict, model_uri: str | None = None, tracking_uri: str | None = None):
    """The run's policy of a checkpoint (a NumpyPolicy: the kept best one of a ``keep_best`` run,
    else the last), or of a model URI with the checkpoint's std; None when the checkpoint holds
    controllers only."""
    if "policy" not in ckpt or "policy_config" not in ckpt:
        return None
    from gpsexp.policy import GaussianMLP

    arrays = ckpt.get("best_policy", ckpt["policy"])
    net = GaussianMLP(**ckpt["policy_config"]).load_arrays(arrays)
    npol = net.numpy_policy()
    if model_uri is None:
        return npol
    import mlflow
    import mlflow.pytorch

    from gpsexp.tracking import fluent_uri

    try:
        with fluent_uri(tracking_uri or mlflow.get_tracking_uri()):
            module = mlflow.pytorch.load_model(model_uri)
    except Exception as exc:
        raise EvalError(f"run={model_uri}: cannot load the model ({str(exc).splitlines()[0][:200]})") from None
    cfg = ckpt["policy_config"]
    model = _ModelPolicy(module, np.exp(np.asarray(arrays["log_std"], dtype=np.float64)), net.dO)
    if net.clock:  # a clocked network's model takes the observation and the clock features
        from gpsexp.policy.clock import ClockedPolicy

        return ClockedPolicy(model, int(cfg["horizon"]), net.clock)
    return model


def target_conditions(task_cfg: dict, targets) -> list[dict]:
    """Test conditions for ``target=``: copies of the first training condition, each with the
    target moved to one position (module docstring, 1)."""
    pts = np.asarray(targets, dtype=np.float64)
    if pts.ndim == 1:
        pts = pts[None]
    if pts.ndim != 2 or pts.shape[1] != 3 or not np.all(np.isfinite(pts)):
        raise EvalError(f"target={targets!r}: give one position [x, y, z] or a list of them")
    base = dict(task_cfg["conditions"][0])
    bodies = sorted({k for c in task_cfg["conditions"] for k in (c.get("body_pos") or {})})
    if len(bodies) == 1:
        kind, name = "body_pos", bodies[0]
    elif task_cfg.get("target_site"):
        kind, name = "site_pos", task_cfg["target_site"]
    else:
        raise EvalError("target=: this task has no target_site and no single moved body; give task.test_conditions")
    out = []
    for p in pts:
        c = {k: (dict(v) if isinstance(v, dict) else v) for k, v in base.items()}
        c[kind] = {**(c.get(kind) or {}), name: [float(v) for v in p]}
        out.append(c)
    return out


def _task_config(cfg: dict, task_over: list[str], targets) -> dict:
    from omegaconf import OmegaConf

    task_cfg = cfg["task"]
    if task_over:
        base = OmegaConf.create({"task": task_cfg})
        OmegaConf.set_struct(base, True)
        for item in task_over:
            key, _, val = item.partition("=")
            try:
                OmegaConf.update(base, key, OmegaConf.from_dotlist([f"v={val}"]).v, merge=False)
            except Exception:
                keys = ", ".join(sorted(task_cfg))
                raise EvalError(f"unknown override key {key!r}: the task has {keys}") from None
        task_cfg = OmegaConf.to_container(base, resolve=True)["task"]
    if targets is not None:
        task_cfg = {**task_cfg, "test_conditions": target_conditions(task_cfg, targets)}
    return task_cfg


def evaluate(task, policy, controllers, rollouts: int, seed: int, sigma: float, progress=None) -> dict:
    """{label: {"X": noise-free rollout (T, dX), "metric": its metric, "noisy": metrics (K,),
    "falls": int or None}} for every training and test condition; ``progress(label, seconds,
    metric)`` after each condition."""
    from gpsexp.sampling import sample_controller, sample_policy, smooth_noise

    rng = np.random.default_rng(seed)
    out = {}
    for i, (label, cond) in enumerate(task.conditions_by_label().items()):
        t0 = time.perf_counter()
        xi = np.concatenate([np.zeros((1, task.T, task.dU)),
                             smooth_noise(rng, rollouts, task.T, task.dU, sigma) if rollouts else
                             np.zeros((0, task.T, task.dU))])
        if policy is not None:
            b = sample_policy(task, cond, policy, xi)
        else:
            b = sample_controller(task, cond, controllers[i], xi)
        extras = task.metric_extras(b.X[1:], cond) if rollouts else {}
        falls = int(round(extras["fall_fraction"] * rollouts)) if "fall_fraction" in extras else None  # a fall rule
        out[label] = {"X": b.X[0], "metric": float(b.metric[0]), "noisy": np.asarray(b.metric[1:], dtype=np.float64),
                      "falls": falls}
        if progress is not None:
            progress(label, time.perf_counter() - t0, out[label]["metric"])
    return out


def _success_share(task, values: np.ndarray) -> float | None:
    s = task.metric_success
    if s is None or values.size == 0:
        return None
    return float(np.mean(values >= s) if task.metric_goal == "max" else np.mean(values <= s))


def main(argv: list[str] | None = None) -> int:
    from gpsexp.commandline import help_text
    from gpsexp.schema.commands import EvalConfig

    argv = sys.argv[1:] if argv is None else list(argv)
    if any(a in ("-h", "--help") for a in argv):
        print(help_text("gpsexp-eval", EvalConfig, EXAMPLES, "task.<key>=value: change the run's task (the keys "
                        "gpsexp takes for task.)"))
        return 0
    try:
        return _main(argv)
    except EvalError as exc:
        print(f"gpsexp-eval: error: {exc}", file=sys.stderr)
        return 2


def _main(argv: list[str]) -> int:
    opts, task_over = parse_args(argv)
    from mlflow.tracking import MlflowClient

    from gpsexp import tracking
    from gpsexp.lingauss import LinearGaussianController
    from gpsexp.report.store import ReportError, check_store
    from gpsexp.tasks import make_task

    uri = tracking.resolve_uri(opts["tracking_uri"], opts["output_root"])
    try:
        check_store(uri)
    except ReportError as exc:
        raise EvalError(str(exc)) from None
    client = MlflowClient(uri)
    run_id, model_uri = resolve_run(client, opts["run"])
    run = client.get_run(run_id)
    rlog = tracking.RunLog(uri, run_id, client)
    cfg = _run_config(rlog)
    task_cfg = _task_config(cfg, task_over, opts["target"])
    try:
        task = make_task(task_cfg)
    except (ValueError, TypeError, KeyError) as exc:
        raise EvalError(f"task config: {' '.join(str(exc).split())[:300]}") from None
    it, ckpt = _checkpoint(client, rlog, opts.get("iteration"))
    policy = load_policy(ckpt, model_uri, uri)
    controllers = None
    if policy is None:
        if "ctrl" not in ckpt:
            raise EvalError(f"run {run_id} has no policy and no controllers in its checkpoint")
        if model_uri is not None:
            raise EvalError(f"run={opts['run']}: run {run_id} has no policy model (algo={cfg['algo'].get('name')})")
        controllers = [LinearGaussianController.from_state_dict(d) for d in ckpt["ctrl"]]
        trained = cfg["task"]
        if (task_cfg.get("conditions") != trained.get("conditions") or task_cfg.get("test_conditions")
                or len(controllers) != len(task.conditions)):
            raise EvalError(f"run {run_id} (algo={cfg['algo'].get('name')}) has one controller per training condition, "
                            f"no policy: it can only be evaluated on its own {len(controllers)} training condition(s)")
    total = int(cfg.get("iterations", it))
    status = run.info.status
    if opts.get("iteration") is not None:
        note = f" (the kept checkpoint asked for; the run is {status})"
    else:
        note = "" if status == "FINISHED" and it == total else f" (the run is {status}: its last checkpoint)"
    if "best_iteration" in ckpt:
        note += f"; its kept policy, of iteration {int(ckpt['best_iteration'])}"
    n_cond = len(task.conditions_by_label())
    print(f"gpsexp-eval: run {run_id} ({cfg['task']['name']} / {cfg['algo'].get('name')}), iteration {it} of {total}"
          f"{note}; {opts['rollouts']} noisy rollouts per condition", flush=True)
    print(f"gpsexp-eval: {n_cond} condition(s) x (1 noise-free + {opts['rollouts']} noisy) = "
          f"{n_cond * (1 + int(opts['rollouts']))} rollouts of {task.T} steps"
          f"{', then an animation per condition' if opts['video'] else ''}", flush=True)
    t0 = time.perf_counter()
    from gpsexp.schema import LQRConfig

    sigma = float(cfg["algo"].get("noise_sigma", LQRConfig.noise_sigma) or 0.0)
    done = iter(range(1, n_cond + 1))

    def progress(label, seconds, value):
        print(f"  rollouts {next(done)}/{n_cond} {label}: {task.metric_name} {value:.4f} (noise-free), "
              f"{seconds:.1f} s", flush=True)

    res = evaluate(task, policy, controllers, int(opts["rollouts"]), int(opts["seed"]), sigma, progress)
    return _log_and_print(client, uri, run, cfg, task, task_cfg, it, opts, res, time.perf_counter() - t0)


def _log_and_print(client, uri, run, cfg, task, task_cfg, it, opts, res, seconds) -> int:
    from omegaconf import OmegaConf

    from gpsexp import tracking
    from gpsexp.animation import default_stride, rollout_gif

    metric = task.metric_name
    tags = {"gpsexp.role": "eval", "gpsexp.evaluates": run.info.run_id, "gpsexp.evaluated_iteration": str(it),
            "task": str(task_cfg.get("name")), "algo": str(cfg["algo"].get("name")), "mlflow.runName": f"eval {run.info.run_name}"}
    ev = client.create_run(run.info.experiment_id, tags=tags)
    elog = tracking.RunLog(uri, ev.info.run_id, client)
    elog.params({**tracking.flatten({"task": task_cfg}), "rollouts": str(opts["rollouts"]), "seed": str(opts["seed"]),
                 "evaluated_run": run.info.run_id, "evaluated_iteration": str(it)})
    elog.text(OmegaConf.to_yaml(OmegaConf.create({"task": task_cfg, "eval": {k: v for k, v in opts.items()}})), "config.yaml")
    metrics, rows, skipped = {}, [], False
    conds = {c.label: c for c in list(task.conditions) + list(task.test_conditions)}
    for label, r in res.items():
        metrics[f"eval_{metric}/{label}"] = r["metric"]
        row = {"condition": label, "noise-free": f"{r['metric']:.4f}", "mean": "-", "std": "-", "success": "-", "falls": "-"}
        if r["noisy"].size:
            metrics[f"eval_{metric}_mean/{label}"] = float(r["noisy"].mean())
            metrics[f"eval_{metric}_std/{label}"] = float(r["noisy"].std())
            row.update(mean=f"{r['noisy'].mean():.4f}", std=f"{r['noisy'].std():.4f}")
            share = _success_share(task, r["noisy"])
            if share is not None:
                metrics[f"eval_{metric}_success/{label}"] = share
                row["success"] = f"{share:.2f}"
        if r["falls"] is not None:
            metrics[f"eval_falls/{label}"] = float(r["falls"])
            row["falls"] = f"{r['falls']}/{r['noisy'].size}"
        rows.append(row)
        if opts["video"] and not skipped:
            k = int(opts["video_stride"] or default_stride(task.T))
            t0 = time.perf_counter()
            print(f"  animation {len(rows)}/{len(res)} {label} ...", end="", flush=True)
            gif = rollout_gif(task, conds[label], r["X"], k)
            if gif is None:
                print(" skipped")
                print("gpsexp-eval: animations skipped: offscreen rendering is unavailable", file=sys.stderr)
                skipped = True
            else:
                elog.bytes(gif, f"animations/{label}.gif")
                print(f" {len(gif) / 1e6:.1f} MB, {time.perf_counter() - t0:.1f} s", flush=True)
    elog.metrics(metrics, step=it)
    elog.status("FINISHED")
    heads = ["condition", "noise-free", "mean", "std", "success", "falls"]
    width = {h: max(len(h), *(len(r[h]) for r in rows)) for h in heads}
    print(f"\n{metric} ({'higher' if task.metric_goal == 'max' else 'lower'} is better; success: "
          f"{task.metric_success}), {seconds:.1f} s")
    print("  ".join(h.rjust(width[h]) for h in heads))
    for r in rows:
        print("  ".join(r[h].rjust(width[h]) for h in heads))
    print(f"\neval run {ev.info.run_id} (tag gpsexp.evaluates={run.info.run_id}); browse with: "
          f"{tracking.ui_command(uri, run.info.experiment_id)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
