"""The table of the tuning studies (``sweeps/tune_*.yaml``) from MLflow runs: ``gpsexp-report --figure tuning``.

A tuning study is a set of launches tagged ``sweep=tune`` with the same (task, method, prior,
window, samples per iteration); each Optuna trial is one launch, and a launch of the same config
without ``-m`` (tag ``variant=default``; README "Tuning") is the method's default at the same
budget.  The searched parameter of a study is the parent-run param (``algo.*`` or ``policy.*``)
whose value differs between its launches.  A launch's value is the mean over its FINISHED seeds of
each seed's metric at its last logged step (what ``gpsexp.runner.objective`` minimizes, before the
sign for a maximized metric); std is the population std over the seeds.

``tuning_rows`` gives one row per launch (the best trial of each study marked), ``tuning_markdown``
one line per study: the default and its value, the best trial and its value, and every trial.
"""
from __future__ import annotations

from collections import defaultdict

import numpy as np

__all__ = ["TUNE_SWEEP", "tuning_rows", "tuning_markdown"]

TUNE_SWEEP = "tune"  # the `sweep` tag of sweeps/tune/common.yaml
_SEARCHABLE = ("algo.", "policy.", "prior.")


def _final(la) -> tuple[float, float, int]:
    """(mean, std, n) over the used seeds of the metric the launch minimized (``objective_metric``:
    the task metric, or the policy's for ``objective=policy``) at each seed's last logged step."""
    vals = []
    for rid in la.used:
        h = la.hist[rid].get(la.objective_metric)
        if not h:
            continue
        vals.append(h[max(h)])
    if not vals:
        return float("nan"), float("nan"), 0
    return float(np.mean(vals)), float(np.std(vals)), len(vals)


def _searched(params: list[dict]) -> list[str]:
    """Searchable parent params whose value differs between the launches of one study."""
    keys = sorted({k for p in params for k in p if k.startswith(_SEARCHABLE)})
    return [k for k in keys if len({p.get(k) for p in params}) > 1]


def tuning_rows(launches) -> list[dict]:
    """One row per launch tagged sweep=tune, grouped into studies; keys: task, method, prior,
    samples, parameter, value, role (default | trial), best (True for the best trial of its study:
    lowest value for a minimized metric, highest for a maximized one, the earliest of equal ones),
    metric, goal, final,
    final_std, seeds, parent_run. Sorted by task, method, then parameter value."""
    studies = defaultdict(list)
    for la in launches:
        if la.sweep == TUNE_SWEEP and la.used:  # a launch without a finished seed has no value yet
            studies[la.config[:5]].append(la)
    rows = []
    for key in sorted(studies, key=lambda k: tuple(str(x) for x in k)):
        group = studies[key]
        params = [la.params for la in group]
        searched = _searched(params)
        out = []
        for la, p in zip(group, params):
            mean, std, n = _final(la)
            value = ", ".join(f"{k}={p.get(k)}" for k in searched) if len(searched) != 1 else p.get(searched[0])
            out.append({"task": la.task, "method": la.method, "prior": la.prior if la.uses_prior else "",
                        "samples": la.samples, "parameter": ", ".join(searched) if searched else "",
                        "value": value if value is not None else "", "role": "default" if la.variant_tag == "default"
                        else "trial", "best": False, "metric": la.objective_metric, "goal": la.goal, "final": mean,
                        "final_std": std, "seeds": n, "parent_run": la.parent_run})
        trials = [(r, la) for r, la in zip(out, group) if r["role"] == "trial" and np.isfinite(r["final"])]
        if trials:
            sign = -1.0 if group[0].goal == "max" else 1.0
            # ties go to the earliest trial, as Optuna's best_trial
            min(trials, key=lambda t: (sign * t[0]["final"], t[1].start_time))[0]["best"] = True

        def order(r):
            try:
                return (r["role"] != "default", float(r["value"]))
            except (TypeError, ValueError):
                return (r["role"] != "default", float("inf"))

        rows += sorted(out, key=order)
    return rows


def _g(v) -> str:
    try:
        return f"{float(v):.3g}"
    except (TypeError, ValueError):
        return str(v)


def tuning_markdown(rows: list[dict]) -> str:
    """One table line per study (rows from ``tuning_rows``)."""
    studies = defaultdict(list)
    for r in rows:
        studies[(r["task"], r["method"], r["prior"], r["samples"])].append(r)
    lines = ["| task | method | metric | parameter | default: value | best trial: value | trials (value: final) |",
             "|---|---|---|---|---|---|---|"]
    for (task, method, prior, samples), rs in studies.items():
        name = f"{method}{', ' + prior if prior else ''}, {samples} samples"
        arrow = "lower" if rs[0]["goal"] == "min" else "higher"
        d = next((r for r in rs if r["role"] == "default"), None)
        b = next((r for r in rs if r["best"]), None)
        dtext = f"{_g(d['value'])}: {d['final']:.4f} ± {d['final_std']:.4f}" if d else "not run"
        btext = f"{_g(b['value'])}: {b['final']:.4f} ± {b['final_std']:.4f}" if b else "-"
        trials = "; ".join(f"{_g(r['value'])}: {r['final']:.4f}" for r in rs if r["role"] == "trial")
        lines.append(f"| {task} | {name} | {rs[0]['metric']} ({arrow} is better) | `{rs[0]['parameter']}` | "
                     f"{dtext} | {btext} | {trials} |")
    return "\n".join(lines) + "\n"
