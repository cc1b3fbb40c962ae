"""Figure 1 (budget) with every tuned method at the best setting its tuning study found (Figure 2
with ``--figure 2``).

    gpsexp-report --figure tuning --out outputs/tuning              # tuning_table.csv of sweeps/tune_*.yaml
    python sweeps/figure1_tuned.py outputs/tuning/tuning_table.csv [--figure 2] [--defaults] [--dry-run] [override ...]
    gpsexp-report --figure 1

For each study in the table (one per task and method) this runs one launch at the budget of
``figure1_budget.yaml`` (2 seeds, at most 30 iterations and 600 samples per seed, renders every
10 iterations), on held-out seeds 100 and 101 (the studies ran seeds 0 and 1), of the study's
preset (lqr with the GMM and 5 samples: gmm5; reps, rwr, cem with 20 samples: reps20, rwr20,
cem20) at the study's tuned value, tagged ``figure=1``, ``sweep=figure1_tuned`` and
``variant=tuned`` (its own configuration and legend entry, beside the default launches of the
same store) and ``tuned=<parameter>`` (the legend shows its value: "[tuned, beta 2.69]"). The tuned value is the best of the study's trials and of its default launch (tag
``variant=default``, same seeds and budget): where no trial beat the default (a tie keeps the
default), the tuned launch runs the default value. ``--defaults`` also runs each study's default setting on the same held-out
seeds (tag ``variant=default_heldout``), so that tuned and default compare on seeds neither was
chosen on; it is skipped where the tuned value is the default. Extra arguments are passed to every
``gpsexp`` command (e.g. ``output_root=...``). ``--dry-run`` prints the commands only.
``--figure 2``: the studies of Figure 2's methods (gps, mdgps: presets gps_gmm5, mdgps_gmm5; rwr_nn,
cem_nn with 20 samples), each at ``figure2_budget.yaml``'s budget (2 seeds, at most 30 iterations
and 600 samples, renders every 5), tagged ``figure=2``, ``sweep=figure2_tuned``.
"""
from __future__ import annotations

import argparse
import csv
from pathlib import Path

from gpsexp.tuning import goal_sign, run_commands, study_key

PRESETS = Path(__file__).resolve().parent.parent / "conf" / "preset"
# seed=100: held-out seeds (100, 101). The studies chose each value on seeds 0 and 1, where its
# result is biased towards luck (the best of 8 noisy trials); fresh seeds measure it without that.
BUDGETS = {1: ["seed=100", "seeds=2", "iterations=30", "max_samples=600", "render_every=10",
              "+tags.figure=1", "+tags.sweep=figure1_tuned"],
           2: ["seed=100", "seeds=2", "iterations=30", "max_samples=600", "render_every=5",
               "+tags.figure=2", "+tags.sweep=figure2_tuned"]}
METHODS = {1: ("lqr", "reps", "reps_pseudo", "rwr", "cem"), 2: ("gps", "mdgps", "rwr_nn", "cem_nn")}


def preset_of(row: dict) -> str:
    """The conf/preset name of a study row: ours (lqr) by prior and samples (gmm5, none20), GPS
    and MDGPS by method, prior and samples (mdgps_gmm5), the others by method and samples
    (reps20, rwr20, cem20, rwr_nn20)."""
    if row["method"] == "lqr":
        name = f"{row['prior']}{row['samples']}"
    elif row["method"] in ("gps", "mdgps"):
        name = f"{row['method']}_{row['prior']}{row['samples']}"
    else:
        name = f"{row['method']}{row['samples']}"
    if not (PRESETS / f"{name}.yaml").exists():
        raise SystemExit(f"figure1_tuned: no preset {name!r} in {PRESETS} for the study "
                         f"{row['task']} / {row['method']} ({row['samples']} samples)")
    return name


def _score(row: dict) -> float:
    """What a study's rows are ranked by: ``score`` (the value pooled with a confirmation on fresh
    seeds, sweeps/tune_confirm.py; NaN where a confirmed study's row was not confirmed), or
    ``final`` in tables without it."""
    return float(row.get("score") or row["final"])


def tuned_rows(table: Path, figure: int = 1) -> list[tuple[dict, dict | None]]:
    """Per study of Figure ``figure``'s methods in the tuning table (tuning_table.csv): (the row
    whose value the tuned launch runs, the study's default row or None). The tuned row is the
    better of the best trial and the default launch by the study's goal (min or max of ``final``,
    or of ``score`` where the study was confirmed on fresh seeds: _score); a trial must beat the
    default to replace it: on a tie (the walker's trials, all fallen at 0 m) the default is kept."""
    studies: dict[tuple, dict] = {}  # (task, method, prior, samples, parameter) -> {"best": row, "default": row}
    for r in csv.DictReader(table.open()):
        role = "best" if r["best"] == "True" else r["role"]
        if r["method"] in METHODS[figure] and role in ("best", "default"):
            studies.setdefault(study_key(r), {})[role] = r
    out = []
    for s in studies.values():
        if "best" not in s:
            continue
        best, default = s["best"], s.get("default")
        sign = goal_sign(best["goal"])
        if default is not None and sign * _score(default) <= sign * _score(best):
            best = default
        out.append((best, default))
    if not out:
        raise SystemExit(f"figure1_tuned: no best trial of Figure {figure}'s methods ({', '.join(METHODS[figure])}) "
                         f"in {table} (is it gpsexp-report's tuning_table.csv?)")
    return out


def commands(table: Path, extra: list[str], figure: int = 1, defaults: bool = False) -> list[list[str]]:
    """The gpsexp commands of Figure ``figure``'s tuned launches (tuned_rows), one per study, each
    followed with ``defaults`` by the study's default setting on the same seeds (unless the tuned
    value is the default)."""
    out = []
    for r, default in tuned_rows(table, figure):
        if "," in r["parameter"] or not r["parameter"]:
            raise SystemExit(f"figure1_tuned: the study {r['task']} / {r['method']} searched "
                             f"{r['parameter'] or 'no parameter'!r}; one parameter per study is supported")
        head = ["gpsexp", f"task={r['task']}", f"+preset={preset_of(r)}"]
        tag = f"+tags.tuned={r['parameter']}"  # the report's legend gives the parameter's value
        out.append([*head, f"{r['parameter']}={r['value']}", *BUDGETS[figure], "+tags.variant=tuned", tag, *extra])
        if defaults and r["role"] != "default":
            out.append([*head, *BUDGETS[figure], "+tags.variant=default_heldout", tag, *extra])
    return out


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("table", type=Path, help="tuning_table.csv written by gpsexp-report --figure tuning")
    p.add_argument("--figure", type=int, choices=(1, 2), default=1, help="the figure whose methods' studies to run")
    p.add_argument("--defaults", action="store_true",
                   help="also run each study's default setting on the held-out seeds (variant=default_heldout)")
    p.add_argument("--dry-run", action="store_true", help="print the commands, run nothing")
    p.add_argument("overrides", nargs="*", help="extra overrides for every gpsexp command")
    a = p.parse_intermixed_args(argv)
    if not a.table.is_file():
        raise SystemExit(f"figure1_tuned: {a.table} is not a file (run gpsexp-report --figure tuning first)")
    run_commands(commands(a.table, a.overrides, a.figure, a.defaults), a.dry_run, "figure1_tuned")


if __name__ == "__main__":
    main()
