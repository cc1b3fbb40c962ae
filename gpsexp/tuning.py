"""The table of the tuning studies (``sweeps/tune_*.yaml``) from MLflow runs: ``gpsexp-report --figure tuning``.

A tuning study is a set of launches tagged ``sweep=tune`` with the same (task, method, prior,
window, samples per iteration); each Optuna trial is one launch, and a launch of the same config
without ``-m`` (tag ``variant=default``; README "Tuning") is the method's default at the same
budget.  The searched parameter of a study is the parent-run param (``algo.*`` or ``policy.*``)
whose value differs between its launches.  A launch's value is the mean over its FINISHED seeds of
each seed's metric at its last logged step (what ``gpsexp.runner.objective`` minimizes, before the
sign for a maximized metric); std is the population std over the seeds.

A study's best trial on its 2 seeds is biased towards seed luck (the best of 8 noisy values).
``sweeps/tune_confirm.py`` therefore runs a study's top trials and its default again on fresh seeds
(tag ``variant=confirm``, same config and budget). Where a study has such confirmation launches,
its trials and default are ranked by their value pooled over the study's and the confirmation's
seeds (``score``), and only the confirmed ones compete; elsewhere ``score`` is ``final``.

``tuning_rows`` gives one row per launch (the best trial of each study marked), ``tuning_markdown``
one line per study: the default and its value, the best trial and its value, and every trial.
``confirm_candidates`` picks the rows a confirmation re-runs.
"""
from __future__ import annotations

import shlex
import subprocess
import sys
from collections import defaultdict

import numpy as np

__all__ = ["TUNE_SWEEP", "CONFIRM_VARIANT", "tuning_rows", "tuning_markdown", "confirm_candidates", "run_commands",
           "study_key", "goal_sign"]

TUNE_SWEEP = "tune"  # the `sweep` tag of sweeps/tune/common.yaml
CONFIRM_VARIANT = "confirm"  # the `variant` tag of a confirmation launch (sweeps/tune_confirm.py)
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


def study_key(row: dict) -> tuple:
    """The study of a tuning row (``tuning_rows``, or its CSV read back): (task, method, prior,
    samples, parameter)."""
    return tuple(row[k] for k in ("task", "method", "prior", "samples", "parameter"))


def goal_sign(goal: str) -> float:
    """-1 for a maximized metric, +1 for a minimized one: sign * value is smaller for the better."""
    return -1.0 if goal == "max" else 1.0


def _same_value(a, b) -> bool:
    """Equal parameter values as logged (strings), numerically where both are numbers."""
    try:
        return bool(np.isclose(float(a), float(b), rtol=1e-9, atol=0.0))
    except (TypeError, ValueError):
        return str(a) == str(b)


def _pool(row: dict, confirm: dict) -> None:
    """Add to a trial or default row its confirmation's final (mean over its seeds) and the score:
    the mean over the study's and the confirmation's seeds together."""
    n, m = row["seeds"], confirm["seeds"]
    row["confirm_final"], row["confirm_seeds"] = confirm["final"], m
    row["score"] = (row["final"] * n + confirm["final"] * m) / (n + m)


def tuning_rows(launches) -> list[dict]:
    """One row per launch tagged sweep=tune, grouped into studies; keys: task, method, prior,
    samples, parameter, value, role (default | trial | confirm), best (True for the best trial of
    its study: lowest score for a minimized metric, highest for a maximized one, the earliest of
    equal ones), metric, goal, final, final_std, seeds, confirm_final, confirm_seeds (the
    confirmation launch of the same value, if any), score (final pooled with confirm_final; in a
    study with confirmations NaN for the rows without one, which do not compete), parent_run.
    Sorted by task, method, then role (default, trials, confirmations) and parameter value."""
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
            role = {"default": "default", CONFIRM_VARIANT: "confirm"}.get(la.variant_tag, "trial")
            out.append({"task": la.task, "method": la.method, "prior": la.prior if la.uses_prior else "",
                        "samples": la.samples, "parameter": ", ".join(searched) if searched else "",
                        "value": value if value is not None else "", "role": role, "best": False,
                        "metric": la.objective_metric, "goal": la.goal, "final": mean, "final_std": std,
                        "seeds": n, "confirm_final": float("nan"), "confirm_seeds": 0, "score": mean,
                        "parent_run": la.parent_run})
        confirms = [r for r in out if r["role"] == "confirm" and np.isfinite(r["final"])]
        if confirms:
            for r in out:
                if r["role"] == "confirm":
                    continue
                c = next((c for c in confirms if _same_value(c["value"], r["value"])), None)
                if c is None:
                    r["score"] = float("nan")  # not confirmed: out of the running
                else:
                    _pool(r, c)
        trials = [(r, la) for r, la in zip(out, group) if r["role"] == "trial" and np.isfinite(r["score"])]
        if trials:
            sign = goal_sign(group[0].goal)
            # ties go to the earliest trial, as Optuna's best_trial
            min(trials, key=lambda t: (sign * t[0]["score"], t[1].start_time))[0]["best"] = True

        def order(r):
            rank = {"default": 0, "trial": 1, "confirm": 2}[r["role"]]
            try:
                return (rank, float(r["value"]))
            except (TypeError, ValueError):
                return (rank, float("inf"))

        rows += sorted(out, key=order)
    return rows


def confirm_candidates(rows: list[dict], k: int) -> list[dict]:
    """The rows of a tuning table (``tuning_rows``, or its CSV read back) that a confirmation
    re-runs on fresh seeds: per study, its ``k`` best trials by their study value (``final``,
    signed by the goal; ties to the earlier row) and its default, in table order."""
    if k < 1:
        raise ValueError(f"confirm_candidates: k={k!r}; the number of top trials to confirm must be >= 1")
    studies = defaultdict(list)
    for r in rows:
        if r["role"] in ("default", "trial"):
            studies[study_key(r)].append(r)
    out = []
    for rs in studies.values():
        sign = goal_sign(rs[0]["goal"])
        ranked = sorted((r for r in rs if r["role"] == "trial" and np.isfinite(float(r["final"]))),
                        key=lambda r: sign * float(r["final"]))
        top = {id(r) for r in ranked[:k]}
        out += [r for r in rs if r["role"] == "default" or id(r) in top]
    return out


def _g(v) -> str:
    try:
        return f"{float(v):.3g}"
    except (TypeError, ValueError):
        return str(v)


def _confirmed(r: dict) -> str:
    """The confirmation of a row, if it has one: its final on the fresh seeds and the pooled score."""
    if not int(r.get("confirm_seeds") or 0):
        return ""
    return f" (fresh seeds: {float(r['confirm_final']):.4f}; pooled: {float(r['score']):.4f})"


def tuning_markdown(rows: list[dict]) -> str:
    """One table line per study (rows from ``tuning_rows``); the default and the best trial give
    their confirmation where they have one (``_confirmed``)."""
    studies = defaultdict(list)
    for r in rows:
        studies[study_key(r)].append(r)
    lines = ["| task | method | metric | parameter | default: value | best trial: value | trials (value: final) |",
             "|---|---|---|---|---|---|---|"]
    for (task, method, prior, samples, _), rs in studies.items():
        name = f"{method}{', ' + prior if prior else ''}, {samples} samples"
        arrow = "lower" if rs[0]["goal"] == "min" else "higher"
        d = next((r for r in rs if r["role"] == "default"), None)
        b = next((r for r in rs if r["best"]), None)
        dtext = f"{_g(d['value'])}: {d['final']:.4f} ± {d['final_std']:.4f}{_confirmed(d)}" if d else "not run"
        btext = f"{_g(b['value'])}: {b['final']:.4f} ± {b['final_std']:.4f}{_confirmed(b)}" if b else "-"
        trials = "; ".join(f"{_g(r['value'])}: {r['final']:.4f}" for r in rs if r["role"] == "trial")
        lines.append(f"| {task} | {name} | {rs[0]['metric']} ({arrow} is better) | `{rs[0]['parameter']}` | "
                     f"{dtext} | {btext} | {trials} |")
    return "\n".join(lines) + "\n"


def run_commands(cmds: list[list[str]], dry_run: bool, prog: str) -> None:
    """Print each command of a tuning script (sweeps/figure1_tuned.py, sweeps/tune_confirm.py) and,
    unless ``dry_run``, run it; the first that fails stops the script with its exit code named."""
    for cmd in cmds:
        print(shlex.join(cmd), flush=True)
        if not dry_run:
            rc = subprocess.run(cmd).returncode
            if rc:
                sys.exit(f"{prog}: {shlex.join(cmd)} failed (exit code {rc})")
