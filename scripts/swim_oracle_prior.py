"""Diagnostic: LQR (samples=5) on the swimmer with an oracle-ish prior built from EXTRA on-policy
rollouts each iteration (not counted as samples), to separate prior quality from data scarcity.

python scripts/swim_oracle_prior.py MODE ITERS SEED [NEXTRA] [overrides]
MODE: bufniwW -> per-step Gaussian of the algorithm's buffer (steps t-W..t+W), strength 1
      niw   -> prior = per-step Gaussian of NEXTRA fresh rollouts of the current controller (strength 1)
      gmm   -> prior = GMMPrior (default settings) fitted on NEXTRA fresh rollouts only
      gmmbuf-> the normal GMM prior (buffer of the algorithm's own samples), for reference
"""
import sys
import numpy as np
from gpsexp import dynamics
from gpsexp.dynamics.regression import NIW, empirical_moments
from gpsexp.sampling import sample_controller, smooth_noise
sys.path.insert(0, "scripts")
from swim_prior_diag import build

mode, iters, seed = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
nextra = int(sys.argv[4]) if len(sys.argv) > 4 else 60
task, alg = build("swimmer", "gmm", 5, seed, sys.argv[5:])
xrng = np.random.default_rng(999)
cur = {"ctrl": alg.ctrl[0]}

def _fit(m, batch):
    cond = task.conditions[m]
    cost = task.cost_expansion(batch.X, batch.U, cond)
    if mode == "gmmbuf":
        alg.priors[m].update(batch.X, batch.U)
        return dynamics.fit(batch.X, batch.U, prior=alg.priors[m]), cost
    if mode.startswith("bufniw"):  # per-step Gaussian of the buffered trajectories (time window w)
        alg.priors[m].update(batch.X, batch.U)
        P = alg.priors[m].points  # (n_traj, T-1, D)
        w = int(mode[6:] or 0)
        Tm = P.shape[1]
        Y = np.stack([P[:, min(max(0, t - w), Tm - 2 * w - 1):min(max(0, t - w), Tm - 2 * w - 1) + 2 * w + 1].reshape(-1, P.shape[2]) for t in range(Tm)])
        mu, S = empirical_moments(Y)
        prior = NIW(mu, S, np.ones(Tm), np.ones(Tm))
        return dynamics.fit(batch.X, batch.U, prior=prior), cost
    ex = sample_controller(task, cond, alg.ctrl[m], smooth_noise(xrng, nextra, task.T, task.dU, 2.0, True))
    if mode == "niw":
        Y = dynamics.dynamics_points(ex.X, ex.U).transpose(1, 0, 2)
        mu, S = empirical_moments(Y)
        prior = NIW(mu, S, np.ones(len(mu)), np.ones(len(mu)))
    else:
        prior = dynamics.GMMPrior(rng=0)
        prior.update(ex.X, ex.U)
    return dynamics.fit(batch.X, batch.U, prior=prior), cost

alg._fit = _fit
for i in range(iters):
    m = alg.iterate().metrics
    if (i + 1) % 5 == 0:
        ev = alg.prev[0].ctrl
        print(f"{i:3d} n={(i+1)*5:4d} eval {m['eval_distance_travelled']:6.3f} smp {m['distance_travelled']:6.3f} cost {m['cost']:7.1f}", flush=True)
