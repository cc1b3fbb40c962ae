"""Tables: per-curve summaries, the figures' csv and markdown tables, the report run."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from gpsexp.report.common import PEG_LENGTH, PEG_TASKS, PaperFigure, THRESHOLDS, _TIMES
from gpsexp.report.launches import Curve
from gpsexp.report.figures import _final, _order, panel_keys, paper_label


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
