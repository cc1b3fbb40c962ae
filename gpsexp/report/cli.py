"""The ``gpsexp-report`` command line."""
from __future__ import annotations

import argparse
import sys
import urllib.parse
import urllib.request
from pathlib import Path

from gpsexp import tracking, tuning
from gpsexp.report.common import FIGURES, LOG_DECADES, ReportError, THRESHOLDS
from gpsexp.report.launches import curves_of, forced_launches, open_launches
from gpsexp.report.figures import (
    fetch_animation, fetch_renders, figure, figure_curves, not_drawn, ours_for_animation, ours_for_strip,
    paper_figure,
)
from gpsexp.report.tables import figure_markdown, figure_rows, log_report_run, summary_rows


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


def _animations(client, fig, fdata, n, out: Path, wrote) -> str:
    """Copy ours' last policy animation of each panel to ``figure<n>_<task>_policy.gif``; the
    markdown lines that show them."""
    import shutil
    import tempfile

    lines = []
    with tempfile.TemporaryDirectory() as tmp:
        for task in fig.tasks:
            ours = ours_for_animation(fdata.get(task, []))
            if ours is None:
                continue
            desc, local = fetch_animation(client, ours, Path(tmp) / task)
            if local is None:
                print(f"Figure {n}, {task}: {desc}; no animation")
                continue
            dst = out / f"figure{n}_{task}_policy.gif"
            shutil.copyfile(local, dst)
            wrote(dst)
            lines.append(f"- {task}: ![{task}]({dst.name}) {desc}")
    return ("\n## The final policy, animated\n\n" + "\n".join(lines) + "\n") if lines else ""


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
        if fig.policy:  # Figure 2: the final policy's animation beside each panel, where one was logged
            md += _animations(client, fig, fdata, n, out, wrote)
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
