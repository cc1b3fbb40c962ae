"""Diagnostic: fitted-dynamics quality and update quality at a GMM/5 plateau controller.

python scripts/swim_fit_quality.py ITERS SEED [prior.k=v ...]
Runs prior=gmm samples=5 for ITERS iterations, then at the controller that produced the last batch:
- ground-truth local dynamics = plain regression on 300 fresh rollouts;
- one-step prediction error (per state dim, relative to the truth model's error) on 100 held-out
  rollouts for: the algorithm's GMM/5 fit, none/5, none/20, none/300, GMM fits with variants;
- KL step (epsilon 80) from that controller with each model; true cost of each new controller
  from 60 rollouts (lower is better), vs the old controller's.
"""
import copy, sys
import numpy as np
from gpsexp import dynamics, trajopt
from gpsexp.sampling import sample_controller, smooth_noise
sys.path.insert(0, "scripts")
from swim_prior_diag import build

iters, seed = int(sys.argv[1]), int(sys.argv[2])
task, alg = build("swimmer", "gmm", 5, seed, sys.argv[3:])
for i in range(iters):
    m = alg.iterate().metrics
print(f"after {iters} its: eval dist {m['eval_distance_travelled']:.3f}")
cond = task.conditions[0]
prev = alg.prev[0]
ctrl0 = prev.ctrl
rng = np.random.default_rng(123)
def roll(ctrl, n):
    return sample_controller(task, cond, ctrl, smooth_noise(rng, n, task.T, task.dU, 2.0, True))
big = roll(ctrl0, 300)
held = roll(ctrl0, 100)
truth = dynamics.fit(big.X, big.U, regularization=1e-6)
cost_big = task.cost_expansion(big.X, big.U, cond)

def pred_err(dyn, B):
    inp = np.concatenate([B.X[:, :-1], B.U[:, :-1]], axis=2)
    pred = np.einsum("tba,nta->ntb", dyn.Fm, inp) + dyn.fv
    return ((B.X[:, 1:] - pred) ** 2).mean(axis=(0, 1))  # (dX,)

e_truth = pred_err(truth, held)
# the batch the algorithm fitted on = last 5 samples in the prior buffer
pts = alg.priors[0].points[-5:]
dX, dU = task.dX, task.dU
X5 = np.concatenate([pts[:, :, :dX], pts[:, -1:, dX + dU:]], axis=1)
U5 = np.concatenate([pts[:, :, dX:dX + dU], np.zeros((5, 1, dU))], axis=1)
models = {"alg_gmm5": prev.dyn, "none5": dynamics.fit(X5, U5), "none20": dynamics.fit(big.X[:20], big.U[:20]),
          "none300": truth}
for s in (0.1, 1.0, 5.0, 20.0):
    p = copy.deepcopy(alg.priors[0]); p.strength = s
    models[f"gmm5_s{s}"] = dynamics.fit(X5, U5, prior=p)
p = alg.priors[0]
g = copy.deepcopy(p); g.strength = 1e6
models["gmm_only"] = dynamics.fit(X5, U5, prior=g)
fresh = roll(ctrl0, 20)
for K, mspc in ((20, 40), (100, 10)):
    for src in ("buf", "fresh"):
        q = dynamics.GMMPrior(max_clusters=K, min_samples_per_cluster=mspc, rng=0)
        if src == "buf":
            q.set_points(alg.priors[0].points)
        else:
            q.update(fresh.X, fresh.U); q.update(X5, U5)
        models[f"gmm_K{K}_{src}"] = dynamics.fit(X5, U5, prior=q)
        q.strength = 1e6
        models[f"gmmonly_K{K}_{src}"] = dynamics.fit(X5, U5, prior=q)
from gpsexp.lingauss import LinearGaussianDynamics as LGD
G = prev.dyn
models["gmmF_truthcov"] = LGD(G.Fm, G.fv, truth.cov, truth.x0mu, truth.x0cov)
models["truthF_gmmcov"] = LGD(truth.Fm, truth.fv, G.cov, G.x0mu, G.x0cov)
models["truthF_gmmx0"] = LGD(truth.Fm, truth.fv, truth.cov, G.x0mu, G.x0cov)
print("trace cov: gmm", np.trace(G.cov, axis1=1, axis2=2).mean(), "truth", np.trace(truth.cov, axis1=1, axis2=2).mean(), "none20", np.trace(models["none20"].cov, axis1=1, axis2=2).mean())
print("x0cov diag gmm", np.diag(G.x0cov), "truth", np.diag(truth.x0cov))
names = ["x", "y", "yaw", "q1", "q2", "vx", "vy", "wz", "dq1", "dq2"]
print("one-step MSE / truth-model MSE on held-out rollouts, per dim:")
print(f"{'model':12s} " + " ".join(f"{n:>6s}" for n in names))
print(f"{'truthMSE':12s} " + " ".join(f"{v:6.1e}" for v in e_truth))
for k, d in models.items():
    print(f"{k:12s} " + " ".join(f"{v:6.2f}" for v in pred_err(d, held) / e_truth))
J0 = big.cost.sum(1).mean()
print(f"old controller true cost {J0:.2f} (dist {big.metric.mean():.3f})")
for k, d in models.items():
    c = cost_big if k in ("none300", "none20") else prev.cost
    try:
        res = trajopt.kl_step(ctrl0, d, c, 80.0, 1.0)
    except Exception as e:
        print(k, "kl_step failed", e); continue
    B = roll(res.ctrl, 60)
    Jp = trajopt.laplace_cost(res.ctrl, d, c)
    Jt = trajopt.laplace_cost(res.ctrl, truth, cost_big)
    print(f"{k:12s} new true cost {B.cost.sum(1).mean():8.2f} dist {B.metric.mean():6.3f}  "
          f"pred-by-model {Jp:8.2f} laplace-under-truth {Jt:8.2f} kl {res.kl:.1f}")

# --- where are the fits wrong? per row (next-state dim) and column block, relative Frobenius error vs truth
cols = names + ["u1", "u2"]
print("relative error |Fm - Fm_truth| / |Fm_truth| for rows vx, vy, wz, dq1, dq2 over columns:")
for k in ("alg_gmm5", "none20", "gmm_only"):
    d = models[k]
    for r in (5, 7, 8):
        num = np.sqrt(((d.Fm[:, r, :] - truth.Fm[:, r, :]) ** 2).sum(0))
        den = np.sqrt((truth.Fm[:, r, :] ** 2).sum(0))
        print(f"{k:10s} row {names[r]:4s} " + " ".join(f"{c}:{v:5.2f}" for c, v in zip(cols, num / den)))

# --- which part of the GMM fit's Fm is harmful? truth Fm with one block replaced by the GMM's (Laplace under truth)
blocks = {"pos(x,y)": [0, 1], "yaw": [2], "q": [3, 4], "v(vx,vy)": [5, 6], "wz": [7], "dq": [8, 9], "u": [10, 11]}
print("truth Fm, columns from GMM fit -> Laplace cost under truth of the new controller (truth alone 'none300' above)")
for nm, cidx in blocks.items():
    Fm = truth.Fm.copy(); Fm[:, :, cidx] = G.Fm[:, :, cidx]
    inp_mu = np.concatenate([big.X[:, :-1], big.U[:, :-1]], 2).mean(0)
    fv = big.X[:, 1:].mean(0) - np.einsum("tba,ta->tb", Fm, inp_mu)
    d = LGD(Fm, fv, truth.cov, truth.x0mu, truth.x0cov)
    res = trajopt.kl_step(ctrl0, d, cost_big, 80.0, 1.0)
    print(f"  cols {nm:10s}: {trajopt.laplace_cost(res.ctrl, truth, cost_big):8.2f}")
for nm, ridx in {"rows pos": [0, 1, 2], "rows q": [3, 4], "rows v": [5, 6, 7], "rows dq": [8, 9]}.items():
    Fm = truth.Fm.copy(); Fm[:, ridx, :] = G.Fm[:, ridx, :]
    inp_mu = np.concatenate([big.X[:, :-1], big.U[:, :-1]], 2).mean(0)
    fv = big.X[:, 1:].mean(0) - np.einsum("tba,ta->tb", Fm, inp_mu)
    d = LGD(Fm, fv, truth.cov, truth.x0mu, truth.x0cov)
    res = trajopt.kl_step(ctrl0, d, cost_big, 80.0, 1.0)
    print(f"  {nm:15s}: {trajopt.laplace_cost(res.ctrl, truth, cost_big):8.2f}")

half = dynamics.fit(big.X[150:], big.U[150:])
half2 = dynamics.fit(big.X[:150], big.U[:150])
print("vx/dq1 rows: norm over t of Fm column, truth | GMM | none20 ; corr(GMM,truth) corr(half1,half2)")
for r in (5, 8):
    for c in range(12):
        a, g, n = truth.Fm[:, r, c], G.Fm[:, r, c], models["none20"].Fm[:, r, c]
        print(f"  row {names[r]:4s} col {cols[c]:4s} {np.linalg.norm(a):8.3f} {np.linalg.norm(g):8.3f} {np.linalg.norm(n):8.3f}  "
              f"corr {np.corrcoef(a, g)[0,1]:5.2f} split-half {np.corrcoef(half.Fm[:, r, c], half2.Fm[:, r, c])[0,1]:5.2f} none20 {np.corrcoef(a, n)[0,1]:5.2f}")
