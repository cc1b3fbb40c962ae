"""Scripted feasibility check of the peg insertion tasks (not a test; prints a table).

For every condition of conf/task/{peg2d,peg2d_holes,peg3d,peg3d_holes}.yaml:
* a computed-torque tracker of an IK path (gpsexp.tasks.peg.scripted_insertion) aimed at the hole:
  the min tip-to-bottom distance must be ~0 (the peg fits);
* the same motion aimed 3 cm off along each horizontal axis: the peg must stay blocked at the
  surface (distance > 0.1, since the slot is 0.15 deep);
* the initial controller (PD hold + smoothed noise as the LQR sampler draws it): RMS and max tip
  displacement from the initial pose, and that the state stays finite.

Usage: python scripts/peg_feasibility.py [task ...]
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from omegaconf import OmegaConf
from scipy.ndimage import gaussian_filter1d

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gpsexp.tasks import make_task  # noqa: E402
from gpsexp.tasks.peg import scripted_insertion  # noqa: E402


def min_dist(task, X, cond) -> float:
    return float(task.metric(X[None], cond)[0])


def init_noise_stats(task, cond, n: int = 5, seed: int = 0):
    """RMS / max tip displacement (m) under the initial controller with smoothed unit noise."""
    ctrl = task.init_controller(cond)
    rng = np.random.default_rng(seed)
    dev = []
    for _ in range(n):
        xi = gaussian_filter1d(rng.standard_normal((task.T, task.dU)), 2.0, axis=0)
        xi /= xi.std(axis=0)
        x = task.reset(cond)
        X = np.empty((task.T, task.dX))
        for t in range(task.T):
            X[t] = x
            x = task.step(ctrl.K[t] @ x + ctrl.k[t] + ctrl.chol[t] @ xi[t])
        assert np.all(np.isfinite(X))
        P = task.kinematics(X[None], cond, jacobian=False)["point"][0]
        dev.append(np.linalg.norm(P - P[0], axis=-1))
    dev = np.array(dev)
    return float(np.sqrt((dev**2).mean())), float(dev.max())


def main(names):
    for name in names:
        task = make_task(OmegaConf.load(ROOT / "conf" / "task" / f"{name}.yaml"))
        axes = [0] if task.nq == 3 else [0, 1]
        print(f"== {name}: dX={task.dX} dU={task.dU} T={task.T} dt={task.dt}")
        for cond in task.conditions + task.test_conditions:
            X, _ = scripted_insertion(task, cond)
            d0 = min_dist(task, X, cond)
            off = []
            for ax in axes:
                for sgn in (1, -1):
                    X, _ = scripted_insertion(task, cond, aim_offset=0.03 * sgn * np.eye(3)[ax])
                    off.append(min_dist(task, X, cond))
            rms, mx = init_noise_stats(task, cond, n=3)
            start = float(np.linalg.norm(task.kinematics(cond.x0[None, None], cond, False)["point"][0, 0]
                                         - cond.target))
            print(f"  {cond.label:7s} hole {np.round(cond.target, 4)} start dist {start:.3f}  "
                  f"insert min dist {d0 * 1000:.2f} mm  off-3cm min dist {min(off):.3f}  "
                  f"init noise tip rms {rms * 100:.1f} cm max {mx * 100:.1f} cm")


if __name__ == "__main__":
    main(sys.argv[1:] or ["peg2d", "peg2d_holes", "peg3d", "peg3d_holes"])
