"""Figures 1 and 2 of the paper, per-task curves and tables from MLflow runs.

    gpsexp-report [--figure 1|2|tasks|tuning|all ...] [--experiment gpsexp] [--task peg2d ...]
                  [--run PARENT_ID ...] [--out outputs/figures] [--tracking-uri URI | --output-root outputs]
                  [--yscale auto|log|linear] [--threshold [TASK:]METRIC=VALUE ...] [--no-log]

Writes into ``--out`` (``--figure all``, the default, writes all of these):

* ``--figure 1``: ``figure1.png``/``.pdf``, four panels as in the paper's Figure 1 (2D insertion
  peg2d, 3D insertion peg3d, octopus arm octopus, swimming swimmer): the samples' task metric
  (``target_distance`` / ``distance_travelled``) against cumulative samples, one line per method
  configuration, iLQG (true model) as a black horizontal line at its final value, the peg length
  0.5 dotted on the peg panels (above it no insertion is possible), and under each panel a strip
  of our method's renders (algo=lqr, GMM launch first, its first used seed,
  ``renders/<first label>/iter_XXXX.png`` at up to STRIP_IMAGES iterations; a note when the run
  logged none). Table ``figure1_table.csv`` (one row per curve, column ``panel``) and
  ``figure1_table.md`` (one table per panel).
* ``--figure 2``: ``figure2.png``/``.pdf``, panels 2D insertion peg2d_holes, 3D insertion
  peg3d_holes, swimming swimmer, walking walker: the noise-free network policy on the training
  conditions (``policy_<metric>``, solid) and the test conditions (``test_<metric>``, dashed), the
  same quantity for GPS/MDGPS (base.policy_metrics) and the rwr_nn/cem_nn baselines (episodic). On
  the walker the metric is its ``distance_travelled`` (type upright_displacement: a rollout that
  fell counts 0 m); the table adds the final ``policy_fall_fraction``. Tables
  ``figure2_table.csv`` / ``.md`` with the test columns prefixed ``test_``.
* ``--figure tasks``: per task ``<task>.png`` (every configuration; test-condition curves dashed)
  and ``summary.csv`` (one row per curve).
* ``--figure tuning`` (not part of ``all``): ``tuning_table.csv`` (one row per launch) and
  ``tuning_table.md`` (one line per study) of the Optuna studies of ``sweeps/tune_*.yaml``
  (launches tagged ``sweep=tune``; :mod:`gpsexp.tuning`).

Unless ``--no-log``, the files are then logged as artifacts of one new run in the experiment, run
name ``report``, tag ``gpsexp.role=report``, the arguments as params. Report runs are never
launches (launches are built from seed runs only).

Which runs go into which figure (``in_figure``): a launch is in Figure N when its task is one of
the figure's panels and, if its runs carry the tag ``figure`` (a sweep sets it with
``+tags.figure=1``; the runner copies ``tags:`` to every run), N is in that comma list ("1", "2",
"1,2"; any other value, e.g. "none", keeps it out of both figures); without the tag, when its
method is one of the figure's: Figure 1 lqr, reps, reps_pseudo, rwr, cem, pilco, ilqg; Figure 2
gps, mdgps, rwr_nn, cem_nn, reps_nn. The method is the ``algo`` tag, except algo=reps|rwr|cem
with ``algo.policy=nn``, which is ``<algo>_nn``. So GPS runs on a Figure 1 task (e.g. peg2d) are in
neither figure, and swimmer runs go to Figure 1 or 2 by method. A Figure 2 launch that logs no
``policy_<metric>``/``test_<metric>`` is left out with a note.

A *configuration* is (task, method, prior, prior window, samples per iteration, pseudo-samples,
tag ``variant``); the prior and window count only for methods that use the dynamics prior
(PRIOR_ALGOS: lqr, gps, mdgps, reps_pseudo), and iLQG draws no samples. Legends name method,
prior (only those methods) and samples, e.g. "ours (lqr), GMM, 5 samples (3 seeds)", "REPS (20 +
500), GMM (3 seeds)", "RWR, 20 samples (3 seeds)", "iLQG (true model), 3 seeds".

Which runs a curve uses (the rules, in order):

1. A *launch* is one parent run and its seed runs (tag ``mlflow.parentRunId``). A curve uses the
   seed runs of exactly one launch, and of those only the FINISHED ones that logged the task
   metric; the legend says ``(2/3 seeds)`` when seeds are unfinished, failed or missing (the total
   is the parent's ``seeds`` param), ``(3 seeds)`` when all finished.
2. Seeds are aligned by MLflow ``step`` (the iteration), not by list position: the curve has the
   steps that every used seed logged (``samples`` and the metric); a value a seed lacks at such a
   step is left out of the mean (NaN-aware).
3. When a configuration was launched several times, the launch drawn is the one with the most used
   seeds, then the most aligned iterations, then the latest start (among the launches in the
   figure, for Figures 1 and 2); ``--run PARENT_ID`` (repeatable) draws that launch for its
   configuration instead. The parent run id of each curve is printed and written to the tables
   (``parent_run``).
4. Line: arithmetic mean over the used seeds; band: min-max over the used seeds (written in the
   figure). One colour per configuration (``PALETTE``); in Figure 1 a launch tagged ``variant``
   (e.g. ``tuned``, sweeps/figure1_tuned.py) whose configuration without the variant is drawn
   too takes that colour with a dash-dot line. The y axis is logarithmic when the metric is minimized towards 0 (a distance to a
   target) and the mean curves span more than ``LOG_DECADES`` decades; distances travelled stay
   linear; ``--yscale`` forces either.

The tables per curve: final metric mean and std over seeds (each seed's value at the last aligned
step; population std, ddof=0, as the parent runs' ``*_std``), samples at which the mean curve first
reaches the success threshold (``THRESHOLDS``; per seed: how many reach it), on peg panels the
samples at which the mean curve first gets below the peg length 0.5, and the wall time per
iteration (``time/iteration_s``; older runs logged ``time_iteration_s``: either is read).
``summary.csv`` also has the best mean, the range of the seeds' samples to the threshold, the
sampling / fitting / optimization times and how many launches of the configuration exist.

The store is read, and written only for the report run at the end: a SQLite file that does not
exist, a directory that is no MLflow store, an unreachable server, an unknown experiment, task or
``--run`` id, or a requested figure without runs give one line ``gpsexp-report: error: ...`` and
exit code 2, and no file or run is created.
"""
from __future__ import annotations

import argparse
import math
import sys
import textwrap
import urllib.parse
import urllib.request
from collections import defaultdict
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from gpsexp import tracking, tuning
from gpsexp.config import MAXIMIZED_METRIC_TYPES, OBJECTIVES, objective_key

__all__ = ["ReportError", "THRESHOLDS", "LOG_DECADES", "Launch", "Curve", "check_store", "load_launches",
           "choose_launch", "align", "collect", "curve_label", "use_log_scale", "figure", "summary_rows",
           "main", "PRIOR_ALGOS", "FIGURES", "PaperFigure", "PEG_LENGTH", "method_of", "open_launches",
           "forced_launches", "curves_of", "in_figure", "figure_data", "figure_curves", "paper_label", "paper_figure",
           "ours_for_strip", "fetch_renders", "figure_rows", "figure_markdown", "not_drawn", "log_report_run"]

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

# Methods that use the dynamics prior (the prior group): ours (lqr; gps and mdgps for their
# controllers) and REPS (20 + 500) for the dynamics its pseudo-rollouts run through. reps, rwr,
# cem (and their _nn network variants), pilco (GP dynamics) and ilqg (true model) ignore it: their
# legends, tables and configurations carry no prior.
PRIOR_ALGOS = frozenset({"lqr", "gps", "mdgps", "reps_pseudo"})

# legend names (the paper's) and the order methods are listed in
METHOD_NAMES = {"lqr": "ours (lqr)", "gps": "ours (GPS)", "mdgps": "ours (MDGPS)", "reps": "REPS",
                "reps_pseudo": "REPS", "rwr": "RWR", "cem": "CEM", "pilco": "PILCO",
                "ilqg": "iLQG (true model)", "rwr_nn": "RWR", "cem_nn": "CEM", "reps_nn": "REPS"}
_METHOD_ORDER = ("lqr", "gps", "mdgps", "reps", "reps_pseudo", "rwr", "cem", "pilco", "reps_nn", "rwr_nn",
                 "cem_nn", "ilqg")


@dataclass(frozen=True)
class PaperFigure:
    """One of the paper's figures: panels ((task, title), ...) and the methods drawn by default;
    policy: draw the noise-free policy on the training (solid, ``policy_<metric>``) and test
    (dashed, ``test_<metric>``) conditions instead of the samples' ``<metric>``."""

    number: str
    title: str
    panels: tuple
    methods: frozenset
    policy: bool

    @property
    def tasks(self) -> tuple:
        return tuple(t for t, _ in self.panels)

    def only(self, tasks) -> "PaperFigure":
        """The figure with just the panels of ``tasks`` (in the paper's order); all if None."""
        return self if not tasks else replace(self, panels=tuple(p for p in self.panels if p[0] in tasks))


FIGURES = {
    "1": PaperFigure("1", "Figure 1: learning linear-Gaussian controllers",
                     (("peg2d", "2D insertion"), ("peg3d", "3D insertion"), ("octopus", "octopus arm"),
                      ("swimmer", "swimming")),
                     frozenset({"lqr", "reps", "reps_pseudo", "rwr", "cem", "pilco", "ilqg"}), policy=False),
    "2": PaperFigure("2", "Figure 2: neural network policies",
                     (("peg2d_holes", "2D insertion"), ("peg3d_holes", "3D insertion"), ("swimmer", "swimming"),
                      ("walker", "walking")),
                     frozenset({"gps", "mdgps", "reps_nn", "rwr_nn", "cem_nn"}), policy=True),
}

PEG_LENGTH = 0.5  # Section 5.1: "the peg is 0.5 units long": a target_distance above it is no insertion
PEG_TASKS = ("peg2d", "peg3d", "peg2d_holes", "peg3d_holes")
STRIP_IMAGES = 5  # renders per Figure 1 panel strip (evenly spaced over the logged iterations)
_YLABELS = {"peg": "distance peg end - slot bottom", "octopus": "distance to target",
            "swimmer": "distance travelled (m)", "walker": "distance travelled upright (m; fall = 0)"}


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
    method: str = ""  # algo, or <algo>_nn for algo=reps|rwr|cem with algo.policy=nn (see method_of)
    pseudo: int | None = None  # algo=reps_pseudo: algo.pseudo_samples
    figure_tag: str | None = None  # the run tag `figure` (e.g. "1", "2", "1,2", "none"), if set
    variant: str | None = None  # the run tag `variant` with a tuned value (variant_of), if set: its own
    #                             configuration and legend suffix
    variant_tag: str | None = None  # the run tag `variant` itself (tuning's role "default" reads it)
    sweep: str | None = None  # the run tag `sweep` (sweeps/*.yaml set it, e.g. figure1_budget), if set
    params: dict = field(default_factory=dict)  # the parent run's params ({} if it is gone)
    objective_metric: str = ""  # what a tuning launch minimized (config ``objective``): the metric, or
    #                             test_/policy_<metric> for objective=policy (runner.objective_metric)

    def __post_init__(self):
        self.method = self.method or self.algo
        self.objective_metric = self.objective_metric or self.metric

    @property
    def uses_prior(self) -> bool:
        """Does the method use the dynamics prior (prior group)? Only PRIOR_ALGOS do."""
        return self.method in PRIOR_ALGOS

    @property
    def config(self) -> tuple:
        """(task, method, prior, window, samples, pseudo, variant); the prior and window are blank
        for methods that ignore the prior, the samples 0 for iLQG (it draws none)."""
        p = self.uses_prior
        return (self.task, self.method, self.prior if p else "", self.window if p else None,
                0 if self.method == "ilqg" else self.samples, self.pseudo, self.variant or "")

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


def _curve_keys(metric: str) -> list[str]:
    """The per-step keys a Curve holds (besides the timings): samples, the metric of the samples,
    the noise-free policy's on the train / test conditions (Figure 2) and the fall fractions."""
    return ["samples", metric, f"policy_{metric}", f"test_{metric}",
            "fall_fraction", "policy_fall_fraction", "test_fall_fraction"]


def _keys_to_load(run, metric: str) -> list[str]:
    have = set(run.data.metrics)
    wanted = _curve_keys(metric) + [k for names in _TIMES.values() for k in names]
    return [k for k in wanted if k in have]


def method_of(algo: str, params: dict) -> str:
    """The method a seed run ran: its algo tag, except algo=reps|rwr|cem with ``algo.policy=nn``
    (the network of Figure 2 under the Figure 1 config name), which is ``<algo>_nn`` as
    conf/algo/rwr_nn.yaml and cem_nn.yaml name it."""
    if algo in ("reps", "rwr", "cem") and params.get("algo.policy") == "nn":
        return f"{algo}_nn"
    return algo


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
        goal = ("max" if params.get("task.metric.type") in MAXIMIZED_METRIC_TYPES else "min") \
            if "task.metric.type" in params else THRESHOLDS.get(metric, ("min", None))[0]
        prior = t.get("prior", "?")
        window = _int(params.get("prior.window")) if prior in ("none", "window") else None
        total = max(_int(pparams.get("seeds"), 0) or _int(params.get("seeds"), 0) or 0, len(rs))
        algo = t.get("algo", "?")
        method = method_of(algo, params)
        which = pparams.get("objective") or params.get("objective") or "task"
        objective = objective_key(metric, which if which in OBJECTIVES else "task",
                                  any(f"test_{metric}" in r.data.metrics for r in rs))
        la = Launch(pid, t.get("task", "?"), algo, prior, window, _int(t.get("samples"), 0),
                    metric, goal, total, int(start or 0), rs, method=method,
                    pseudo=_int(params.get("algo.pseudo_samples"), 500) if method == "reps_pseudo" else None,
                    figure_tag=t.get("figure"), variant=variant_of(t, params, pparams),
                    variant_tag=t.get("variant") or None,
                    sweep=t.get("sweep") or None, params=dict(pparams), objective_metric=objective)
        for r in la.finished:
            la.hist[r.info.run_id] = {k: _history(client, r.info.run_id, k) for k in ("samples", metric, objective)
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
        """The per-task figure's legend: "GMM, 5 samples (3 seeds)" (with_algo: "lqr: ..."); methods
        that ignore the prior: "rwr: 20 samples (3 seeds)"."""
        la = self.launch
        if not la.uses_prior:
            text = f"{la.method}: {self.samples_per_iter} samples ({seeds_text(self.seeds_used, la.seeds_total)})"
        else:
            text = curve_label(la.method if with_algo else None, la.prior, la.window, la.samples,
                               self.seeds_used, la.seeds_total)
        return text + variant_text(la.variant)

    @property
    def samples_per_iter(self) -> int:
        return 0 if self.launch.method == "ilqg" else self.launch.samples


def curve_label(algo: str | None, prior: str, window: int | None, samples: int, used: int, total: int) -> str:
    """E.g. "GMM, 5 samples (3 seeds)", "no prior, window 2, 20 samples (2/3 seeds)"."""
    return f"{algo + ': ' if algo else ''}{prior_text(prior, window)}, {samples} samples ({seeds_text(used, total)})"


def prior_text(prior: str, window: int | None) -> str:
    """"GMM", "no prior", "no prior, window 2", "window prior, window 3", "prior <name>"."""
    if prior == "gmm":
        return "GMM"
    if prior == "none":
        return "no prior" if not window else f"no prior, window {window}"
    if prior == "window":
        return "window prior" if window is None else f"window prior, window {window}"
    return f"prior {prior}"


def variant_of(tags: dict, params: dict, parent_params: dict) -> str | None:
    """A launch's variant: its run tag ``variant``, followed where the tag ``tuned`` names the
    parameter a tuning study chose (sweeps/figure1_tuned.py) by that parameter's value, e.g.
    "tuned, kl_step 1.23" or "default_heldout, beta 1"; None without a variant tag."""
    variant, key = tags.get("variant") or None, tags.get("tuned")
    if not variant or not key:
        return variant
    value = params.get(key, parent_params.get(key))
    try:
        value = f"{float(value):.3g}"
    except (TypeError, ValueError):
        pass
    return f"{variant}, {key.rsplit('.', 1)[-1]} {value}" if value is not None else f"{variant}, {key}"


def variant_text(variant: str | None) -> str:
    """The legend suffix of a run tag ``variant``: " [name]", or "" without one."""
    return f" [{variant}]" if variant else ""


def seeds_text(used: int, total: int) -> str:
    """"3 seeds", "1 seed", "2/3 seeds"."""
    return f"{used} seed{'s' if used != 1 else ''}" if used == total else f"{used}/{total} seeds"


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
    keys = [*_curve_keys(la.metric), *_TIMES]
    steps, vals = align(hists, keys, base=("samples", la.metric))
    vals = {k: v for k, v in vals.items() if np.isfinite(v).any() or k in ("samples", la.metric)}
    return Curve(la, n_launches, steps, vals)


def open_launches(uri: str, experiment: str, tasks: list[str] | None = None):
    """(client, experiment, [Launch]) of the store (read only); ReportError when the store, the
    experiment, a task or any seed run is missing."""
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
    return client, exp, launches


def forced_launches(launches: list[Launch], runs: list[str] | None, where: str = "",
                    tasks: list[str] | None = None) -> dict:
    """{config: Launch} of the --run parent ids; ReportError for an unknown id, a seed run id, a
    launch without finished seeds or two launches of one configuration."""
    by_id = {la.parent_run: la for la in launches}
    forced: dict = {}
    for rid in runs or []:
        la = by_id.get(rid)
        if la is None:
            seed = next((x for x in launches for r in x.seed_runs if r.info.run_id == rid), None)
            if seed is not None:
                raise ReportError(f"--run {rid} is a seed run; give its parent run id {seed.parent_run}")
            raise ReportError(f"--run {rid}: no launch with that parent run id{where}"
                              f"{' among tasks ' + ', '.join(tasks) if tasks else ''}")
        if not la.used:
            raise ReportError(f"--run {rid}: none of its {la.seeds_total} seed runs finished")
        if la.config in forced:
            raise ReportError(f"--run {rid} and --run {forced[la.config].parent_run} are launches of one "
                              f"configuration; give one")
        forced[la.config] = la
    return forced


def curves_of(client, launches: list[Launch], forced: dict | None = None, log=print,
              prefix: str = "") -> dict[str, list[Curve]]:
    """{task: [Curve per configuration]} of these launches: per configuration the forced launch
    (if it is among them) or the one of choose_launch; {} when none is usable."""
    forced = forced or {}
    by_config: dict = defaultdict(list)
    for la in launches:
        by_config[la.config].append(la)
    out: dict = defaultdict(list)
    for cfg, group in sorted(by_config.items(), key=lambda kv: tuple(map(str, kv[0]))):
        usable = [la for la in group if la.used]
        if not usable:
            log(f"{prefix}skipped {cfg[0]} {_config_text(cfg)}: none of its {len(group)} launch(es) has a "
                f"finished seed run")
            continue
        la = forced[cfg] if cfg in forced and forced[cfg] in group else choose_launch(usable)
        curve = _load_curve(client, la, len(group))
        if len(curve.steps) == 0:
            log(f"{prefix}skipped {cfg[0]} {_config_text(cfg)}: its finished seeds share no logged step")
            continue
        out[la.task].append(curve)
        how = ("chosen with --run" if cfg in forced and forced[cfg] is la else
               "the only launch" if len(group) == 1 else
               f"of {len(group)} launches: most finished seeds, then most iterations, then latest "
               f"(choose another with --run)")
        log(f"{prefix}{la.task}: {curve.label(True)}  parent run {la.parent_run}  ({how})")
    return dict(out)


def collect(uri: str, experiment: str, tasks: list[str] | None = None, runs: list[str] | None = None,
            log=print) -> dict[str, list[Curve]]:
    """{task: [Curve per configuration]} from the store (read only); see the module rules.

    runs: parent run ids to draw for their configurations (else the rule of choose_launch).
    ReportError when the store, the experiment, a --run id or any usable run is missing."""
    client, exp, launches = open_launches(uri, experiment, tasks)
    forced = forced_launches(launches, runs, f" in experiment {experiment!r} at {uri}", tasks)
    out = curves_of(client, launches, forced, log)
    if not out:
        raise ReportError(f"no finished seed runs in experiment {experiment!r} at {uri}"
                          f"{' for tasks ' + ', '.join(tasks) if tasks else ''}")
    return out


def _config_text(cfg: tuple) -> str:
    task, method, prior, window, samples, pseudo, variant = cfg
    text = f"{samples} samples" if not prior else curve_label(None, prior, window, samples, 0, 0).rsplit(" (", 1)[0]
    return f"{method}: {text}{variant_text(variant)}"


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


# -- the paper's figures ----------------------------------------------------------------------
def in_figure(la: Launch, fig: PaperFigure) -> bool:
    """Does the launch belong in the paper figure? Its task must be one of the figure's panels;
    then a run tag ``figure`` decides when set (a comma list of figure numbers: "1", "2", "1,2";
    anything else, e.g. "none", keeps the run out of both figures), else the method must be one
    of the figure's (FIGURES[...].methods)."""
    if la.task not in fig.tasks:
        return False
    if la.figure_tag is not None:
        return fig.number in {x.strip() for x in str(la.figure_tag).split(",")}
    return la.method in fig.methods


def drawable(fig: PaperFigure, data: dict[str, list[Curve]], log=print) -> dict[str, list[Curve]]:
    """The curves of data that log what the figure draws (panel_keys); a note for each other."""
    out = {}
    for task, curves in data.items():
        keep = []
        for c in curves:
            keys = [k for k, _ in panel_keys(fig, c.launch.metric)]
            if any(k in c.values and np.isfinite(c.values[k]).any() for k in keys):
                keep.append(c)
            else:
                log(f"Figure {fig.number}, {task}: skipped {paper_label(c)} (parent run {c.launch.parent_run}): "
                    f"it logged none of {', '.join(keys)}")
        if keep:
            out[task] = keep
    return out


def figure_data(uri: str, experiment: str, number: str, tasks: list[str] | None = None,
                runs: list[str] | None = None, log=print):
    """(client, {task: [Curve]}) of paper figure `number` from the store (read only): the launches
    in_figure, per configuration the chosen one (or the --run one), those that log what the
    figure draws; {} when none."""
    client, exp, launches = open_launches(uri, experiment, tasks)
    forced = forced_launches(launches, runs, f" in experiment {experiment!r} at {uri}", tasks)
    return client, figure_curves(client, launches, forced, number, log)


def not_drawn(launches: list[Launch], fig: PaperFigure) -> dict[str, list[str]]:
    """{task: [line]}: the configurations of the paper figure (in_figure: its panels' tasks) none of
    whose launches has a finished seed, so they are in neither the figure nor its table: each with
    its seed runs' statuses and the first one's error (tag ``gpsexp.error``), e.g. every seed of
    ours without a prior on the walker at 20 samples failed (its fitted dynamics diverge)."""
    by_config: dict = defaultdict(list)
    for la in launches:
        if in_figure(la, fig):
            by_config[la.config].append(la)
    out: dict = defaultdict(list)
    for cfg, group in sorted(by_config.items(), key=lambda kv: tuple(map(str, kv[0]))):
        if any(la.used for la in group):
            continue
        runs = [r for la in group for r in la.seed_runs]
        counts = defaultdict(int)
        for r in runs:
            counts[r.info.status] += 1
        status = ", ".join(f"{n} {st}" for st, n in sorted(counts.items())) or "no seed runs"
        error = next((r.data.tags.get("gpsexp.error") for r in runs if r.data.tags.get("gpsexp.error")), None)
        out[cfg[0]].append(f"{_config_text(cfg)}: {len(group)} launch(es), seed runs {status}"
                           + (f"; first error: {error}" if error else ""))
    return dict(out)


def figure_curves(client, launches: list[Launch], forced: dict, number: str, log=print) -> dict[str, list[Curve]]:
    """{task: [Curve]} of paper figure `number` among these launches: those in_figure, per
    configuration the chosen (or forced) one, those that log what the figure draws."""
    fig = FIGURES[number]
    data = curves_of(client, [la for la in launches if in_figure(la, fig)], forced, log, prefix=f"Figure {number}, ")
    return drawable(fig, data, log)


def _order(c: Curve) -> tuple:
    la = c.launch
    m = _METHOD_ORDER.index(la.method) if la.method in _METHOD_ORDER else len(_METHOD_ORDER)
    return (m, la.method, la.prior != "gmm", la.prior, la.window or 0, la.samples, la.variant or "")


def paper_label(c: Curve) -> str:
    """The paper figures' legend: "ours (lqr), GMM, 5 samples (3 seeds)", "ours (GPS), no prior,
    20 samples (3 seeds)", "REPS, 100 samples (2/3 seeds)", "REPS (20 + 500), GMM (3 seeds)",
    "PILCO, 5 samples (1 seed)", "iLQG (true model), 3 seeds"; the prior only for PRIOR_ALGOS,
    the run tag ``variant`` in brackets."""
    la = c.launch
    seeds = seeds_text(c.seeds_used, la.seeds_total)
    if la.method == "reps_pseudo":
        parts = [f"REPS ({la.samples} + {la.pseudo})"]
    else:
        parts = [METHOD_NAMES.get(la.method, la.method)]
    if la.uses_prior:
        parts.append(prior_text(la.prior, la.window))
    if la.method not in ("ilqg", "reps_pseudo"):
        parts.append(f"{la.samples} samples")
    text = ", ".join(parts) + variant_text(la.variant)
    return f"{text}, {seeds}" if la.method == "ilqg" else f"{text} ({seeds})"


def _key(c: Curve) -> str:
    """A configuration's legend text without the seed count (one color per key in a figure)."""
    return paper_label(c).rsplit(" (", 1)[0] if c.launch.method != "ilqg" else "ilqg"


def _final(v: np.ndarray) -> np.ndarray:
    """Each seed's value at the last aligned step, (seeds,) (NaN where a seed did not log it)."""
    return v[:, -1] if v.size else np.zeros(0)


def panel_keys(fig: PaperFigure, metric: str) -> list[tuple[str, str]]:
    """[(metric key, linestyle)] a panel draws per curve: Figure 1 the samples' <metric>; Figure 2
    the noise-free policy on the training (solid) and test (dashed) conditions."""
    return [(f"policy_{metric}", "-"), (f"test_{metric}", "--")] if fig.policy else [(metric, "-")]


def _ylabel(task: str, metric: str) -> str:
    if task in PEG_TASKS:
        return _YLABELS["peg"]
    return _YLABELS.get(task, metric.replace("_", " "))


def ours_for_strip(curves: list[Curve]) -> Curve | None:
    """The curve whose renders the strip shows: algo=lqr, without a variant tag first, then GMM,
    then the fewest samples."""
    ours = [c for c in curves if c.launch.method == "lqr"]
    return min(ours, key=lambda c: (bool(c.launch.variant), c.launch.prior != "gmm", c.launch.samples,
                                    c.launch.parent_run)) if ours else None


def fetch_renders(client, curve: Curve, dst: Path, n: int = STRIP_IMAGES) -> tuple[str, list]:
    """The first used seed run's ``renders/<label>/iter_XXXX.png`` artifacts (the first condition
    label), at up to n iterations evenly spaced over those logged (the first and the last
    included). Returns (description, [(iteration, image array (H, W, 3|4))]); [] when the run
    logged no renders (the description then says so)."""
    from matplotlib.image import imread

    la = curve.launch
    rid = la.used[0]
    seed = next((r.data.tags.get("seed", "?") for r in la.seed_runs if r.info.run_id == rid), "?")
    try:
        dirs = sorted(f.path for f in client.list_artifacts(rid, "renders") if f.is_dir)
    except Exception:
        dirs = []
    files = []
    for d in dirs[:1]:
        for f in client.list_artifacts(rid, d):
            name = f.path.rsplit("/", 1)[-1]
            if name.startswith("iter_") and name.endswith(".png") and _int(name[5:-4]) is not None:
                files.append((int(name[5:-4]), f.path))
    if not files:
        return f"no renders logged by seed {seed} (run {rid[:8]}; render_every=0?)", []
    files.sort()
    pick = np.unique(np.round(np.linspace(0, len(files) - 1, min(n, len(files)))).astype(int))
    images = []
    for i in pick:
        it, path = files[i]
        local = client.download_artifacts(rid, path, str(dst))
        images.append((it, imread(local)))
    label = dirs[0].rsplit("/", 1)[-1]
    return f"last time step, {paper_label(curve).rsplit(' (', 1)[0]}, seed {seed}, {label}", images


def paper_figure(fig: PaperFigure, data: dict[str, list[Curve]], yscale: str = "auto",
                 strips: dict | None = None):
    """The paper figure (matplotlib Figure, not saved): a grid of its panels (2 x 2 for the
    paper's four; ``PaperFigure.only`` keeps fewer), each with its legend below it and, with
    ``strips`` ({task: (description, [(iteration, image)])}), a strip of renders under that.
    ``fig_out.panel_axes`` maps task -> the panel's Axes.

    Per curve: mean over seeds (line) and min-max band, against cumulative samples; iLQG (Figure 1)
    a black horizontal line at its final value (mean over seeds); peg panels a dotted line at the
    peg length 0.5 (above it no insertion); Figure 2 solid = training, dashed = test conditions."""
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    with_strip = strips is not None
    n_rows, n_cols = (len(fig.panels) + 1) // 2, min(len(fig.panels), 2)  # 2 x 2 for the paper's four
    width = max(6.5 * n_cols, 8.0)
    out = Figure(figsize=(width, (6.75 if with_strip else 5.25) * n_rows), layout="constrained")
    note = BAND_NOTE
    if fig.policy:
        note += "; solid: training conditions, dashed: test conditions (noise-free policy)"
    else:
        note += "; black: iLQG on the true model (final value, mean over seeds)"
    wrap = int(11 * width)  # characters per title line at fontsize 11 (143 on the 2-column figure)
    out.suptitle("\n".join(textwrap.wrap(f"{fig.title}{_sweep_note(data)}", wrap) + textwrap.wrap(note, wrap)),
                 fontsize=11)
    colors, shared = _colors([c for cs in data.values() for c in cs], share_variants=not fig.policy)
    out.panel_axes = {}
    subs = out.subfigures(n_rows, n_cols, hspace=0.03, wspace=0.03, squeeze=False)
    for sub, (task, title) in zip(subs.ravel(), fig.panels):
        ratios = [3.0, 1.15] + ([0.12, 1.2] if with_strip else [])
        gs = sub.add_gridspec(len(ratios), 1, height_ratios=ratios)
        ax = sub.add_subplot(gs[0])
        out.panel_axes[task] = ax
        handles = _draw_panel(ax, task, title, data.get(task, []), fig, colors, yscale, shared)
        lax = sub.add_subplot(gs[1])
        lax.axis("off")
        if fig.policy and handles:
            handles.append(Line2D([], [], color="0.3", ls="-", label="training conditions"))
            if any(ln.get_linestyle() == "--" for ln in ax.get_lines()):
                handles.append(Line2D([], [], color="0.3", ls="--", label="test conditions"))
        if handles:
            lax.legend(handles=handles, loc="upper center", ncol=legend_columns(handles, width / n_cols),
                       fontsize=7.5, frameon=False)
        if with_strip:
            _draw_strip(sub, gs[2], gs[3], strips.get(task))
    return out


def legend_columns(handles, panel_width: float, fontsize: float = 7.5) -> int:
    """Columns of a panel's legend: 2 where two columns of its longest label fit the panel's width
    (inches), else 1 (long labels, such as a tuned variant's "[default_heldout, kl_step 1]", in
    two columns would be wider than the panel: constrained layout would shrink the panel to make
    room, and the legend would run off the figure). A character is taken as half the font size
    wide, a column's handle and padding as 0.6 in."""
    longest = max((len(h.get_label()) for h in handles), default=0)
    return 2 if 2 * (0.5 * fontsize / 72 * longest + 0.6) <= panel_width else 1


def _sweep_note(data: dict[str, list[Curve]]) -> str:
    """" (sweep: figure1_budget; fewer seeds and iterations than the paper)" from the drawn
    launches' tag ``sweep`` (a budget variant ends in ``_budget``); "" without the tag."""
    sweeps = sorted({c.launch.sweep for cs in data.values() for c in cs if c.launch.sweep})
    if not sweeps:
        return ""
    budget = "; fewer seeds and iterations than the paper" if any(w.endswith("_budget") for w in sweeps) else ""
    return f" (sweep: {', '.join(sweeps)}{budget})"


# tab10, then tab20b's dark shades: 14 distinct colours before any repeats
PALETTE = [f"C{i}" for i in range(10)] + ["#393b79", "#637939", "#8c6d31", "#843c39"]
VARIANT_STYLE = "-."  # Figure 1: a variant (tag `variant`, e.g. tuned) in its base configuration's colour


def _base_key(c: Curve) -> str:
    """The colour key of the configuration a variant belongs to (its key without " [variant]")."""
    k = _key(c)
    return k.replace(variant_text(c.launch.variant), "") if c.launch.variant else k


def _colors(curves: list[Curve], share_variants: bool = True) -> tuple[dict, set]:
    """(colour per configuration key, the keys drawn in VARIANT_STYLE): PALETTE colours in _order;
    with ``share_variants`` (Figure 1; Figure 2's line styles already tell train from test) a
    variant takes the colour of its base configuration when that is drawn too (_order puts the
    base first), and is then drawn in VARIANT_STYLE."""
    colors: dict = {}
    shared: set = set()
    n = 0  # palette colours handed out (cycling past the end of PALETTE)
    for c in sorted(curves, key=_order):
        k, base = _key(c), _base_key(c)
        if k in colors or k == "ilqg":
            continue
        if share_variants and base != k and base in colors:
            colors[k] = colors[base]
            shared.add(k)
        else:
            colors[k] = PALETTE[n % len(PALETTE)]
            n += 1
    return colors, shared


def _draw_panel(ax, task: str, title: str, curves: list[Curve], fig: PaperFigure, colors: dict,
                yscale: str, shared: set = frozenset()) -> list:
    """Draw one panel (``shared``: the keys drawn in VARIANT_STYLE, from ``_colors``); returns the
    legend handles."""
    ax.set_title(f"{title} ({task})", fontsize=11)
    ax.set_xlabel("samples (rollouts)")
    if not curves:
        ax.text(0.5, 0.5, "no runs", ha="center", va="center", transform=ax.transAxes, color="0.4")
        ax.set_xticks([])
        ax.set_yticks([])
        return []
    metric, goal = curves[0].launch.metric, curves[0].launch.goal
    ax.set_ylabel(_ylabel(task, metric) + ("\n(noise-free policy)" if fig.policy else ""))
    handles, means = [], []
    for c in sorted(curves, key=_order):
        la = c.launch
        if la.method == "ilqg" and not fig.policy:
            final = float(np.nanmean(_final(c.values[metric])))
            handles.append(ax.axhline(final, color="k", lw=1.8, label=paper_label(c), gid="ilqg", zorder=3))
            means.append(np.array([final]))
            continue
        color, x, first = colors[_key(c)], c.samples, True
        for key, style in panel_keys(fig, metric):
            v = c.values.get(key)
            if v is None or not np.isfinite(v).any():
                continue
            ok = np.isfinite(v).any(axis=0)
            m = np.nanmean(v[:, ok], axis=0)
            if _key(c) in shared:
                style = VARIANT_STYLE
            line, = ax.plot(x[ok], m, style, color=color, lw=1.6, label=paper_label(c) if first else "_nolegend_",
                            gid=f"{la.parent_run}:{key}")
            ax.fill_between(x[ok], np.nanmin(v[:, ok], axis=0), np.nanmax(v[:, ok], axis=0), color=color,
                            alpha=0.15, linewidth=0)
            means.append(m)
            if first:
                handles.append(line)
            first = False
    log = use_log_scale(means, goal, yscale)
    if log:
        ax.set_yscale("log")
    elif metric == "target_distance" and all(np.nanmin(m) >= 0 for m in means):
        ax.set_ylim(bottom=0)
    if task in PEG_TASKS:
        handles.append(ax.axhline(PEG_LENGTH, color="0.35", ls=":", lw=1.3, gid="peg_length",
                                  label=f"peg length {PEG_LENGTH:g}: no insertion above"))
    ax.grid(alpha=0.3, which="both" if log else "major")
    return handles


def _draw_strip(sub, head, spec, strip) -> None:
    """The renders under a panel: a line saying whose (in `head`), one image per iteration titled
    "iter k" (in `spec`); a note when there are none."""
    desc, images = strip if strip else ("no renders: no run of our method (algo=lqr) in this panel", [])
    hax = sub.add_subplot(head)
    hax.axis("off")
    hax.text(0.5, 0.5, desc if images else "", ha="center", va="center", fontsize=8, transform=hax.transAxes)
    if not images:
        ax = sub.add_subplot(spec)
        ax.axis("off")
        ax.text(0.5, 0.5, desc, ha="center", va="center", fontsize=8, color="0.4", transform=ax.transAxes)
        return
    gs = spec.subgridspec(1, len(images), wspace=0.04)
    for i, (it, img) in enumerate(images):
        ax = sub.add_subplot(gs[0, i])
        ax.imshow(img)
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_title(f"iter {it}", fontsize=8)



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
            row = {"task": task, "algo": la.method, "prior": la.prior if la.uses_prior else "",
                   "samples_per_iter": 0 if la.method == "ilqg" else la.samples,
                   "seeds": c.seeds_used, "iterations": len(c.steps), "total_samples": int(round(x[-1])),
                   "metric": la.metric, "seeds_total": la.seeds_total,
                   "prior_window": "" if la.window is None or not la.uses_prior else la.window,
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


def _first_below(x: np.ndarray, v: np.ndarray, bound: float):
    """Samples x at the first step where v < bound (strictly), or None."""
    hit = np.isfinite(v) & (v < bound)
    return float(x[np.argmax(hit)]) if hit.any() else None


def _pm(mean, std) -> str:
    return "" if not np.isfinite(mean) else f"{mean:.4g} ± {std:.2g}"


def figure_rows(fig: PaperFigure, data: dict[str, list[Curve]], thresholds: dict | None = None) -> list[dict]:
    """The table of a paper figure: one row per drawn curve, panel by panel. Per drawn quantity
    (Figure 1: ``<metric>``; Figure 2: ``policy_<metric>`` and, prefixed ``test_``,
    ``test_<metric>``): the final value's mean and std over seeds (each seed's value at the last
    aligned step; population std, ddof=0), the samples at which the mean curve first reaches the
    success threshold and how many seeds do, and on peg panels the samples at which the mean curve
    first gets below the peg length 0.5; the fall fraction where logged (walker), the wall time per
    iteration (mean over seeds and iterations) and the parent run. iLQG draws no samples: its
    sample columns are empty."""
    rows = []
    for task, title in fig.panels:
        for c in sorted(data.get(task, []), key=_order):
            la, x = c.launch, c.samples
            thr = threshold_for(task, la.metric, la.goal, thresholds)
            keys = panel_keys(fig, la.metric)
            row = {"figure": fig.number, "panel": title, "task": task, "method": la.method, "label": paper_label(c),
                   "prior": la.prior if la.uses_prior else "", "samples_per_iter": c.samples_per_iter,
                   "seeds": c.seeds_used, "seeds_total": la.seeds_total, "iterations": len(c.steps),
                   "total_samples": int(round(x[-1])), "metric": keys[0][0], "goal": la.goal,
                   "threshold": "" if thr is None else thr}
            for prefix, (key, _) in zip(("", "test_"), keys):
                v = c.values.get(key)
                cols = dict.fromkeys(("final_mean", "final_std", "final", "samples_to_threshold", "seeds_reaching")
                                     + (("samples_below_0.5",) if task in PEG_TASKS else ()), "")
                if v is not None and np.isfinite(v).any():
                    f = _final(v)
                    mean, std = (np.nanmean(f), np.nanstd(f)) if np.isfinite(f).any() else (np.nan, np.nan)
                    cols.update(final_mean=_g(mean), final_std=_g(std), final=_pm(mean, std))
                    if la.method != "ilqg":
                        with np.errstate(all="ignore"):
                            m = np.nanmean(v, axis=0)
                        if thr is not None:
                            reach = _first_reach(x, m, la.goal, thr)
                            got = sum(_first_reach(x, sv, la.goal, thr) is not None for sv in v)
                            cols.update(samples_to_threshold="" if reach is None else int(round(reach)),
                                        seeds_reaching=f"{got}/{c.seeds_used}")
                        if task in PEG_TASKS:
                            below = _first_below(x, m, PEG_LENGTH)
                            cols["samples_below_0.5"] = "" if below is None else int(round(below))
                row.update({prefix + k: val for k, val in cols.items()})
            fall = "policy_fall_fraction" if fig.policy else "fall_fraction"
            fv = c.values.get(fall)
            row["fall_fraction"] = _g(np.nanmean(_final(fv))) if fv is not None and np.isfinite(_final(fv)).any() else ""
            t = c.values.get("time_iteration_s")
            row["time_iteration_s"] = _g(np.nanmean(t)) if t is not None and np.isfinite(t).any() else ""
            row["parent_run"] = la.parent_run
            rows.append(row)
    keys = list(dict.fromkeys(k for r in rows for k in r))  # one header for all panels
    return [{k: r.get(k, "") for k in keys} for r in rows]


def figure_markdown(fig: PaperFigure, rows: list[dict], missing: dict[str, list[str]] | None = None) -> str:
    """The figure's table as Markdown, one table per panel; below it the panel's configurations
    without a finished seed (``missing``, from not_drawn), which the table cannot show."""
    missing = missing or {}
    lines = [f"# {fig.title}", "", "Final value: mean ± std over seeds at the last iteration; samples: cumulative "
             "rollouts at which the mean curve first reaches the threshold (seeds reaching it); "
             "s / iteration: wall time per iteration.", ""]
    for task, title in fig.panels:
        rs = [r for r in rows if r["task"] == task]
        lines.append(f"## {title} ({task})")
        lines.append("")
        gone = [f"- {m}" for m in missing.get(task, [])]
        gone = ["Not drawn (no finished seed run):", "", *gone, ""] if gone else []
        if not rs:
            lines += ["no runs", "", *gone]
            continue
        r0 = rs[0]
        op = "<=" if r0["goal"] == "min" else ">="
        thr = f"{r0['metric'].removeprefix('policy_')} {op} {r0['threshold']}" if r0["threshold"] != "" else "threshold"
        cols = [("method", lambda r: r["label"]), ("iterations", lambda r: r["iterations"]),
                ("samples", lambda r: r["total_samples"] if r["method"] != "ilqg" else "0 (true model)")]
        test = fig.policy and any(r.get("test_final") for r in rs)  # test conditions exist
        cols.append(("final, train" if fig.policy else "final", lambda r: r["final"] or "–"))
        if test:
            cols.append(("final, test", lambda r: r.get("test_final") or "–"))

        def reach(r, p=""):
            if r["method"] == "ilqg" or r.get(p + "seeds_reaching", "") == "":
                return "–"
            v = r.get(p + "samples_to_threshold", "")
            return f"{v if v != '' else 'not reached'} ({r.get(p + 'seeds_reaching', '')} seeds)"
        cols.append((f"samples to {thr}" + (", train" if fig.policy else ""), reach))
        if test:
            cols.append((f"samples to {thr}, test", lambda r: reach(r, "test_")))
        if task in PEG_TASKS:
            cols.append(("samples to < 0.5" + (", train" if fig.policy else ""),
                         lambda r: "–" if r["method"] == "ilqg" else (r.get("samples_below_0.5") or "not reached")))
        if any(r.get("fall_fraction") != "" for r in rs):
            cols.append(("fall fraction (final)", lambda r: r.get("fall_fraction", "")))
        cols.append(("s / iteration", lambda r: r["time_iteration_s"]))
        lines.append("| " + " | ".join(h for h, _ in cols) + " |")
        lines.append("|" + "|".join("---" for _ in cols) + "|")
        for r in rs:
            lines.append("| " + " | ".join(str(f(r)) for _, f in cols) + " |")
        lines.append("")
        lines += gone
    return "\n".join(lines)


def log_report_run(client, exp_id: str, params: dict, files: list[Path]) -> str:
    """One MLflow run in the experiment (tag ``gpsexp.role=report``, never a launch: launches are
    seed runs) with the report's arguments as params and the files as artifacts; its id."""
    from mlflow.entities import Param

    run = client.create_run(exp_id, run_name="report", tags={"gpsexp.role": "report"})
    rid = run.info.run_id
    try:
        client.log_batch(rid, params=[Param(k, str(v)[:6000]) for k, v in params.items()])
        for f in files:
            client.log_artifact(rid, str(f))
    except Exception:
        client.set_terminated(rid, "FAILED")
        raise
    client.set_terminated(rid, "FINISHED")
    return rid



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


def _without_userinfo(uri: str) -> str:
    """The URI without a user:password@ part (never logged as a param)."""
    u = urllib.parse.urlsplit(uri)
    if "@" not in u.netloc:
        return uri
    return urllib.parse.urlunsplit(u._replace(netloc=u.netloc.rsplit("@", 1)[1]))


def _figures_arg(values: list[str] | None) -> list[str]:
    """--figure values -> ordered subset of ["1", "2", "tasks"]."""
    chosen = set()
    for v in values or ["all"]:
        chosen |= {"1", "2", "tasks"} if v == "all" else {v}
    return [f for f in ("1", "2", "tasks", "tuning") if f in chosen]


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="gpsexp-report", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog="\n\n".join(__doc__.split("\n\n")[2:]))
    p.add_argument("--experiment", default="gpsexp")
    p.add_argument("--figure", action="append", choices=("1", "2", "tasks", "tuning", "all"),
                   help="what to draw (repeatable): 1, 2 (the paper's figures with their tables), tasks "
                        "(one figure per task and summary.csv), tuning (the table of the sweeps/tune_*.yaml "
                        "studies, not part of all), all (default: 1, 2 and tasks)")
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
    p.add_argument("--no-log", action="store_true",
                   help="do not log the report as a run (tag gpsexp.role=report) in the experiment")
    a = p.parse_args(argv)
    # --tracking-uri, else an explicit --output-root (wins over $MLFLOW_TRACKING_URI), else
    # $MLFLOW_TRACKING_URI, else outputs/mlflow.db
    uri = a.tracking_uri or (tracking.resolve_uri(None, "outputs") if a.output_root is None else
                             f"sqlite:///{Path(a.output_root).resolve() / 'mlflow.db'}")
    what = _figures_arg(a.figure)
    thresholds = dict(a.threshold)

    def skip(msg: str) -> None:
        """Something asked for that cannot be drawn: the error when it was all that was asked for,
        else a line and the rest is drawn."""
        if len(what) == 1:
            raise ReportError(msg)
        print(f"{msg}; skipped")

    try:
        client, exp, launches = open_launches(uri, a.experiment, a.task)
        forced = forced_launches(launches, a.run, f" in experiment {a.experiment!r} at {uri}", a.task)
        data = curves_of(client, launches, forced) if "tasks" in what else {}
        figs = {}
        paper = {n: FIGURES[n].only(a.task) for n in FIGURES}  # --task: just those panels
        for n in (f for f in what if f in FIGURES):
            fig = paper[n]
            if not fig.panels:
                skip(f"Figure {n} has no panel for task {', '.join(a.task)} (its tasks: {', '.join(FIGURES[n].tasks)})")
                continue
            figs[n] = figure_curves(client, launches, forced, n)
            if not figs[n]:
                skip(f"no finished runs for Figure {n} in experiment {a.experiment!r} at {uri}: it draws tasks "
                     f"{', '.join(fig.tasks)} with algo {', '.join(sorted(fig.methods))} (or runs tagged "
                     f"figure={n})")
                del figs[n]
        tune_rows = tuning.tuning_rows(launches) if "tuning" in what else []
        if "tuning" in what and not tune_rows:
            skip(f"no finished tuning runs (tag sweep={tuning.TUNE_SWEEP}, sweeps/tune_*.yaml) in experiment "
                 f"{a.experiment!r} at {uri}")
        if not data and not figs and not tune_rows:
            raise ReportError(f"no finished seed runs {'in the figures ' if 'tasks' not in what else ''}in "
                              f"experiment {a.experiment!r} at {uri}{' for tasks ' + ', '.join(a.task) if a.task else ''}")
    except ReportError as exc:
        print(f"gpsexp-report: error: {exc}", file=sys.stderr)
        sys.exit(2)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []

    def wrote(path: Path) -> None:
        written.append(path)
        print(f"wrote {path}")

    for n, fdata in figs.items():
        fig = paper[n]
        strips = None
        if not fig.policy:  # Figure 1: the renders of our method under each panel
            import tempfile

            strips = {}
            with tempfile.TemporaryDirectory() as tmp:
                for task in fig.tasks:
                    ours = ours_for_strip(fdata.get(task, []))
                    if ours is None:
                        continue
                    strips[task] = fetch_renders(client, ours, Path(tmp) / task)
                    if not strips[task][1]:
                        print(f"Figure {n}, {task}: {strips[task][0]}; no strip")
        f = paper_figure(fig, fdata, a.yscale, strips)
        for ext in ("png", "pdf"):
            f.savefig(out / f"figure{n}.{ext}", dpi=130)
            wrote(out / f"figure{n}.{ext}")
        rows = figure_rows(fig, fdata, thresholds)
        (out / f"figure{n}_table.csv").write_text(tracking.csv_text(rows))
        wrote(out / f"figure{n}_table.csv")
        md = figure_markdown(fig, rows, not_drawn(launches, fig))
        (out / f"figure{n}_table.md").write_text(md)
        wrote(out / f"figure{n}_table.md")
        print(md)
    if "tasks" in what and data:
        for task, curves in sorted(data.items()):
            fig = figure(task, curves, a.yscale)
            fig.savefig(out / f"{task}.png", dpi=120)
            wrote(out / f"{task}.png")
        rows = summary_rows(data, thresholds)
        (out / "summary.csv").write_text(tracking.csv_text(rows))
        keys = list(rows[0]) if rows else []
        print(" | ".join(keys))
        for r in rows:
            print(" | ".join(str(r.get(k, "")) for k in keys))
        wrote(out / "summary.csv")
    if tune_rows:
        (out / "tuning_table.csv").write_text(tracking.csv_text(tune_rows))
        wrote(out / "tuning_table.csv")
        md = tuning.tuning_markdown(tune_rows)
        (out / "tuning_table.md").write_text(md)
        wrote(out / "tuning_table.md")
        print(md)
    if not a.no_log:
        params = {"experiment": a.experiment, "tracking_uri": _without_userinfo(uri), "figure": ",".join(what),
                  "task": ",".join(a.task or []) or "all", "run": ",".join(a.run or []), "yscale": a.yscale,
                  "threshold": ",".join(f"{k}={v:g}" for k, v in a.threshold), "out": str(out.resolve())}
        try:
            rid = log_report_run(client, exp.experiment_id, params, written)
        except Exception as exc:
            print(f"gpsexp-report: error: the files are written, but logging the report run failed: "
                  f"{tracking._one_line(exc)}", file=sys.stderr)
            sys.exit(2)
        print(f"logged report run {rid} in experiment {a.experiment!r} (tag gpsexp.role=report)")


if __name__ == "__main__":
    main()
