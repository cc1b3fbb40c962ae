"""Curves and tables from MLflow runs (the data behind Figures 1 and 2).

    gpsexp-report [--experiment gpsexp] [--task peg2d ...] [--run PARENT_ID ...] [--out outputs/figures]
                  [--tracking-uri URI | --output-root outputs] [--yscale auto|log|linear]
                  [--threshold [TASK:]METRIC=VALUE ...]

Per task, the task metric against cumulative samples, one curve per configuration (task, algo,
prior, prior window, samples per iteration); test-condition curves dashed where they exist.
Writes ``<task>.png`` and ``summary.csv`` into ``--out``.

Which runs a curve uses (the rules, in order):

1. A *launch* is one parent run and its seed runs (tag ``mlflow.parentRunId``). A curve uses the
   seed runs of exactly one launch, and of those only the FINISHED ones that logged the task
   metric; the legend says ``(2/3 seeds)`` when seeds are unfinished, failed or missing (the total
   is the parent's ``seeds`` param), ``(3 seeds)`` when all finished.
2. Seeds are aligned by MLflow ``step`` (the iteration), not by list position: the curve has the
   steps that every used seed logged (``samples`` and the metric); a value a seed lacks at such a
   step is left out of the mean (NaN-aware).
3. When a configuration was launched several times, the launch drawn is the one with the most used
   seeds, then the most aligned iterations, then the latest start; ``--run PARENT_ID``
   (repeatable) draws that launch for its configuration instead. The parent run id of each curve is
   printed and written to ``summary.csv`` (``parent_run``).
4. Line: arithmetic mean over the used seeds; band: min-max over the used seeds (written in the
   figure). The y axis is logarithmic when the metric is minimized towards 0 (a distance to a
   target) and the mean curves span more than ``LOG_DECADES`` decades; distances travelled stay
   linear; ``--yscale`` forces either.

The summary table per curve: final metric mean and std over seeds (population std, ddof=0, as the
parent runs' ``*_std``), best mean, samples at which the mean curve first reaches the success
threshold (``THRESHOLDS``; per seed: how many reach it and the range of their samples), wall time
per iteration (``time/iteration_s``; older runs logged ``time_iteration_s``: either is read) and
its sampling / fitting / optimization parts, the parent run, seeds used and total, and how many
launches of the configuration exist.

The store is only read: a SQLite file that does not exist, a directory that is no MLflow store, an
unreachable server or an unknown experiment give one line ``gpsexp-report: error: ...`` and exit
code 2, and no file is created.
"""
from __future__ import annotations

import argparse
import math
import sys
import urllib.parse
import urllib.request
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gpsexp import tracking

__all__ = ["ReportError", "THRESHOLDS", "LOG_DECADES", "Launch", "Curve", "check_store", "load_launches",
           "choose_launch", "align", "collect", "curve_label", "use_log_scale", "figure", "summary_rows",
           "main"]

_METRICS = ("target_distance", "distance_travelled")

# Success threshold per task metric: metric name -> (goal, threshold). "min": reached when the
# metric is <= threshold, "max": when >= threshold. Override with --threshold [task:]metric=value.
THRESHOLDS: dict[str, tuple[str, float]] = {
    # peg: tip within 1 cm of the slot bottom (the slot is 0.15 deep); octopus, reach2d: of the target
    "target_distance": ("min", 0.01),
    # swimmer: 1 m travelled in the 20 s episode
    "distance_travelled": ("max", 1.0),
}

LOG_DECADES = 1.5  # auto log-scale y axis when max/min of the mean curves exceeds 10**LOG_DECADES

# summary column -> metric names, newest first (COMMON.md `time/...`; older runs `time_..._s`)
_TIMES = {
    "time_iteration_s": ("time/iteration_s", "time_iteration_s"),
    "time_sample_s": ("time/sample_s", "time_sample_s"),
    "time_fit_s": ("time/fit_s", "time_fit_s"),
    "time_opt_s": ("time/opt_s", "time_opt_s"),
}

BAND_NOTE = "line: mean over seeds; band: min-max over seeds"


class ReportError(RuntimeError):
    """The report cannot be made (one-line message; exit code 2)."""


# -- the store, read only ---------------------------------------------------------------------
def _local_path(uri: str) -> Path | None:
    """The local directory of a file store URI (``file:...`` or a plain path), else None."""
    if uri.startswith("file:"):
        return Path(urllib.request.url2pathname(urllib.parse.urlparse(uri).path))
    if "://" not in uri:
        return Path(uri)
    return None


def _what_exists(d: Path) -> str:
    """What in directory d looks like an MLflow store, for error messages."""
    if not d.is_dir():
        return f"{d} does not exist either" if not d.exists() else f"{d} is not a directory"
    found = sorted(p.name for p in d.glob("*.db")) + sorted(
        p.name + "/" for p in d.iterdir() if p.is_dir() and p.name == "mlruns")
    if not found:
        return f"{d} holds no *.db file and no mlruns/ directory"
    hints = []
    for name in found:
        if name.endswith(".db"):
            hints.append(f"--tracking-uri sqlite:///{(d / name).resolve()}")
        else:
            hints.append(f"--tracking-uri {(d / name).resolve()}")
    return f"found in {d}: {', '.join(found)} (e.g. {hints[0]})"


def check_store(uri: str) -> None:
    """ReportError unless uri names an existing MLflow store; never creates anything.

    MlflowClient would create a missing SQLite file (with schema) or file-store directory, so the
    checks run before any client exists: a sqlite file must exist and hold MLflow's tables, a file
    store directory must hold an experiment (``*/meta.yaml``), a server must answer ``/health``."""
    if uri.startswith(("http://", "https://")):
        try:
            tracking.check_reachable(uri)  # a GET of /health: no side effects
        except tracking.TrackingError as exc:
            raise ReportError(str(exc)) from None
        return
    if uri.startswith("sqlite:"):
        if not uri.startswith("sqlite:///") or uri == "sqlite:///:memory:":
            raise ReportError(f"tracking URI {uri}: not a SQLite file; use sqlite:///path/to/mlflow.db")
        path = Path(uri[len("sqlite:///"):])
        if not path.exists():
            raise ReportError(f"no MLflow store at {uri}: {path} does not exist; {_what_exists(path.parent)}")
        if not path.is_file():
            raise ReportError(f"no MLflow store at {uri}: {path} is not a file; {_what_exists(path)}")
        import sqlite3

        try:
            con = sqlite3.connect(f"{path.resolve().as_uri()}?mode=ro", uri=True)
            try:
                tables = {r[0] for r in con.execute("select name from sqlite_master where type='table'")}
            finally:
                con.close()
        except sqlite3.Error as exc:
            raise ReportError(f"no MLflow store at {uri}: {path} is not a SQLite database ({exc})") from None
        if "experiments" not in tables or "runs" not in tables:
            raise ReportError(f"no MLflow store at {uri}: {path} is a SQLite file without MLflow's tables")
        return
    path = _local_path(uri)
    if path is not None:
        if not path.is_dir():
            state = "does not exist" if not path.exists() else "is not a directory"
            raise ReportError(f"no MLflow store at {uri}: {path} {state}; {_what_exists(path.parent)}")
        if not any(path.glob("*/meta.yaml")):
            raise ReportError(f"no MLflow file store at {uri}: {path} holds no experiment (*/meta.yaml); "
                              f"{_what_exists(path)}")
    # other schemes (postgresql, mysql, databricks, ...): left to MLflow


def _client_and_experiment(uri: str, experiment: str):
    from mlflow.tracking import MlflowClient

    try:
        client = MlflowClient(uri)
        exp = client.get_experiment_by_name(experiment)
        if exp is None or exp.lifecycle_stage == "deleted":
            names = sorted(e.name for e in client.search_experiments())
            raise ReportError(f"no experiment {experiment!r} at {uri}; experiments there: "
                              f"{', '.join(names) if names else 'none'}")
    except ReportError:
        raise
    except Exception as exc:  # e.g. MLflow refusing a file store, an old schema
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ReportError(f"cannot read the MLflow store at {uri}: {first}") from None
    return client, exp


# -- launches and curves ------------------------------------------------------------------------
def _int(v, default=None):
    try:
        return int(v)
    except (TypeError, ValueError):
        return default


@dataclass
class Launch:
    """One parent run with its seed runs; `hist` holds the loaded metric histories per seed run id:
    {run_id: {key: {step: value}}} (only the usable, FINISHED seeds are loaded)."""

    parent_run: str
    task: str
    algo: str
    prior: str
    window: int | None  # prior.window (prior=none / window), None when the prior has none
    samples: int
    metric: str
    goal: str
    seeds_total: int
    start_time: int
    seed_runs: list = field(default_factory=list)
    hist: dict = field(default_factory=dict)

    @property
    def config(self) -> tuple:
        return (self.task, self.algo, self.prior, self.window, self.samples)

    @property
    def finished(self) -> list:
        return [r for r in self.seed_runs if r.info.status == "FINISHED"]

    @property
    def used(self) -> list[str]:
        """Run ids of the seeds a curve uses: FINISHED with samples and the metric logged."""
        return [r.info.run_id for r in self.finished
                if self.hist.get(r.info.run_id, {}).get("samples") and self.hist[r.info.run_id].get(self.metric)]

    @property
    def steps(self) -> np.ndarray:
        return align([self.hist[i] for i in self.used], (), base=("samples", self.metric))[0]


def _history(client, run_id: str, key: str) -> dict[int, float]:
    """{step: value}; a step logged twice (a re-logged resume) keeps the latest value."""
    out: dict[int, float] = {}
    for m in sorted(client.get_metric_history(run_id, key), key=lambda m: (m.step, m.timestamp)):
        out[int(m.step)] = float(m.value)
    return out


def _keys_to_load(run, metric: str) -> list[str]:
    have = set(run.data.metrics)
    wanted = ["samples", metric, f"test_{metric}"] + [k for names in _TIMES.values() for k in names]
    return [k for k in wanted if k in have]


def load_launches(client, exp_id: str, tasks: list[str] | None = None) -> list[Launch]:
    """All launches of the experiment (optionally of these tasks), with the `samples` and metric
    histories of their FINISHED seeds loaded (enough to choose among launches)."""
    runs = client.search_runs([exp_id], filter_string="tags.`gpsexp.role` = 'seed'", max_results=50000)
    by_parent: dict = defaultdict(list)
    for r in runs:
        if tasks and r.data.tags.get("task") not in tasks:
            continue
        by_parent[r.data.tags.get("mlflow.parentRunId", r.info.run_id)].append(r)
    launches = []
    for pid, rs in by_parent.items():
        rs.sort(key=lambda r: _int(r.data.tags.get("seed"), 0))
        t, params = rs[0].data.tags, rs[0].data.params
        try:
            parent = client.get_run(pid)
            pparams, start = parent.data.params, parent.info.start_time
        except Exception:  # parent deleted or a hand-made run: the seed runs are all there is
            pparams, start = {}, max(r.info.start_time for r in rs)
        metric = params.get("task.metric.name") or next(
            (m for m in _METRICS if any(m in r.data.metrics for r in rs)), _METRICS[0])
        goal = ("max" if params.get("task.metric.type") == "displacement" else "min") \
            if "task.metric.type" in params else THRESHOLDS.get(metric, ("min", None))[0]
        prior = t.get("prior", "?")
        window = _int(params.get("prior.window")) if prior in ("none", "window") else None
        total = max(_int(pparams.get("seeds"), 0) or _int(params.get("seeds"), 0) or 0, len(rs))
        la = Launch(pid, t.get("task", "?"), t.get("algo", "?"), prior, window, _int(t.get("samples"), 0),
                    metric, goal, total, int(start or 0), rs)
        for r in la.finished:
            la.hist[r.info.run_id] = {k: _history(client, r.info.run_id, k) for k in ("samples", metric)
                                      if k in r.data.metrics}
        launches.append(la)
    return launches


def choose_launch(launches: list[Launch]) -> Launch:
    """The launch drawn for one configuration: most used seeds, then most aligned iterations, then
    the latest start."""
    return max(launches, key=lambda la: (len(la.used), len(la.steps), la.start_time))


def align(seed_hists: list[dict], keys, base=("samples",)) -> tuple[np.ndarray, dict]:
    """Seeds aligned by MLflow step.

    seed_hists: per seed {key: {step: value}}. Returns (steps (n,), {key: (n_seeds, n) array})
    where steps are those every seed logged for all `base` keys (sorted), and a seed's value of a
    key at a step it did not log is NaN."""
    if not seed_hists:
        return np.zeros(0, int), {k: np.zeros((0, 0)) for k in keys}
    common = None
    for h in seed_hists:
        for b in base:
            s = set(h.get(b, {}))
            common = s if common is None else common & s
    steps = np.array(sorted(common), dtype=int)
    vals = {k: np.array([[h.get(k, {}).get(int(s), np.nan) for s in steps] for h in seed_hists], dtype=float)
            .reshape(len(seed_hists), len(steps)) for k in keys}
    return steps, vals


@dataclass
class Curve:
    """One configuration's drawn launch, seeds aligned by step.

    values: {key: (seeds_used, n)} for `samples`, the metric, `test_<metric>` and timings (under
    their newest names), NaN where a seed did not log a step."""

    launch: Launch
    n_launches: int
    steps: np.ndarray
    values: dict

    @property
    def seeds_used(self) -> int:
        return len(self.launch.used)

    @property
    def samples(self) -> np.ndarray:
        """Cumulative samples per aligned step (mean over seeds; equal across seeds)."""
        return np.nanmean(self.values["samples"], axis=0)

    def label(self, with_algo: bool = False) -> str:
        la = self.launch
        return curve_label(la.algo if with_algo else None, la.prior, la.window, la.samples,
                           self.seeds_used, la.seeds_total)


def curve_label(algo: str | None, prior: str, window: int | None, samples: int, used: int, total: int) -> str:
    """E.g. "GMM, 5 samples (3 seeds)", "no prior, window 2, 20 samples (2/3 seeds)"."""
    if prior == "gmm":
        p = "GMM"
    elif prior == "none":
        p = "no prior" if not window else f"no prior, window {window}"
    elif prior == "window":
        p = "window prior" if window is None else f"window prior, window {window}"
    else:
        p = f"prior {prior}"
    seeds = f"{used} seed{'s' if used != 1 else ''}" if used == total else f"{used}/{total} seeds"
    return f"{algo + ': ' if algo else ''}{p}, {samples} samples ({seeds})"


def _load_curve(client, la: Launch, n_launches: int) -> Curve:
    used = la.used
    by_id = {r.info.run_id: r for r in la.seed_runs}
    for i in used:
        for k in _keys_to_load(by_id[i], la.metric):
            if k not in la.hist[i]:
                la.hist[i][k] = _history(client, i, k)
    hists = []
    for i in used:  # timings under their newest name, whichever name the run logged
        h = dict(la.hist[i])
        for new, names in _TIMES.items():
            h[new] = next((h[n] for n in names if h.get(n)), {})
        hists.append(h)
    keys = ["samples", la.metric, f"test_{la.metric}", *_TIMES]
    steps, vals = align(hists, keys, base=("samples", la.metric))
    vals = {k: v for k, v in vals.items() if np.isfinite(v).any() or k in ("samples", la.metric)}
    return Curve(la, n_launches, steps, vals)


def collect(uri: str, experiment: str, tasks: list[str] | None = None, runs: list[str] | None = None,
            log=print) -> dict[str, list[Curve]]:
    """{task: [Curve per configuration]} from the store (read only); see the module rules.

    runs: parent run ids to draw for their configurations (else the rule of choose_launch).
    ReportError when the store, the experiment, a --run id or any usable run is missing."""
    check_store(uri)
    client, exp = _client_and_experiment(uri, experiment)
    launches = load_launches(client, exp.experiment_id, tasks)
    unknown = [t for t in tasks or [] if t not in {la.task for la in launches}]
    if unknown or not launches:
        seeds = client.search_runs([exp.experiment_id], filter_string="tags.`gpsexp.role` = 'seed'",
                                   max_results=50000)
        there = sorted({r.data.tags.get("task", "?") for r in seeds})
        if not there:
            raise ReportError(f"no seed runs in experiment {experiment!r} at {uri}")
        raise ReportError(f"no runs of task {', '.join(map(repr, unknown))} in experiment {experiment!r} "
                          f"at {uri}; tasks there: {', '.join(there)}")
    by_config: dict = defaultdict(list)
    for la in launches:
        by_config[la.config].append(la)
    by_id = {la.parent_run: la for la in launches}
    forced: dict = {}
    for rid in runs or []:
        la = by_id.get(rid)
        if la is None:
            seed = next((x for x in launches for r in x.seed_runs if r.info.run_id == rid), None)
            if seed is not None:
                raise ReportError(f"--run {rid} is a seed run; give its parent run id {seed.parent_run}")
            raise ReportError(f"--run {rid}: no launch with that parent run id in experiment {experiment!r} "
                              f"at {uri}{' among tasks ' + ', '.join(tasks) if tasks else ''}")
        if not la.used:
            raise ReportError(f"--run {rid}: none of its {la.seeds_total} seed runs finished")
        if la.config in forced:
            raise ReportError(f"--run {rid} and --run {forced[la.config].parent_run} are launches of one "
                              f"configuration; give one")
        forced[la.config] = la
    out: dict = defaultdict(list)
    for cfg, group in sorted(by_config.items(), key=lambda kv: tuple(map(str, kv[0]))):
        usable = [la for la in group if la.used]
        if not usable:
            log(f"skipped {cfg[0]} {_config_text(cfg)}: none of its {len(group)} launch(es) has a finished "
                f"seed run")
            continue
        la = forced.get(cfg) or choose_launch(usable)
        curve = _load_curve(client, la, len(group))
        if len(curve.steps) == 0:
            log(f"skipped {cfg[0]} {_config_text(cfg)}: its finished seeds share no logged step")
            continue
        out[la.task].append(curve)
        how = ("chosen with --run" if cfg in forced else
               "the only launch" if len(group) == 1 else
               f"of {len(group)} launches: most finished seeds, then most iterations, then latest "
               f"(choose another with --run)")
        log(f"{la.task}: {curve.label(True)}  parent run {la.parent_run}  ({how})")
    if not out:
        raise ReportError(f"no finished seed runs in experiment {experiment!r} at {uri}"
                          f"{' for tasks ' + ', '.join(tasks) if tasks else ''}")
    return dict(out)


def _config_text(cfg: tuple) -> str:
    task, algo, prior, window, samples = cfg
    return f"{algo}: " + curve_label(None, prior, window, samples, 0, 0).rsplit(" (", 1)[0]


# -- figure ---------------------------------------------------------------------------------------
def use_log_scale(means: list[np.ndarray], goal: str, mode: str = "auto") -> bool:
    """Log y axis? mode "log"/"linear" force it; "auto": a metric minimized towards 0 whose mean
    curves are all positive and span more than LOG_DECADES decades (max/min > 10**LOG_DECADES)."""
    if mode not in ("auto", "log", "linear"):
        raise ValueError(f"yscale {mode!r}; allowed: auto, log, linear")
    if mode != "auto":
        return mode == "log"
    v = np.concatenate([np.ravel(m) for m in means]) if means else np.zeros(0)
    v = v[np.isfinite(v)]
    if goal != "min" or v.size == 0 or v.min() <= 0:
        return False
    return math.log10(v.max() / v.min()) > LOG_DECADES


def figure(task: str, curves: list[Curve], yscale: str = "auto"):
    """The task's figure (matplotlib Figure, not shown or saved): per curve the mean over seeds
    (solid; test conditions dashed) and the min-max band over seeds, against cumulative samples."""
    from matplotlib.figure import Figure

    metric = curves[0].launch.metric
    goal = curves[0].launch.goal
    algos = {c.launch.algo for c in curves}
    fig = Figure(figsize=(6.4, 4.4))
    ax = fig.add_subplot()
    means = []
    for c in sorted(curves, key=lambda c: (c.launch.algo, c.launch.prior, c.launch.window or 0, c.launch.samples)):
        label = c.label(with_algo=len(algos) > 1)
        x = c.samples
        for key, style, suffix in ((metric, "-", ""), (f"test_{metric}", "--", ", test conditions")):
            if key not in c.values:
                continue
            v = c.values[key]
            ok = np.isfinite(v).any(axis=0)
            m = np.nanmean(v[:, ok], axis=0)
            line, = ax.plot(x[ok], m, style, label=label + suffix)
            ax.fill_between(x[ok], np.nanmin(v[:, ok], axis=0), np.nanmax(v[:, ok], axis=0),
                            color=line.get_color(), alpha=0.15, linewidth=0)
            means.append(m)
    log = use_log_scale(means, goal, yscale)
    if log:
        ax.set_yscale("log")
    elif metric == "target_distance" and all(np.nanmin(m) >= 0 for m in means):
        ax.set_ylim(bottom=0)
    ax.set_xlabel("samples (rollouts)")
    ax.set_ylabel(metric.replace("_", " "))
    ax.set_title(task if len(algos) > 1 else f"{task} ({next(iter(algos))})")
    ax.grid(alpha=0.3, which="both" if log else "major")
    ax.legend(fontsize=8, title=BAND_NOTE, title_fontsize=7)
    fig.tight_layout()
    return fig


# -- summary ----------------------------------------------------------------------------------
def _g(x) -> float | str:
    return "" if x is None or not np.isfinite(x) else float(f"{x:.4g}")


def _first_reach(x: np.ndarray, v: np.ndarray, goal: str, thr: float):
    """Samples x at the first step where v reaches thr (<= for min, >= for max), or None."""
    hit = (v <= thr) if goal == "min" else (v >= thr)
    hit &= np.isfinite(v)
    return float(x[np.argmax(hit)]) if hit.any() else None


def threshold_for(task: str, metric: str, goal: str, overrides: dict | None = None) -> float | None:
    """The success threshold: --threshold task:metric, else --threshold metric, else THRESHOLDS."""
    overrides = overrides or {}
    for k in (f"{task}:{metric}", metric):
        if k in overrides:
            return overrides[k]
    g, thr = THRESHOLDS.get(metric, (goal, None))
    return thr if g == goal else None


def summary_rows(data: dict[str, list[Curve]], thresholds: dict | None = None) -> list[dict]:
    rows = []
    for task, curves in sorted(data.items()):
        for c in sorted(curves, key=lambda c: (c.launch.algo, c.launch.prior, c.launch.window or 0, c.launch.samples)):
            la, x = c.launch, c.samples
            v = c.values[la.metric]
            m = np.nanmean(v, axis=0)
            final = v[:, -1]
            best = np.max(m) if la.goal == "max" else np.min(m)
            thr = threshold_for(task, la.metric, la.goal, thresholds)
            row = {"task": task, "algo": la.algo, "prior": la.prior, "samples_per_iter": la.samples,
                   "seeds": c.seeds_used, "iterations": len(c.steps), "total_samples": int(round(x[-1])),
                   "metric": la.metric, "seeds_total": la.seeds_total,
                   "prior_window": "" if la.window is None else la.window,
                   "final_mean": _g(np.nanmean(final)), "final_std": _g(np.nanstd(final)),
                   "best_mean": _g(best), "goal": la.goal, "threshold": "" if thr is None else thr,
                   "samples_to_threshold": "", "seeds_reaching": "", "samples_to_threshold_range": ""}
            if thr is not None:
                reach = _first_reach(x, m, la.goal, thr)
                per_seed = [_first_reach(x, s, la.goal, thr) for s in v]
                got = [int(round(s)) for s in per_seed if s is not None]
                row["samples_to_threshold"] = "" if reach is None else int(round(reach))
                row["seeds_reaching"] = f"{len(got)}/{c.seeds_used}"
                row["samples_to_threshold_range"] = ("" if not got else str(got[0]) if min(got) == max(got)
                                                     else f"{min(got)}-{max(got)}")
            for k in _TIMES:
                row[k] = _g(np.nanmean(c.values[k])) if k in c.values else ""
            row["parent_run"] = la.parent_run
            row["launches"] = c.n_launches
            rows.append(row)
    return rows


# -- command line -----------------------------------------------------------------------------
def _threshold_arg(text: str) -> tuple[str, float]:
    key, eq, val = text.partition("=")
    try:
        if not eq or not key:
            raise ValueError
        return key, float(val)
    except ValueError:
        raise argparse.ArgumentTypeError(f"bad --threshold {text!r}; expected [task:]metric=value, "
                                         f"e.g. target_distance=0.05 or octopus:target_distance=0.05") from None


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="gpsexp-report", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog="\n\n".join(__doc__.split("\n\n")[2:]))
    p.add_argument("--experiment", default="gpsexp")
    p.add_argument("--task", action="append", help="only these tasks (repeatable)")
    p.add_argument("--run", action="append", metavar="PARENT_ID",
                   help="draw this launch (parent run id) for its configuration (repeatable)")
    p.add_argument("--out", default="outputs/figures")
    p.add_argument("--output-root", default=None,
                   help="read the SQLite store <output-root>/mlflow.db (default: $MLFLOW_TRACKING_URI, "
                        "else outputs)")
    p.add_argument("--tracking-uri", default=None, help="the store's URI (wins over --output-root)")
    p.add_argument("--yscale", choices=("auto", "log", "linear"), default="auto",
                   help=f"auto: log when a minimized metric spans > {LOG_DECADES} decades")
    p.add_argument("--threshold", action="append", type=_threshold_arg, default=[], metavar="[TASK:]METRIC=VALUE",
                   help="success threshold override (repeatable); defaults: " +
                        ", ".join(f"{k} {'<=' if g == 'min' else '>='} {t}" for k, (g, t) in THRESHOLDS.items()))
    a = p.parse_args(argv)
    # --tracking-uri, else an explicit --output-root (wins over $MLFLOW_TRACKING_URI), else
    # $MLFLOW_TRACKING_URI, else outputs/mlflow.db
    uri = a.tracking_uri or (tracking.resolve_uri(None, "outputs") if a.output_root is None else
                             f"sqlite:///{Path(a.output_root).resolve() / 'mlflow.db'}")
    try:
        data = collect(uri, a.experiment, a.task, a.run)
    except ReportError as exc:
        print(f"gpsexp-report: error: {exc}", file=sys.stderr)
        sys.exit(2)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    for task, curves in sorted(data.items()):
        fig = figure(task, curves, a.yscale)
        fig.savefig(out / f"{task}.png", dpi=120)
        print(f"wrote {out / f'{task}.png'}")
    rows = summary_rows(data, dict(a.threshold))
    (out / "summary.csv").write_text(tracking.csv_text(rows))
    keys = list(rows[0]) if rows else []
    print(" | ".join(keys))
    for r in rows:
        print(" | ".join(str(r.get(k, "")) for k in keys))
    print(f"wrote {out / 'summary.csv'}")


if __name__ == "__main__":
    main()
