"""Where do the controllers and the policy take the peg? Tip paths of a GPS / MDGPS run (diagnosis).

For a seed run of a hole task (peg2d_holes), from its last checkpoint: the noise-free tip path
(x against height) of each training condition's controller, and of the network policy (the kept
one of a ``keep_best`` run, as ``gpsexp-eval`` rolls out) on every training and test hole, one panel each, with a dot every second and a cross at the end. Shows
whether the controllers share an approach before they split to their holes, and what the policy
does where the holes differ (the policy does not see the hole).

    python scripts/hole_paths.py RUN_ID [--out hole_paths.png] [--output-root outputs | --tracking-uri URI]
"""
from __future__ import annotations

import argparse

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run")
    ap.add_argument("--out", default="hole_paths.png")
    ap.add_argument("--output-root", default="outputs")
    ap.add_argument("--tracking-uri", default=None)
    a = ap.parse_args()

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mlflow.tracking import MlflowClient
    from omegaconf import OmegaConf

    from gpsexp import evaluate, tracking
    from gpsexp.animation import point_path
    from gpsexp.lingauss import LinearGaussianController
    from gpsexp.sampling import sample_controller, sample_policy
    from gpsexp.tasks import make_task

    uri = tracking.resolve_uri(a.tracking_uri, a.output_root)
    client = MlflowClient(uri)
    rlog = tracking.RunLog(uri, a.run, client)
    cfg = OmegaConf.to_container(OmegaConf.create(rlog.download("config.yaml").decode()), resolve=True)
    task = make_task(cfg["task"])
    it, ckpt = evaluate._checkpoint(client, rlog)
    npol = evaluate.load_policy(ckpt)
    zeros = np.zeros((1, task.T, task.dU))

    def tip(cond, batch):
        return point_path(task, cond, batch.X[0])

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2), sharey=True)
    colors = plt.cm.viridis(np.linspace(0, 0.9, max(len(task.conditions), len(task.test_conditions))))
    kept = ckpt.get("best_iteration")  # keep_best: the policy is the kept one, the controllers the last
    which = f"policy of iteration {kept}" if kept is not None else "policy"
    panels = [(f"controllers of iteration {it}, training holes", task.conditions, "ctrl"),
              (f"{which}, training holes", task.conditions, "pol"), (f"{which}, test holes", task.test_conditions, "pol")]
    for ax, (title, conds, who) in zip(axes, panels):
        for i, cond in enumerate(conds):
            if who == "ctrl":
                b = sample_controller(task, cond, LinearGaussianController.from_state_dict(ckpt["ctrl"][i]), zeros)
            else:
                b = sample_policy(task, cond, npol, zeros)
            p = tip(cond, b)
            target = np.asarray(cond.target)
            ax.plot(p[:, 0], p[:, 2], color=colors[i], lw=1.2, label=f"{cond.label}: hole x {target[0]:.3f}, {b.metric[0]:.3f}")
            step = int(round(1.0 / task.dt))
            ax.plot(p[::step, 0], p[::step, 2], ".", color=colors[i])
            ax.plot(p[-1, 0], p[-1, 2], "x", color=colors[i], ms=9)
            ax.plot(target[0], target[2], "v", color=colors[i], ms=7)
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("tip x")
        ax.legend(fontsize=7, loc="upper right")
    axes[0].set_ylabel("tip height")
    fig.suptitle(f"{cfg['task']['name']} / {cfg['algo']['name']}, seed run {a.run[:8]}, checkpoint {it}: tip paths "
                 f"(dots every second, x: end, triangle: slot bottom; legend: hole position, metric)", fontsize=9)
    fig.tight_layout()
    fig.savefig(a.out, dpi=72)
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
