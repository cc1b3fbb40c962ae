"""Diagnostic: one-step prediction error of the fitted dynamics on held-out rollouts.

python scripts/dyn_fit_quality.py peg3d [ctrl_pickle]
Fits with prior=none (N=20, various regularization) and GMM (N=5) on rollouts of the init
controller (or a checkpointed controller), evaluates the mean predicted x_{t+1} vs actual on
50 held-out rollouts of the same controller, relative to the variance of x_{t+1} - x_t.
"""
import pickle
import sys

import numpy as np
from omegaconf import OmegaConf

from gpsexp import dynamics
from gpsexp.lingauss import LinearGaussianController
from gpsexp.sampling import sample_controller, smooth_noise
from gpsexp.tasks import make_task

name = sys.argv[1]
task = make_task(OmegaConf.to_container(OmegaConf.load(f"conf/task/{name}.yaml")))
cond = task.conditions[0]
if len(sys.argv) > 2:
    ctrl = LinearGaussianController.from_state_dict(pickle.load(open(sys.argv[2], "rb"))["ctrl"][0])
else:
    ctrl = task.init_controller(cond)
rng = np.random.default_rng(1)


def batch(n):
    return sample_controller(task, cond, ctrl, smooth_noise(rng, n, task.T, task.dU))


test = batch(50)
Xt, Ut = test.X, test.U
dX = task.dX
dx = Xt[:, 1:] - Xt[:, :-1]
base = ((dx - dx.mean(0)) ** 2).mean()


def err(dyn):
    Z = np.concatenate([Xt[:, :-1], Ut[:, :-1]], -1)
    pred = np.einsum("tij,ntj->nti", dyn.Fm, Z) + dyn.fv
    e = ((pred - Xt[:, 1:]) ** 2).mean()
    return e / base


tr20 = batch(20)
for reg in (1e-6, 1e-4, 1e-3, 1e-2):
    print(f"none N=20 reg={reg:g}: rel one-step err {err(dynamics.fit(tr20.X, tr20.U, regularization=reg)):.4f}")
tr40 = batch(40)
print(f"none N=40: {err(dynamics.fit(tr40.X, tr40.U)):.4f}")
for n_iter in (1, 4):
    pr = dynamics.GMMPrior(rng=np.random.default_rng(0))
    for i in range(n_iter):
        b5 = batch(5)
        pr.update(b5.X, b5.U)
    print(f"gmm N=5 after {n_iter} batches: {err(dynamics.fit(b5.X, b5.U, prior=pr)):.4f}")


def fit_rel_ridge(X, U, lam):
    """Per-step fit with ridge lam * diag(Sigma_pp) (scale-free) instead of an absolute one."""
    inp = np.concatenate([X[:, :-1], U[:, :-1]], 2).transpose(1, 0, 2)
    out = X[:, 1:].transpose(1, 0, 2)
    Y = np.concatenate([inp, out], 2)
    mu, S = dynamics.empirical_moments(Y)
    a = inp.shape[2]
    S = S.copy()
    idx = np.arange(a)
    S[:, idx, idx] *= 1 + lam
    S[:, idx, idx] += 1e-9
    Fm, fv, cov = dynamics.condition_gaussian(mu, S, a)
    class D: pass
    d = D(); d.Fm, d.fv = Fm, fv
    return d


for lam in (0.01, 0.03, 0.1, 0.3):
    print(f"none N=20 relative ridge {lam}: {err(fit_rel_ridge(tr20.X, tr20.U, lam)):.4f}")


def fit_window(X, U, w):
    """Per-step fit pooling the transitions of steps t-w..t+w (no prior)."""
    inp = np.concatenate([X[:, :-1], U[:, :-1]], 2).transpose(1, 0, 2)
    out = X[:, 1:].transpose(1, 0, 2)
    Y = np.concatenate([inp, out], 2)  # (T-1, N, D)
    Tm = Y.shape[0]
    Yw = np.stack([np.concatenate([Y[s] for s in range(max(0, t - w), min(Tm, t + w + 1))]) for t in range(Tm)]
                  ) if False else None
    mus, Ss = [], []
    for t in range(Tm):
        P = np.concatenate([Y[s] for s in range(max(0, t - w), min(Tm, t + w + 1))])
        mus.append(P.mean(0)); Ss.append(np.cov(P.T, bias=True))
    mu, S = np.array(mus), np.array(Ss)
    a = inp.shape[2]
    Fm, fv, cov = dynamics.condition_gaussian(mu, S, a, 1e-6)
    class D: pass
    d = D(); d.Fm, d.fv = Fm, fv
    return d


for w in (1, 2, 4):
    print(f"none N=20 time window +-{w}: {err(fit_window(tr20.X, tr20.U, w)):.4f}")
