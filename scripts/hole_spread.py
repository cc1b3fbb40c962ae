"""The hole-spread study from its MLflow runs: holes found against the spread of the holes.

For every seed run tagged ``study=<tag>`` (sweeps/hole_spread.yaml: ``study=hole_spread``) on a hole
task, the noise-free policy's distance on each training and test hole, at the last iteration and at
the kept one (``best_policy_iteration`` with ``algo.keep_best``, else the iteration whose mean over
the training holes is lowest: the same rule, by the training holes only). A hole counts as found
below ``--found`` (0.1: a third of the way into the 0.15-deep slot). Prints one markdown row per
(task, method) and draws the holes found (mean over the seeds) against the spread, a line per
method, training solid and test dashed.

    python scripts/hole_spread.py [--tag hole_spread] [--output-root outputs | --tracking-uri URI ...]
                                  [--out docs/figures/hole_spread.png] [--found 0.1] [--which kept|last]
                                  [--draw METHOD ...]
"""
from __future__ import annotations

import argparse
import re
from collections import defaultdict

import numpy as np

SPREAD = {"peg2d_holes_s012": 0.012, "peg2d_holes_s05": 0.05, "peg2d_holes_s10": 0.1, "peg2d_holes": 0.2,
          "peg3d_holes_s05": 0.05, "peg3d_holes": 0.1}


def method_of(params: dict) -> str:
    """The method of a run from its logged parameters: GPS or MDGPS, and the mechanism it uses (the
    presets mdgps_onpolicy, mdgps_blind_peg, gps_badmm, gps_dart, gps_dagger, gps_gains; the
    options perturb and policy.clock; no prior)."""
    algo = params.get("algo.name", "?")
    name = {"gps": "GPS", "mdgps": "MDGPS"}.get(algo, algo)
    marks = []
    if params.get("algo.sample_on_policy") == "True":
        name = "on-policy MDGPS"
    if params.get("algo.shared_step") == "True":
        marks.append("reference blind peg")
    if params.get("algo.dual_update") == "reference":
        marks.append("BADMM-like dual")
    if int(params.get("algo.dart.samples", 0) or 0) > 0 or float(params.get("algo.dart.scale", 0) or 0) > 0:
        marks.append("DART")
    if int(params.get("algo.dagger.samples", 0) or 0) > 0:
        marks.append("DAgger")
    if int(params.get("algo.perturb.copies", 0) or 0) > 0:
        marks.append("perturbed states")
    if int(params.get("algo.policy.clock", 0) or 0) > 0:
        marks.append("clock")
    if params.get("prior.name", params.get("prior")) == "none" or params.get("tags.prior") == "none":
        marks.append(f"no prior, {params.get('samples', params.get('tags.samples', '?'))} samples")
    if params.get("tags.variant"):
        marks.append(params["tags.variant"])
    return name + (f" ({', '.join(marks)})" if marks else "")


def per_hole(client, run_id: str, metric: str, which: str) -> tuple[list, list, int]:
    """(training holes, test holes, iteration) of one seed run."""
    hist = {}
    keys = [k for k in client.get_run(run_id).data.metrics if re.match(rf"(policy|test)_{metric}/(train|test)\d+$", k)]
    for k in keys + [f"policy_{metric}", "best_policy_iteration"]:
        for m in client.get_metric_history(run_id, k):
            hist.setdefault(k, {})[m.step] = m.value
    steps = sorted(hist.get(f"policy_{metric}", {}))
    if not steps:
        return [], [], 0
    if which == "last":
        it = steps[-1]
    elif "best_policy_iteration" in hist:
        it = int(hist["best_policy_iteration"][steps[-1]])
    else:
        it = min(steps, key=lambda s: hist[f"policy_{metric}"][s])
    train = [hist[k][it] for k in sorted(k for k in keys if "/train" in k) if it in hist[k]]
    test = [hist[k][it] for k in sorted(k for k in keys if "/test" in k) if it in hist[k]]
    return train, test, it


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tag", default="hole_spread")
    ap.add_argument("--output-root", action="append", default=None,
                    help="a store's folder (repeat it to read several stores; default outputs)")
    ap.add_argument("--tracking-uri", action="append", default=None, help="a store's URI (repeatable)")
    ap.add_argument("--out", default="hole_spread.png")
    ap.add_argument("--found", type=float, default=0.1)
    ap.add_argument("--which", choices=("kept", "last"), default="kept")
    ap.add_argument("--draw", action="append", default=None, metavar="METHOD",
                    help="draw only this method, as the table names it (repeatable; default: every method "
                         "measured at two spreads or more in a panel; the table lists all)")
    a = ap.parse_args()

    from mlflow.tracking import MlflowClient

    from gpsexp import tracking

    uris = list(a.tracking_uri or []) + [tracking.resolve_uri(None, root) for root in a.output_root or []]
    uris = uris or [tracking.resolve_uri(None, "outputs")]
    uri = ", ".join(uris)
    runs = []
    for one in uris:
        client = MlflowClient(one)
        for exp in client.search_experiments():
            runs += [(client, r) for r in client.search_runs(
                [exp.experiment_id], f"tags.study = '{a.tag}' and tags.`gpsexp.role` = 'seed' "
                "and attributes.status = 'FINISHED'", max_results=5000)]
    table = defaultdict(list)
    for client, r in runs:
        task = r.data.tags.get("task")
        if task not in SPREAD:
            continue
        train, test, it = per_hole(client, r.info.run_id, "target_distance", a.which)
        if train:
            table[(task, method_of({**r.data.params, **{f"tags.{k}": v for k, v in r.data.tags.items()}}))].append(
                (int(r.data.tags.get("seed", -1)), train, test, it))
    print(f"| task (spread) | method | seed | iteration | per training hole | per test hole | found (train / test) |")
    print("|---|---|---|---|---|---|---|")
    curves = defaultdict(dict)
    for (task, method), rows in sorted(table.items(), key=lambda kv: (SPREAD[kv[0][0]], kv[0][1])):
        found = []
        for seed, train, test, it in sorted(rows):
            ft, fs = sum(v < a.found for v in train), sum(v < a.found for v in test)
            found.append((ft, fs))
            print(f"| {task} (+-{SPREAD[task]:g}) | {method} | {seed} | {it} | {' '.join(f'{v:.3f}' for v in train)} | "
                  f"{' '.join(f'{v:.3f}' for v in test)} | {ft} / {fs} |")
        dim = "3D" if task.startswith("peg3d") else "2D"
        curves[(dim, method)][SPREAD[task]] = (np.mean([f for f, _ in found]), np.mean([s for _, s in found]),
                                               sum(f >= 3 and s >= 3 for f, s in found), len(found))
    print()
    for (dim, method), pts in sorted(curves.items()):
        print(f"{dim} {method}: " + ", ".join(f"+-{s:g}: {t:.2f} / {u:.2f} found (seeds with 3+/3+: {k} of {n})"
                                              for s, (t, u, k, n) in sorted(pts.items())))
    if not curves:
        print(f"no finished seed runs tagged study={a.tag} at {uri}")
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker
    from matplotlib.lines import Line2D

    if a.draw:
        unknown = sorted(set(a.draw) - {m for _, m in curves})
        if unknown:
            raise SystemExit(f"--draw {unknown[0]!r}: no such method in the runs; measured: "
                             + ", ".join(sorted({m for _, m in curves})))
        curves = {k: v for k, v in curves.items() if k[1] in a.draw}
    else:  # per panel: the methods with a line, or every method where none has one
        drawn = {}
        for dim in {d for d, _ in curves}:
            panel = {k: v for k, v in curves.items() if k[0] == dim}
            drawn.update({k: v for k, v in panel.items() if len(v) >= 2} or panel)
        curves = drawn
    dims = sorted({d for d, _ in curves})
    spreads = {dim: sorted({x for (d, _), pts in curves.items() if d == dim for x in pts}) for dim in dims}
    widths = [max(2, len(spreads[dim])) for dim in dims]
    methods = sorted({m for _, m in curves})
    rows = -(-(len(methods) + 2) // 4)  # the shared legend below: 4 columns, the methods and 2 line styles
    fig, axes = plt.subplots(1, len(dims), figsize=(1.9 * sum(widths) + 1.2 * len(dims), 3.6 + 0.22 * rows),
                             squeeze=False, gridspec_kw={"width_ratios": widths})
    for ax, dim in zip(axes[0], dims):
        for (d, method), pts in sorted(curves.items()):
            if d != dim:
                continue
            s = sorted(pts)
            color = f"C{methods.index(method)}"  # one colour per method in every panel
            ax.plot(s, [pts[x][0] for x in s], "o-", color=color)
            ax.plot(s, [pts[x][1] for x in s], "s--", color=color)
        ax.set_xscale("log")
        ax.set_xticks(spreads[dim], [f"{x:g}" for x in spreads[dim]])
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.set_xlabel("hole spread (+- m around the nominal slot)")
        ax.set_ylabel(f"holes found of 4 (below {a.found:g})")
        ax.set_ylim(-0.1, 4.1)
        ax.set_title(f"{dim} insertion: the {a.which} policy, mean over seeds")
        ax.grid(alpha=0.3)
    handles = [Line2D([], [], color=f"C{i}", lw=2, label=m) for i, m in enumerate(methods)]
    handles += [Line2D([], [], color="k", marker="o", ls="-", label="training holes"),
                Line2D([], [], color="k", marker="s", ls="--", label="test holes")]
    fig.tight_layout(rect=(0, 0.045 * rows + 0.01, 1, 1))
    fig.legend(handles=handles, loc="lower center", ncol=4, fontsize=7, frameon=False)
    fig.savefig(a.out, dpi=110)
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
