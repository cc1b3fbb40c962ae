"""Diagnostic: GMM prior with a time coordinate (clusters local in time), by monkeypatch.

python scripts/swim_time_gmm.py ITERS SEED [prior.k=v ...]   (prior.time_scale=S, default 1)
Each buffered point [x_t, u_t, x_{t+1}] gets a leading feature tau = time_scale * t / (T-1) * sd,
the GMM is fitted on [tau, y]; the NIW prior for step t uses responsibilities of [tau_t, y] and
drops the tau row/column (Gaussian marginal).
"""
import sys
import numpy as np
from gpsexp.dynamics import prior as P
from gpsexp.dynamics.regression import NIW
sys.path.insert(0, "scripts")
import swim_prior_diag

SCALE = 1.0
for a in list(sys.argv):
    if a.startswith("prior.time_scale="):
        SCALE = float(a.split("=")[1]); sys.argv.remove(a)

def _aug(points):  # (n, Tp, D) -> (n, Tp, D+1)
    n, Tp, D = points.shape
    tau = SCALE * np.linspace(0.0, 1.0, Tp)
    return np.concatenate([np.broadcast_to(tau[None, :, None], (n, Tp, 1)), points], axis=2)

class TimeGMMPrior(P.GMMPrior):
    def refit(self):
        data = _aug(self.points).reshape(-1, self.points.shape[2] + 1)
        K = self.choose_K(data.shape[0])
        if self.shrinkage is None:
            self.gmm.shrinkage = float(data.shape[1])
        self.gmm.fit(data, K, warm_start=self.warm_start)
        return self
    def eval_batch(self, points):
        Y = np.asarray(points)
        B, N, D = Y.shape
        tau = SCALE * np.linspace(0.0, 1.0, B)
        Ya = np.concatenate([np.broadcast_to(tau[:, None, None], (B, N, 1)), Y], axis=2)
        niw = self.gmm.inference_batch(Ya, self.strength)
        return NIW(niw.mu0[:, 1:], niw.Phi[:, 1:, 1:], niw.m, niw.n0)

import gpsexp.algos.lqr as L
L.dynamics.GMMPrior = TimeGMMPrior
iters, seed = int(sys.argv[1]), int(sys.argv[2])
task, alg = swim_prior_diag.build("swimmer", "gmm", 5, seed, sys.argv[3:])
for i in range(iters):
    m = alg.iterate().metrics
    if (i + 1) % 5 == 0:
        print(f"{i:3d} n={(i+1)*5:4d} eval {m['eval_distance_travelled']:6.3f} smp {m['distance_travelled']:6.3f} cost {m['cost']:7.1f} K {alg.priors[0].K}", flush=True)
