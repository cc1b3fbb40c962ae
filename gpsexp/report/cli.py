"""The ``gpsexp-report`` command line."""
from __future__ import annotations

import sys
import time
import urllib.parse
import urllib.request
from contextlib import contextmanager
from pathlib import Path

from gpsexp import tracking, tuning
from gpsexp.checks import ConfigError, one_line
from gpsexp.report.common import FIGURES, LOG_DECADES, ReportError, THRESHOLDS
from gpsexp.report.launches import curves_of, forced_launches, open_launches
from gpsexp.report.figures import (
    fetch_animation, fetch_renders, figure, figure_curves, not_drawn, ours_for_animation, ours_for_strip,
    paper_figure,
)
from gpsexp.report.tables import figure_markdown, figure_rows, log_report_run, summary_rows


# -- command line -----------------------------------------------------------------------------
def _threshold_arg(text: str) -> tuple[str, float]:
    """``[task:]metric=value`` (checked by the schema) as (key, value)."""
    key, _, val = text.partition("=")
    return key, float(val)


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


_FLAGS = {"--experiment": "experiment", "--figure": "figure", "--task": "task", "--run": "run", "--out": "out",
          "--output-root": "output_root", "--tracking-uri": "tracking_uri", "--yscale": "yscale",
          "--threshold": "threshold"}
EXAMPLES = ["gpsexp-report", "gpsexp-report figure=1 task=peg2d", "gpsexp-report figure=[1,2] out=outputs/figs log=false",
            "gpsexp-report figure=tasks threshold=octopus:target_distance=0.05"]


def _from_flags(argv: list[str]) -> tuple[list[str], list[str]]:
    """The earlier ``--figure 1`` style as key=value arguments (kept for one release, with a line
    on stderr); key=value arguments pass unchanged."""
    out, flags, i = [], [], 0
    while i < len(argv):
        a = argv[i]
        name, eq, val = a.partition("=")
        if a == "--no-log":
            out.append("log=false")
            flags.append(a)
        elif name in _FLAGS:
            if not eq:
                if i + 1 >= len(argv):
                    raise ConfigError(f"{a} needs a value (as key=value: {_FLAGS[name]}=...)")
                i, val = i + 1, argv[i + 1]
            out.append(f"{_FLAGS[name]}={val}")
            flags.append(name)
        elif a.startswith("--") and a not in ("--help",):
            raise ConfigError(f"unknown option {a!r}: gpsexp-report takes key=value (see gpsexp-report --help)")
        else:
            out.append(a)
        i += 1
    return out, flags


def _deprecation(flags: list[str]) -> None:
    """One line for the old --flags, once the arguments are known to be good."""
    if flags:
        named = sorted(set(flags))
        print(f"gpsexp-report: {', '.join(named)} {'is' if len(named) == 1 else 'are'} deprecated and go"
              f"{'es' if len(named) == 1 else ''} in the next release; use key=value (figure=1, task=peg2d, "
              "log=false), as gpsexp does", file=sys.stderr)


@contextmanager
def progress(what: str, quiet_below_s: float = 1.0):
    """Announce a step (``what ...``) and, when it took longer than ``quiet_below_s``, its seconds."""
    t0 = time.perf_counter()
    print(f"{what} ...", flush=True)
    yield
    if (dt := time.perf_counter() - t0) > quiet_below_s:
        print(f"{what}: {dt:.1f} s", flush=True)


def main(argv: list[str] | None = None) -> None:
    from types import SimpleNamespace

    from gpsexp.checks import ConfigError as _ConfigError
    from gpsexp.commandline import HelpRequested, help_text, parse
    from gpsexp.schema.commands import ReportConfig

    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        args, flags = _from_flags(argv)
        cfg, _ = parse(ReportConfig, args, "gpsexp-report")
    except HelpRequested:
        print(help_text("gpsexp-report", ReportConfig, EXAMPLES, "which runs go into which figure: "
                        "docs/sweeps.md (the report)"))
        return
    except _ConfigError as exc:
        print(f"gpsexp-report: error: {exc}", file=sys.stderr)
        sys.exit(2)
    _deprecation(flags)
    a = SimpleNamespace(experiment=cfg.experiment, figure=list(cfg.figure), task=list(cfg.task) or None,
                        run=list(cfg.run) or None, out=cfg.out, output_root=cfg.output_root,
                        tracking_uri=cfg.tracking_uri, yscale=cfg.yscale, no_log=not cfg.log,
                        threshold=[_threshold_arg(t) for t in cfg.threshold])
    # tracking_uri, else an explicit output_root (wins over $MLFLOW_TRACKING_URI), else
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
        data = {}
        if "tasks" in what:
            with progress(f"reading the curves of {len(launches)} launch(es)"):
                data = curves_of(client, launches, forced)
        figs = {}
        paper = {n: FIGURES[n].only(a.task) for n in FIGURES}  # --task: just those panels
        for n in (f for f in what if f in FIGURES):
            fig = paper[n]
            if not fig.panels:
                skip(f"Figure {n} has no panel for task {', '.join(a.task)} (its tasks: {', '.join(FIGURES[n].tasks)})")
                continue
            with progress(f"Figure {n}: reading its runs"):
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

    def draw(n: str, fdata: dict) -> None:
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

    for n, fdata in figs.items():
        with progress(f"Figure {n}: drawing"):
            draw(n, fdata)
    if "tasks" in what and data:
        with progress(f"drawing {len(data)} task figure(s)"):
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
                  f"{one_line(exc)}", file=sys.stderr)
            sys.exit(2)
        print(f"logged report run {rid} in experiment {a.experiment!r} (tag gpsexp.role=report)")


if __name__ == "__main__":
    main()
