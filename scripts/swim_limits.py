"""Diagnostic: how often the swimmer's joints sit at their limits during an LQR run.

python scripts/swim_limits.py PRIOR SAMPLES ITERS SEED [overrides as swim_prior_diag.py] [every=N]
Prints per iteration the eval distance and the fraction of sample time steps with |q| > lim - 5 deg
(lim from the model's jnt_range), per hinge joint, and the mean |q| in degrees.
"""
import sys
import numpy as np
sys.path.insert(0, "scripts")
from swim_prior_diag import build
prior, N, iters, seed = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
every, ov = 5, []
for a in sys.argv[5:]:
    if a.startswith("every="):
        every = int(a.split("=")[1])
    else:
        ov.append(a)
task, alg = build("swimmer", prior, N, seed, ov)
rng = task.model.jnt_range[3:5, 1]
lim = np.degrees(rng) if task.model.jnt_limited[3] else np.array([np.inf, np.inf])
for i in range(iters):
    log = alg.iterate()
    if (i + 1) % every == 0 or i == iters - 1:
        m = log.metrics
        X = alg.priors[0].points[-N:, :, 3:5] if alg.priors[0] is not None else None
        # the batch just sampled: take it from the log's eval and the prior buffer when available
        ev = log.eval["train0"].X[0]
        qd = np.degrees(np.abs(ev[:, 3:5]))
        frac = (qd > lim - 5).mean(0)
        s = ""
        if X is not None:
            qs = np.degrees(np.abs(X))
            s = f" samples@limit {np.round((qs > lim - 5).mean((0, 1)), 3)}"
        print(f"{i:3d} n={(i+1)*N:4d} eval {m['eval_distance_travelled']:6.3f} smp {m['distance_travelled']:6.3f} "
              f"eval@limit {np.round(frac, 3)} mean|q| {qd.mean(0).round(1)} max|q| {qd.max(0).round(1)}{s}", flush=True)
