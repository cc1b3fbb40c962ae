"""Launches and curves: the seed runs of one parent run, aligned by step (rules 1-3 of gpsexp.report)."""
from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np

from gpsexp.config import MAXIMIZED_METRIC_TYPES, OBJECTIVES, objective_key
from gpsexp.report.common import PRIOR_ALGOS, ReportError, THRESHOLDS, _METRICS, _TIMES
from gpsexp.report.store import _client_and_experiment, check_store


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
    the presets rwr_nn20 and cem_nn20 name it."""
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
