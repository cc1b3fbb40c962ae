"""Curves and tables from MLflow runs (the data behind Figures 1 and 2).

    gpsexp-report [--experiment gpsexp] [--task peg2d ...] [--out outputs/figures] [--tracking-uri URI]

For every task found among the seed runs, draws the task metric against cumulative samples,
one line per (algo, prior, samples) group: the mean over seeds with a +-1 std band, test-condition
curves dashed where they exist; writes ``<task>.png`` and a ``summary.csv`` table (final and best
metric per group, iterations, wall time per iteration split into sampling, fitting, optimization).
"""
from __future__ import annotations

import argparse
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

from gpsexp import tracking

__all__ = ["collect", "plot_task", "main"]

_METRICS = ("target_distance", "distance_travelled")


def collect(uri: str, experiment: str, tasks: list[str] | None = None) -> dict:
    """{task: {(algo, prior, samples): [per-seed curve dict: key -> (steps, values)]}}.

    Where one (task, algo, prior, samples) group was launched several times, the launch (parent
    run) with the most iterations is used, the latest among equals.
    """
    from mlflow.tracking import MlflowClient

    client = MlflowClient(uri)
    exp = client.get_experiment_by_name(experiment)
    if exp is None:
        raise SystemExit(f"gpsexp-report: error: no experiment {experiment!r} in {uri}")
    runs = client.search_runs([exp.experiment_id], filter_string="tags.`gpsexp.role` = 'seed'",
                              max_results=50000)
    launches: dict = defaultdict(list)  # (task, group, parent id) -> seed runs
    for r in runs:
        t = r.data.tags
        if tasks and t.get("task") not in tasks:
            continue
        group = (t.get("algo", "?"), _prior_label(t.get("prior", "?"), r.data.params), t.get("samples", "?"))
        launches[(t.get("task", "?"), group, t.get("mlflow.parentRunId", r.info.run_id))].append(r)
    chosen: dict = {}
    for (task, group, _), rs in launches.items():
        length = min(len(client.get_metric_history(r.info.run_id, "samples")) for r in rs)
        key = (length, max(r.info.start_time for r in rs))
        if (task, group) not in chosen or key > chosen[(task, group)][0]:
            chosen[(task, group)] = (key, rs)
    out: dict = defaultdict(dict)
    for (task, group), (_, rs) in chosen.items():
        out[task][group] = [_curve(client, r) for r in rs]
    return out


def _prior_label(prior: str, params: dict) -> str:
    """The prior's name, plus the regression window of prior=none when it pools time steps."""
    window = params.get("prior.window", "0")
    return f"{prior}+window{window}" if prior == "none" and window not in ("0", "None") else prior


def _curve(client, r) -> dict:
    keys = [k for k in r.data.metrics if k in _METRICS or k.startswith(("test_", "eval_", "time_"))
            or k in ("samples", "cost")]
    curve = {}
    for k in keys:
        hist = sorted(client.get_metric_history(r.info.run_id, k), key=lambda m: m.step)
        curve[k] = (np.array([m.step for m in hist]), np.array([m.value for m in hist]))
    return curve


def _stack(curves: list[dict], key: str):
    """(samples (n,), mean (n,), std (n,)) over seeds, truncated to the shortest curve."""
    have = [c for c in curves if key in c]
    if not have:
        return None
    n = min(len(c[key][1]) for c in have)
    vals = np.stack([c[key][1][:n] for c in have])
    samples = have[0]["samples"][1][:n]
    return samples, vals.mean(0), vals.std(0)


def plot_task(task: str, groups: dict, out_dir: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    metric = next((m for g in groups.values() for c in g for m in _METRICS if m in c), _METRICS[0])
    fig, ax = plt.subplots(figsize=(6, 4))
    for (algo, prior, samples), curves in sorted(groups.items()):
        extra = {"gmm": ", GMM", "none": "", "window": ", window prior"}.get(
            prior, f", no prior, steps pooled +-{prior.rpartition('window')[2]}" if prior.startswith("none+") else f", {prior}")
        label = f"{algo} ({samples} samples{extra})"
        for key, style in ((metric, "-"), (f"test_{metric}", "--")):
            st = _stack(curves, key)
            if st is None:
                continue
            x, m, s = st
            line, = ax.plot(x, m, style, label=label if style == "-" else f"{label} test")
            ax.fill_between(x, m - s, m + s, color=line.get_color(), alpha=0.15)
    ax.set_xlabel("samples")
    ax.set_ylabel(metric.replace("_", " "))
    ax.set_title(task)
    if metric == "target_distance":
        ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"{task}.png"
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def summary_rows(data: dict) -> list[dict]:
    rows = []
    for task, groups in sorted(data.items()):
        for (algo, prior, samples), curves in sorted(groups.items()):
            metric = next((m for m in _METRICS if m in curves[0]), None)
            if metric is None:
                continue
            x, m, s = _stack(curves, metric)
            best = (np.max if metric == "distance_travelled" else np.min)(m)
            row = {"task": task, "algo": algo, "prior": prior, "samples_per_iter": samples,
                   "seeds": len(curves), "iterations": len(m), "total_samples": int(x[-1]),
                   "metric": metric, "final_mean": round(float(m[-1]), 4),
                   "final_std": round(float(s[-1]), 4), "best_mean": round(float(best), 4)}
            for k in ("time_sample_s", "time_fit_s", "time_opt_s"):
                st = _stack(curves, k)
                if st is not None:
                    row[k] = round(float(st[1].mean()), 3)
            rows.append(row)
    return rows


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="gpsexp-report", description=__doc__.split("\n\n")[0])
    p.add_argument("--experiment", default="gpsexp")
    p.add_argument("--task", action="append", help="only these tasks (repeatable)")
    p.add_argument("--out", default="outputs/figures")
    p.add_argument("--output-root", default="outputs", help="where the default SQLite store lives")
    p.add_argument("--tracking-uri", default=None)
    a = p.parse_args(argv)
    uri = tracking.resolve_uri(a.tracking_uri, a.output_root)
    try:
        tracking.check_reachable(uri)
    except tracking.TrackingError as exc:
        print(f"gpsexp-report: error: {exc}", file=sys.stderr)
        sys.exit(2)
    data = collect(uri, a.experiment, a.task)
    if not data:
        print(f"gpsexp-report: error: no seed runs found in experiment {a.experiment!r} at {uri}", file=sys.stderr)
        sys.exit(2)
    out = Path(a.out)
    for task, groups in sorted(data.items()):
        print(f"wrote {plot_task(task, groups, out)}")
    rows = summary_rows(data)
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.csv").write_text(tracking.csv_text(rows))
    keys = list(rows[0]) if rows else []
    print(" | ".join(keys))
    for r in rows:
        print(" | ".join(str(r.get(k, "")) for k in keys))
    print(f"wrote {out / 'summary.csv'}")


if __name__ == "__main__":
    main()
