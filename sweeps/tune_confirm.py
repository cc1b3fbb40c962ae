"""Confirm the tuning studies' winners on fresh seeds before the tuned launches use them.

    gpsexp-report --figure tuning --out outputs/tuning        # tuning_table.csv of sweeps/tune_*.yaml
    python sweeps/tune_confirm.py outputs/tuning/tuning_table.csv [--top 3] [--seed 200] [--task ...] [--method ...] [--dry-run] [override ...]
    gpsexp-report --figure tuning --out outputs/tuning        # the table again, now ranked by the pooled score
    python sweeps/figure1_tuned.py outputs/tuning/tuning_table.csv [--figure 2] [--defaults] ...

A study picks the best of its trials on 2 seeds, which favours the luckiest draw: on the Figure 2
studies, 4 of the 7 winners that differed from the default lost or reversed their gain on held-out
seeds (docs/results.md). For each study in the table this runs its ``--top`` best trials and its
default once more, with the study's own config (``sweeps/tune_<method>.yaml`` without ``-m``: the
same budget and objective) on the seeds from ``--seed`` (200 and 201 by default: neither the
study's 0 and 1 nor the held-out 100 and 101), tagged ``variant=confirm``. The report then pools
each confirmed row's value over all its seeds (``score``, gpsexp.tuning) and ranks only the
confirmed rows, and ``figure1_tuned.py`` runs the pooled winner. Launches that already finished are
skipped by ``gpsexp`` itself (the same config), so an interrupted confirmation can be started
again. Extra arguments are passed to every ``gpsexp`` command (e.g. ``output_root=...``, which
must name the studies' store for the report to pool them).
"""
from __future__ import annotations

import argparse
import csv
from pathlib import Path

from gpsexp.tuning import CONFIRM_VARIANT, confirm_candidates, run_commands

SWEEPS = Path(__file__).resolve().parent


def config_of(row: dict) -> str:
    """The tuning config of a study row: sweeps/tune_<method>.yaml."""
    name = f"tune_{row['method']}"
    if not (SWEEPS / f"{name}.yaml").exists():
        raise SystemExit(f"tune_confirm: no tuning config {name}.yaml in {SWEEPS} for the study "
                         f"{row['task']} / {row['method']}")
    return name


def commands(table: Path, extra: list[str], top: int = 3, seed: int = 200, tasks: list[str] | None = None,
             methods: list[str] | None = None) -> list[list[str]]:
    """The gpsexp commands of the confirmation launches (confirm_candidates), one per confirmed row:
    the study's config at the row's value (the default: no override) on seeds ``seed``, ``seed`` + 1
    (the study's ``seeds``); only the studies of ``tasks`` and ``methods`` where given."""
    rows = list(csv.DictReader(table.open()))
    if not rows or "role" not in rows[0]:
        raise SystemExit(f"tune_confirm: {table} has no tuning rows (is it gpsexp-report's tuning_table.csv?)")
    for name, wanted in (("task", tasks), ("method", methods)):
        have = sorted({r[name] for r in rows})
        bad = sorted(set(wanted or ()) - set(have))
        if bad:
            raise SystemExit(f"tune_confirm: --{name} {','.join(bad)}: no such study in {table} "
                             f"(its {name}s: {', '.join(have)})")
        if wanted:
            rows = [r for r in rows if r[name] in wanted]
    try:
        picked = confirm_candidates(rows, top)
    except ValueError as e:
        raise SystemExit(f"tune_confirm: --top {top}: the number of best trials to confirm must be >= 1") from e
    out = []
    for r in picked:
        if "," in r["parameter"] or not r["parameter"]:
            raise SystemExit(f"tune_confirm: the study {r['task']} / {r['method']} searched "
                             f"{r['parameter'] or 'no parameter'!r}; one parameter per study is supported")
        value = [] if r["role"] == "default" else [f"{r['parameter']}={r['value']}"]
        out.append(["gpsexp", "--config-dir", str(SWEEPS), "--config-name", config_of(r), f"task={r['task']}",
                    *value, f"seed={seed}", f"+tags.variant={CONFIRM_VARIANT}", *extra])
    return out


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("table", type=Path, help="tuning_table.csv written by gpsexp-report --figure tuning")
    p.add_argument("--top", type=int, default=3, help="how many of each study's best trials to confirm (default 3)")
    p.add_argument("--seed", type=int, default=200, help="the first confirmation seed (default 200)")
    p.add_argument("--task", default="", help="only the studies of these tasks (comma-separated)")
    p.add_argument("--method", default="", help="only the studies of these methods (comma-separated)")
    p.add_argument("--dry-run", action="store_true", help="print the commands, run nothing")
    p.add_argument("overrides", nargs="*", help="extra overrides for every gpsexp command")
    a = p.parse_intermixed_args(argv)
    if not a.table.is_file():
        raise SystemExit(f"tune_confirm: {a.table} is not a file (run gpsexp-report --figure tuning first)")
    if a.seed < 0:
        raise SystemExit(f"tune_confirm: --seed {a.seed}: seeds are >= 0")
    tasks, methods = ([x for x in v.split(",") if x] for v in (a.task, a.method))
    run_commands(commands(a.table, a.overrides, a.top, a.seed, tasks, methods), a.dry_run, "tune_confirm")


if __name__ == "__main__":
    main()
