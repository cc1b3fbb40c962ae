"""Throwaway diagnostic: algo=lqr with prior=none, but the per-step dynamics fit pools the
transitions of steps t-w..t+w (monkeypatched; gpsexp/algos/lqr.py is not edited).

python scripts/lqr_window_fit.py TASK SAMPLES W ITERS [key=value algo overrides]
"""
import sys
import time

import numpy as np
from omegaconf import OmegaConf

import gpsexp.algos.lqr as lqr_mod
from gpsexp import dynamics
from gpsexp.lingauss import LinearGaussianDynamics
from gpsexp.tasks import make_task

name, N, W, iters = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
over = dict(a.split("=") for a in sys.argv[5:])
plain_fit = dynamics.fit


def window_fit(X, U, prior=None, regularization=1e-6, **kw):
    if prior is not None or W == 0:
        return plain_fit(X, U, prior=prior, regularization=regularization, **kw)
    inp = np.concatenate([X[:, :-1], U[:, :-1]], 2).transpose(1, 0, 2)
    out = X[:, 1:].transpose(1, 0, 2)
    Y = np.concatenate([inp, out], 2)  # (T-1, N, D)
    Tm, n, D = Y.shape
    # windowed first and second moments via cumulative sums over t
    S1 = np.cumsum(np.concatenate([np.zeros((1, D)), Y.sum(1)]), 0)
    S2 = np.cumsum(np.concatenate([np.zeros((1, D, D)), np.einsum("tni,tnj->tij", Y, Y)]), 0)
    lo = np.clip(np.arange(Tm) - W, 0, Tm)
    hi = np.clip(np.arange(Tm) + W + 1, 0, Tm)
    cnt = ((hi - lo) * n)[:, None]
    mu = (S1[hi] - S1[lo]) / cnt
    S = (S2[hi] - S2[lo]) / cnt[:, :, None] - mu[:, :, None] * mu[:, None, :]
    S = 0.5 * (S + np.swapaxes(S, 1, 2))
    a = inp.shape[2]
    Fm, fv, cov = dynamics.condition_gaussian(mu, S, a, regularization)
    x0mu, x0cov = dynamics.initial_state_fit(X[:, 0])
    return LinearGaussianDynamics(Fm, fv, cov, x0mu, x0cov)


lqr_mod.dynamics.fit = window_fit  # lqr.py calls dynamics.fit through the module
task = make_task(OmegaConf.to_container(OmegaConf.load(f"conf/task/{name}.yaml")))
cfg = {k: float(v) for k, v in over.items()}
algo = lqr_mod.LQR(task, cfg, {"name": "none"}, N, np.random.default_rng(0))
for i in range(iters):
    t0 = time.perf_counter()
    log = algo.iterate()
    m = log.metrics
    print(f"it {i:3d} samples {(i + 1) * N:4d} metric {m[task.metric_name]:.4f} eval {m['eval_' + task.metric_name]:.4f} "
          f"cost {m['cost']:.1f} step_mult {m['step_mult']:.3f} eta {m['eta']:.3g} {time.perf_counter() - t0:.1f}s",
          flush=True)
