"""Summaries and console: logging set-up, progress lines, the seed table, aggregates, job results and the multirun table."""
from __future__ import annotations

import json
import logging
import logging.handlers
import math
import sys
from pathlib import Path

import numpy as np
from omegaconf import DictConfig, OmegaConf

from gpsexp import tracking, watch
from gpsexp.runner.common import RESULT_FILE, SWEEP_FILE, SeedResult, log, quiet_third_party
from gpsexp.runner.context import hydra_cfg, job_label, override_key


try:
    from hydra.experimental.callback import Callback as _Callback
except ImportError:  # pragma: no cover
    _Callback = object


# -- logging ---------------------------------------------------------------------------------
def ensure_console() -> None:
    """Outside Hydra (run() called from Python) nobody configured logging: progress to stdout."""
    quiet_third_party()
    if not logging.getLogger().handlers and not log.handlers:
        h = logging.StreamHandler(sys.stdout)
        h.setFormatter(logging.Formatter("%(message)s"))
        log.addHandler(h)
        log.setLevel(logging.INFO)


def worker_logging(queue) -> None:
    """In a worker process: the gpsexp logger sends every record to the launcher's queue only."""
    for h in list(log.handlers):
        log.removeHandler(h)
    log.addHandler(logging.handlers.QueueHandler(queue))
    log.setLevel(logging.INFO)
    log.propagate = False
    quiet_third_party()


class ToLogger(logging.Handler):
    """In the launcher: hand records from the workers to the local logger of the same name
    (so they reach Hydra's console and log file handlers). ``first``: called before the first
    record is handed on."""

    def __init__(self, first=None):
        super().__init__()
        self.first = first

    def emit(self, record: logging.LogRecord) -> None:
        if self.first is not None:
            self.first, first = None, self.first
            first()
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


def seed_curve(client, run_id: str) -> dict[int, dict]:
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


def aggregate_parent(client, uri: str, parent_id: str, seeds: list[int], children: dict) -> dict[int, dict]:
    """Mean/std curves over the FINISHED seeds on the parent, aligned by step; tags which seeds
    are in. Returns the curves of the finished seeds."""
    status = {s: client.get_run(children[s]).info.status for s in seeds}
    done = [s for s in seeds if status[s] == "FINISHED"]
    curves = {s: seed_curve(client, children[s]) for s in done}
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


def final_stats(results: list[SeedResult], metric: str) -> tuple[float, float, int]:
    finals = [r.rows[-1][metric] for r in results if r.status == "FINISHED" and r.rows and metric in r.rows[-1]]
    if not finals:
        return math.nan, math.nan, 0
    return (*mean_std(np.array(finals, dtype=float)), len(finals))


def write_job_result(resolved: dict, results: list[SeedResult], metric: str, parent_id: str, status: str) -> None:
    """Inside a Hydra job: one-line JSON result in the job directory (read by MultirunSummary)."""
    hc = hydra_cfg()
    if hc is None:
        return
    mean, std, n = final_stats(results, metric)
    _write_result(hc, {"task": resolved["task"]["name"], "algo": resolved["algo"]["name"],
                       "prior": resolved["prior"]["name"], "samples": resolved["samples"], "seeds": len(results),
                       "finished": n, "metric": metric, "final_mean": mean, "final_std": std,
                       "parent_run_id": parent_id, "status": status})


def write_job_error(message: str) -> None:
    """Inside a Hydra multirun job that was refused before any run existed (a bad config for this
    combination, e.g. PILCO on the octopus): the error as the job's result, for MultirunSummary."""
    hc = hydra_cfg()
    if hc is not None:
        _write_result(hc, {"status": "REFUSED", "error": message})


def _write_result(hc, res: dict) -> None:
    """The job's one-line JSON result (RESULT_FILE in its directory), labelled with its overrides."""
    res = {"label": job_label() or " ".join(hc.overrides.task), **res}
    try:
        (Path(hc.runtime.output_dir) / RESULT_FILE).write_text(json.dumps(res) + "\n")
    except OSError as exc:
        log.warning(f"could not write {RESULT_FILE}: {exc}")


def _cell(row: dict, key: str) -> str:
    """A summary cell: the value, and for the kept policy (``keep_best``) the iteration it came from."""
    if key.startswith("best_policy_") and "best_policy_iteration" in row:
        return f"{row[key]:.4f}@{int(row['best_policy_iteration'])}"
    return f"{row[key]:.4f}"


def summary_lines(results: list[SeedResult], metric: str, goal: str, stall: dict | None = None) -> list[str]:
    """The per-seed table: final and best of the samples' metric, and, for a policy run, the
    policy's final noise-free metric on the training (``policy``) and test (``test``) conditions
    and, with ``keep_best``, the kept policy's value and iteration (``kept``); then one line per
    seed whose policy stalled (``stall``: {"margin", "window", "success"}, gpsexp.watch)."""
    extra = [(k, label) for k, label in ((f"policy_{metric}", "policy"), (f"test_{metric}", "test"),
                                         (f"best_policy_{metric}", "kept"))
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
        cols = "".join(f" {_cell(r.rows[-1], k):>10}" if r.rows and k in r.rows[-1] else f" {'-':>10}" for k, _ in extra)
        lines.append(f"{r.seed:>5}  {r.status:<9} {r.run_id:<34} {final:>22} {best:>10}{cols} {samples:>8}")
        msg = watch.check_rows(r.rows, metric, goal, stall)
        if msg:
            notes.append(f"seed {r.seed}: {msg}")
    return lines + notes


def print_summary(results: list[SeedResult], metric: str, goal: str, uri: str, parent_id: str,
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
            swept = [override_key(o.input_line) for o in parsed if o.is_sweep_override()]
            swept += [override_key(str(k)) for k in (config.hydra.sweeper.get("params") or {})]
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
        failed = any(r is None or r.get("status") != "FINISHED" for r in results)
        table = summary_table(results, labels)
        print(f"\nmultirun summary ({len(jobs)} jobs, {sweep_dir}):\n{table}", flush=True)
        try:
            (sweep_dir / "summary.txt").write_text(table + "\n")
        except OSError:
            pass
        if failed:  # the multirun's outcome is the command's exit code, not state left in this process
            raise SystemExit(1)
