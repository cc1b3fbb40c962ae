"""Diagnostic: at a GMM/5 plateau controller, update quality of GMM-prior fits with prior variants.

python scripts/swim_prior_variants.py ITERS SEED [prior.k=v ...]
Truth = plain regression on 300 fresh rollouts of the controller that produced the last batch.
For each variant: the GMM prior refit on the algorithm's buffer, the 5-sample posterior fit, the
KL step (epsilon 80) and its Laplace cost under the truth model/cost (lower = better update), and
the relative error of the velocity rows of Fm vs the truth.
"""
import sys
import numpy as np
from gpsexp import dynamics, trajopt
from gpsexp.sampling import sample_controller, smooth_noise
sys.path.insert(0, "scripts")
from swim_prior_diag import build

iters, seed = int(sys.argv[1]), int(sys.argv[2])
task, alg = build("swimmer", "gmm", 5, seed, sys.argv[3:])
for i in range(iters):
    m = alg.iterate().metrics
cond, prev = task.conditions[0], alg.prev[0]
rng = np.random.default_rng(123)
big = sample_controller(task, cond, prev.ctrl, smooth_noise(rng, 300, task.T, task.dU, 2.0, True))
truth = dynamics.fit(big.X, big.U)
cost_big = task.cost_expansion(big.X, big.U, cond)
dX, dU = task.dX, task.dU
buf = alg.priors[0].points
pts = buf[-5:]
X5 = np.concatenate([pts[:, :, :dX], pts[:, -1:, dX + dU:]], axis=1)
U5 = np.concatenate([pts[:, :, dX:dX + dU], np.zeros((5, 1, dU))], axis=1)
J0 = trajopt.laplace_cost(prev.ctrl, truth, cost_big)
r_truth = trajopt.kl_step(prev.ctrl, truth, cost_big, 80.0, 1.0)
print(f"eval dist {m['eval_distance_travelled']:.3f}; Laplace under truth: old ctrl {J0:.2f}, truth update {trajopt.laplace_cost(r_truth.ctrl, truth, cost_big):.2f}")


def score(dyn):
    res = trajopt.kl_step(prev.ctrl, dyn, prev.cost, 80.0, 1.0)
    Jt = trajopt.laplace_cost(res.ctrl, truth, cost_big)
    rel = np.linalg.norm(dyn.Fm[:, 5:, :] - truth.Fm[:, 5:, :]) / np.linalg.norm(truth.Fm[:, 5:, :])
    return Jt, rel


print(f"{'variant':34s} {'post fit: J_truth':>17s} {'relFmErr':>8s} | {'prior only: J_truth':>19s} {'relFmErr':>8s}")
print(f"{'none5':34s} {score(dynamics.fit(X5, U5))[0]:17.2f}")
print(f"{'none20':34s} {score(dynamics.fit(big.X[:20], big.U[:20]))[0]:17.2f}")
variants = {"default (nu=D=22)": {}, "nu=0": {"shrinkage": 0.0}, "nu=2": {"shrinkage": 2.0},
            "nu=5": {"shrinkage": 5.0}, "nu=100": {"shrinkage": 100.0},
            "K=50 mspc=20": {"max_clusters": 50, "min_samples_per_cluster": 20},
            "K=50 nu=2": {"max_clusters": 50, "min_samples_per_cluster": 20, "shrinkage": 2.0},
            "K=2": {"max_clusters": 2}}
for nm, kw in variants.items():
    q = dynamics.GMMPrior(rng=0, **kw)
    q.set_points(buf)
    a = score(dynamics.fit(X5, U5, prior=q))
    q.strength = 1e6
    b = score(dynamics.fit(X5, U5, prior=q))
    print(f"{nm:34s} {a[0]:17.2f} {a[1]:8.2f} | {b[0]:19.2f} {b[1]:8.2f}", flush=True)

# --- the true local Jacobian (central finite differences of the 20 Hz map), averaged over 30 samples per step
import mujoco
from gpsexp.lingauss import LinearGaussianDynamics as LGD
mdl, d = task.model, task.data
nq = task.nq if hasattr(task, "nq") else 5
def f(x, u):
    d.qpos[:] = x[:nq]; d.qvel[:] = x[nq:]; d.ctrl[:] = u
    mujoco.mj_step(mdl, d, nstep=task.frame_skip)
    return np.concatenate([d.qpos, d.qvel])
task.reset(cond)
ns, h = 30, 1e-5
J = np.zeros((task.T - 1, dX, dX + dU))
for n in range(ns):
    for t in range(task.T - 1):
        z = np.concatenate([big.X[n, t], big.U[n, t]])
        for j in range(dX + dU):
            zp, zm = z.copy(), z.copy(); zp[j] += h; zm[j] -= h
            J[t, :, j] += (f(zp[:dX], zp[dX:]) - f(zm[:dX], zm[dX:])) / (2 * h)
J /= ns
inp_mu = np.concatenate([big.X[:, :-1], big.U[:, :-1]], 2).mean(0)
fv = big.X[:, 1:].mean(0) - np.einsum("tba,ta->tb", J, inp_mu)
fd = LGD(J, fv, truth.cov, truth.x0mu, truth.x0cov)
r = trajopt.kl_step(prev.ctrl, fd, cost_big, 80.0, 1.0)
print(f"FD-Jacobian model: update Laplace under truth {trajopt.laplace_cost(r.ctrl, truth, cost_big):.2f}; "
      f"relFmErr(vel rows) of truth-regression vs FD {np.linalg.norm(truth.Fm[:, 5:] - J[:, 5:]) / np.linalg.norm(J[:, 5:]):.2f}")
q = dynamics.GMMPrior(rng=0); q.set_points(buf)
g = dynamics.fit(X5, U5, prior=q)
print(f"relFmErr(vel rows) GMM5 vs FD {np.linalg.norm(g.Fm[:, 5:] - J[:, 5:]) / np.linalg.norm(J[:, 5:]):.2f}")
names = ["x", "y", "yaw", "q1", "q2", "vx", "vy", "wz", "dq1", "dq2", "u1", "u2"]
for r_ in (5, 8):
    print(f"row {names[r_]} column norms: FD " + " ".join(f"{np.linalg.norm(J[:, r_, c]):6.2f}" for c in range(12)))
    print(f"row {names[r_]} column norms: TR " + " ".join(f"{np.linalg.norm(truth.Fm[:, r_, c]):6.2f}" for c in range(12)))
    print(f"row {names[r_]} column norms: GMM" + " ".join(f"{np.linalg.norm(g.Fm[:, r_, c]):6.2f}" for c in range(12)))
np.savez("/tmp/sgd/jac.npz", J=J, truth=truth.Fm, gmm=g.Fm)
