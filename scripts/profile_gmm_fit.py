"""Throwaway: time/profile the dynamics fit (GMM refit + per-step NIW fit) from a saved run state.

python scripts/profile_gmm_fit.py path/to/checkpoints/state.pkl
"""
import pickle
import sys
import time

import numpy as np

from gpsexp import dynamics

st = pickle.load(open(sys.argv[1], "rb"))
pd = st["algo"]["priors"][0]
prior = dynamics.GMMPrior(rng=np.random.default_rng(0)).load_state_dict(pd)
P = prior.points
print("buffer", P.shape, "K", prior.K)
for warm in (True, False):
    prior.load_state_dict(pd)
    prior.warm_start = warm
    t0 = time.perf_counter()
    prior.refit()
    g = prior.gmm
    print(f"warm={warm}: refit {time.perf_counter() - t0:.2f}s, EM iterations {g.n_iterations}, "
          f"converged {g.converged}, reseeds {g.reseed_iterations}")
N = 5
D = P.shape[2]
Xlast = P[-N:]
t0 = time.perf_counter()
niw = prior.eval_batch(Xlast.transpose(1, 0, 2))
print(f"eval_batch (T-1={P.shape[1]} steps): {time.perf_counter() - t0:.2f}s")
