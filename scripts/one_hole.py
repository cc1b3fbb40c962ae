"""One hole, and the S-step mechanisms, from their MLflow runs: does the network insert the peg?

For every finished seed run tagged ``study=<tag>`` (sweeps/one_hole.yaml: ``one_hole``;
sweeps/mechanisms.yaml: ``mechanisms``): the noise-free policy's distance at iteration ``--at``
(the last iterate, ``policy_<metric>``) and the kept policy's (``best_policy_<metric>``, the best
iterate on the training conditions up to there, with its iteration), the controllers' noise-free
distance at the same iteration, and how many iterations up to there had the policy inserted (below
``--inserted``, 0.05). One markdown row per (task, method, seed), then per (task, method) the seeds
whose kept and whose last policy are below 0.05.

    python scripts/one_hole.py [--tag one_hole] [--at 40] [--output-root outputs | --tracking-uri URI]
    python scripts/one_hole.py --tag walker_gains --goal max --success 3    # any task: its own level
"""
from __future__ import annotations

import argparse
import os
import sys
from collections import defaultdict

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from hole_spread import method_of  # noqa: E402


def history(client, run_id: str, key: str) -> dict[int, float]:
    return {m.step: m.value for m in client.get_metric_history(run_id, key)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tag", default="one_hole")
    ap.add_argument("--at", type=int, default=None, help="iteration to read (default: each run's last)")
    ap.add_argument("--output-root", default="outputs")
    ap.add_argument("--tracking-uri", default=None)
    ap.add_argument("--inserted", "--success", dest="inserted", type=float, default=0.05,
                    help="the success level: below it (--goal min: inserted), or above it (--goal max)")
    ap.add_argument("--goal", choices=["min", "max"], default="min",
                    help="max for a metric to maximize (the walker: python scripts/one_hole.py --tag walker_gains "
                         "--goal max --success 3)")
    a = ap.parse_args()

    from mlflow.tracking import MlflowClient

    from gpsexp import tracking

    uri = tracking.resolve_uri(a.tracking_uri, a.output_root)
    client = MlflowClient(uri)
    runs = []
    for exp in client.search_experiments():
        runs += client.search_runs([exp.experiment_id], f"tags.study = '{a.tag}' and tags.`gpsexp.role` = 'seed' "
                                   "and attributes.status = 'FINISHED'", max_results=5000)
    def good(v):
        return v is not None and (v < a.inserted if a.goal == "min" else v >= a.inserted)

    rows = defaultdict(list)
    for r in runs:
        metric = r.data.params.get("task.metric.name", "target_distance")
        pol = history(client, r.info.run_id, f"policy_{metric}")
        if not pol:
            continue
        last = max(pol) if a.at is None else min(a.at, max(pol))
        kept = history(client, r.info.run_id, f"best_policy_{metric}")
        kept_it = history(client, r.info.run_id, "best_policy_iteration")
        ctrl = history(client, r.info.run_id, f"eval_{metric}")
        if not kept:  # keep_best off: the best iterate by the same rule, for comparison
            best = (min if a.goal == "min" else max)((s for s in pol if s <= last), key=lambda s: pol[s])
            kept, kept_it = {last: pol[best]}, {last: best}
        n_in = sum(good(v) for s, v in pol.items() if s <= last)
        params = {**r.data.params, **{f"tags.{k}": v for k, v in r.data.tags.items()}}
        rows[(r.data.tags.get("task"), method_of(params))].append(
            (int(r.data.tags.get("seed", -1)), last, pol[last], kept.get(last), kept_it.get(last), ctrl.get(last), n_in))
    if not rows:
        print(f"no finished seed runs tagged study={a.tag} at {uri}")
        return
    what = "inserted" if a.goal == "min" else f"at {a.inserted:g} or more"
    print(f"| task | method | seed | iteration | last policy | kept policy (iteration) | controllers | iterations {what} |")
    print("|---|---|---|---|---|---|---|---|")
    verdicts = []
    for (task, method), rs in sorted(rows.items()):
        for seed, it, p, k, kit, c, n in sorted(rs):
            kept = "-" if k is None else f"{k:.4f} ({int(kit)})"
            print(f"| {task} | {method} | {seed} | {it} | {p:.4f} | {kept} | {c:.4f} | {n} |")
        ok_kept = sum(good(k) for _, _, _, k, _, _, _ in rs)
        ok_last = sum(good(p) for _, _, p, _, _, _, _ in rs)
        level = f"below {a.inserted:g}" if a.goal == "min" else f"at {a.inserted:g} or more"
        verdicts.append(f"{task} {method}: kept policy {level} on {ok_kept} of {len(rs)} seeds, "
                        f"last iterate on {ok_last} of {len(rs)}")
    print()
    print("\n".join(verdicts))


if __name__ == "__main__":
    main()
