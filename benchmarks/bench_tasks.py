"""Per-task speed and fit accuracy of ``algo=lqr`` with the GMM prior (5 samples), real rollouts.

For each task (peg2d, peg3d, octopus, swimmer): the task's initial controller and ``--iters``
LQR iterations on its first condition (the steps of ``LQR.iterate``: ``LocalTrajectory.sample``
+ ``evaluate``, the cost expansion, ``prior.update``, ``dynamics.fit``, ``adapt`` + ``update``,
called one by one so each is timed).  All times are CPU times of this process
(``time.process_time``, BLAS single-threaded), not wall time: the benchmark is meant to run on a
loaded machine.  Columns, medians over the iterations in ms: sampling (5 rollouts + the
evaluation rollout), cost expansion, prior update (GMM EM), fit (prior evaluation + per-step
fit), optimization (step adaptation + KL step), the whole iteration, its computation (the
iteration without the sampling: cost expansion + prior update + fit + optimization; what the
issue's "peg3d LQR iteration under 0.25 s" target is read as), the EM iterations (median),
and the one-step prediction error of each iteration's fitted dynamics on ``--heldout`` held-out
rollouts of the controller that produced the batch (relative: MSE / mean squared deviation of
x_{t+1} - x_t from its per-step mean; mean over the iterations).

Baseline "ref": a port of the public reference implementation's algorithm (cbfinn/gps
``DynamicsPriorGMM`` + ``GMM`` + ``DynamicsLRPrior``, written from the description in
/work/shared/research/gps_reference.md sections 4.1-4.3; random hard-assignment init, warm start
only at equal K, up to 100 EM iterations, relative tolerance 1e-5, per-cluster Cholesky E-step
and per-cluster M-step, per-time-step fit loop).  It is run on the first ``--ref-iters`` batches
(default: all) of the same run (the same real rollouts) and timed update + fit, as in
gps_reference.md 8; the speed-up is the ratio of the summed CPU times over those batches, and
"full buffer" the ratio on the batches after the buffer is full (iteration >= 4 with 5 samples
and max_trajectories 20).

Before/after: ``--rev REV`` runs the same benchmark with the ``gpsexp`` package of git revision
REV (extracted with ``git archive`` to a temporary directory, run in a subprocess).

    OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 python benchmarks/bench_tasks.py [--tasks peg2d,...]
        [--iters 6] [--rev 234de30] [--no-ref] [--prior-override shrinkage=0]
"""
from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # benchmarks/revs.py
TASKS = ("peg2d", "peg3d", "octopus", "swimmer")


# ------------------------------------------------------------------ reference port (baseline)
def _ref_classes():
    import numpy as np
    import scipy.linalg

    class RefGMM:
        """EM as described in gps_reference.md 4.3 (GMM(init_sequential=False, eigreg=False,
        warmstart=True))."""

        def __init__(self, rng):
            self.rng = rng
            self.sigma = None
            self.N = 0
            self.n_iterations = 0

        def estep(self, data):
            N, D = data.shape
            K = self.sigma.shape[0]
            logobs = -0.5 * np.ones((N, K)) * D * np.log(2 * np.pi)
            for i in range(K):
                mu, sigma = self.mu[i], self.sigma[i]
                L = scipy.linalg.cholesky(sigma, lower=True)
                logobs[:, i] -= np.sum(np.log(np.diag(L)))
                diff = (data - mu).T
                soln = scipy.linalg.solve_triangular(L, diff, lower=True)
                logobs[:, i] -= 0.5 * np.sum(soln ** 2, axis=0)
            return logobs + self.logmass.T

        def update(self, data, K, max_iterations=100):
            N, D = data.shape
            if not (self.sigma is not None and K == self.sigma.shape[0]):
                cidx = self.rng.integers(0, K, size=(1, N))
                self.sigma = np.zeros((K, D, D))
                self.mu = np.zeros((K, D))
                self.logmass = np.log(1.0 / K) * np.ones((K, 1))
                self.mass = (1.0 / K) * np.ones((K, 1))
                self.N = N
                for i in range(K):
                    idx = np.where(cidx == i)[1]
                    mu = np.mean(data[idx, :], axis=0)
                    diff = (data[idx, :] - mu).T
                    self.sigma[i] = (1.0 / K) * diff.dot(diff.T) + np.eye(D) * 2e-6
                    self.mu[i] = mu
            prevll = -float("inf")
            self.n_iterations = 0
            for _ in range(max_iterations):
                logobs = self.estep(data)
                ll = np.sum(scipy.special.logsumexp(logobs, axis=1))
                self.n_iterations += 1
                if ll < prevll or np.abs(ll - prevll) < 1e-5 * prevll:
                    break
                prevll = ll
                logw = logobs - scipy.special.logsumexp(logobs, axis=1, keepdims=True)
                logwn = logw - scipy.special.logsumexp(logw, axis=0, keepdims=True)
                wn = np.exp(logwn)
                self.logmass = scipy.special.logsumexp(logw, axis=0, keepdims=True).T
                self.logmass -= scipy.special.logsumexp(self.logmass, axis=0, keepdims=True)
                self.mass = np.exp(self.logmass)
                wn[:, (self.mass < (1.0 / K) * 1e-4)[:, 0]] = 1.0 / N  # reboot (as described)
                self.mu = np.sum(data[:, None, :] * wn[:, :, None], axis=0)
                wdata = data[:, None, :] * wn[:, :, None]
                for i in range(K):
                    XX = wdata[:, i, :].T.dot(data)
                    self.sigma[i] = XX - np.outer(self.mu[i], self.mu[i])
                    self.sigma[i] = 0.5 * (self.sigma[i] + self.sigma[i].T) + 1e-6 * np.eye(D)

        def inference(self, pts):
            logwts = self.estep(pts)
            logwts = logwts - scipy.special.logsumexp(logwts, axis=1, keepdims=True)
            logwts = scipy.special.logsumexp(logwts, axis=0) - np.log(pts.shape[0])
            wts = np.exp(logwts)
            mu0 = np.sum(self.mu * wts[:, None], axis=0)
            diff = self.mu - mu0
            Phi = np.sum(self.sigma * wts[:, None, None], axis=0) + (diff.T * wts) @ diff
            m = 1.0
            n0 = (self.N - 2 - pts.shape[1]) / self.N
            return mu0, Phi, m, n0

    class RefPrior:
        """DynamicsPriorGMM (gps_reference 4.2, mjc defaults: max_clusters 20,
        min_samples_per_cluster 40, max_trajectories 20, strength 1)."""

        def __init__(self, rng):
            self.X = self.U = None
            self.gmm = RefGMM(rng)

        def update(self, X, U):
            self.X = X if self.X is None else np.concatenate([self.X, X])
            self.U = U if self.U is None else np.concatenate([self.U, U])
            start = max(0, self.X.shape[0] - 20 + 1)
            self.X, self.U = self.X[start:], self.U[start:]
            N, T = self.X.shape[:2]
            data = np.concatenate([self.X[:, :-1], self.U[:, :-1], self.X[:, 1:]], axis=2)
            data = data.reshape(N * (T - 1), -1)
            K = int(max(2, min(20, np.floor(float(N * (T - 1)) / 40))))
            self.gmm.update(data, K, 100)

        def eval(self, pts):
            mu0, Phi, m, n0 = self.gmm.inference(pts)
            return mu0, Phi * m, m, n0

    def ref_fit(X, U, prior, sig_reg=1e-6):
        """DynamicsLRPrior.fit (gps_reference 4.1), per-step loop."""
        N, T, dX = X.shape
        dU = U.shape[2]
        a = dX + dU
        Fm = np.zeros((T, dX, a))
        fv = np.zeros((T, dX))
        cov = np.zeros((T, dX, dX))
        reg = np.zeros((a + dX, a + dX))
        reg[:a, :a] = sig_reg * np.eye(a)
        for t in range(T - 1):
            Ys = np.c_[X[:, t], U[:, t], X[:, t + 1]]
            mu0, Phi, mm, n0 = prior.eval(Ys)
            mun = Ys.mean(axis=0)
            diff = Ys - mun
            emp = diff.T @ diff / N
            emp = 0.5 * (emp + emp.T)
            d0 = mun - mu0
            sigma = (N * emp + Phi + (N * mm) / (N + mm) * np.outer(d0, d0)) / (N + n0)
            sigma = 0.5 * (sigma + sigma.T) + reg
            F = np.linalg.solve(sigma[:a, :a], sigma[:a, a:]).T
            Fm[t], fv[t] = F, mun[a:] - F @ mun[:a]
            c = sigma[a:, a:] - F @ sigma[:a, :a] @ F.T
            cov[t] = 0.5 * (c + c.T)
        return Fm, fv

    return RefPrior, ref_fit


# ------------------------------------------------------------------ measurement
def rel_error(Fm, fv, X, U) -> float:
    """One-step prediction MSE of x_{t+1} = Fm_t [x_t; u_t] + fv_t over held-out X (n, T, dX),
    relative to the mean squared deviation of x_{t+1} - x_t from its per-step mean."""
    import numpy as np

    Z = np.concatenate([X[:, :-1], U[:, :-1]], axis=-1)
    T1 = Z.shape[1]
    pred = np.einsum("tij,ntj->nti", Fm[:T1], Z) + fv[:T1]
    dx = X[:, 1:] - X[:, :-1]
    base = ((dx - dx.mean(0)) ** 2).mean()
    return float(((pred - X[:, 1:]) ** 2).mean() / base)


def _cpu() -> float:
    """CPU seconds of this process (all threads; BLAS is single-threaded here)."""
    return time.process_time()


def run_task(name: str, iters: int, heldout: int, ref_iters: int, prior_over: dict, seed=0,
             keep_data: bool = False) -> dict:
    import numpy as np
    from omegaconf import OmegaConf

    from gpsexp import dynamics as dynmod
    from gpsexp.algos.lqr import LQR
    from gpsexp.sampling import sample_controller, smooth_noise
    from gpsexp.tasks import make_task

    from gpsexp.config import compose

    # the composed config (a prior key may interpolate the task's defaults, e.g. peg3d's
    # prior_defaults.gmm.stride)
    both = OmegaConf.to_container(compose([f"task={name}", "algo=lqr", "prior=gmm"]), resolve=True)
    task = make_task(both["task"])
    pcfg = {**both["prior"], **prior_over}
    algo = LQR(task, both["algo"], pcfg, 5, np.random.default_rng(seed))
    lt = algo.trajs[0]  # one condition (every task here has one training condition first)
    prior = lt.prior
    hrng = np.random.default_rng(1000 + seed)
    rows, batches = [], []
    for it in range(iters):
        # the steps of LQR.iterate / LocalTrajectory.fit, each timed in CPU seconds
        c0 = _cpu()
        batch = lt.sample(algo.N)
        ev = lt.evaluate()
        c1 = _cpu()
        kin = getattr(batch, "kin", None)  # the sampler's kinematics pass (as LocalTrajectory.fit)
        cost = (task.cost_expansion(batch.X, batch.U, lt.cond, kin=kin) if kin is not None
                else task.cost_expansion(batch.X, batch.U, lt.cond))
        c2 = _cpu()
        prior.update(batch.X, batch.U)
        c3 = _cpu()
        dyn = prior.fit_dynamics(batch.X, batch.U, lt.cfg.regularization)
        c4 = _cpu()
        lt.adapt(dyn, cost)
        lt.update(dyn, cost)
        c5 = _cpu()
        batches.append((batch.X.copy(), batch.U.copy()))
        ctrl = lt.prev.ctrl  # the controller that produced this batch
        H = sample_controller(task, lt.cond, ctrl, smooth_noise(hrng, heldout, task.T, task.dU))
        g = prior.gmm
        metric = float(np.mean(task.metric(ev.X, lt.cond)))
        rows.append(dict(
            sample=c1 - c0, cost=c2 - c1, update=c3 - c2, fit=c4 - c3, opt=c5 - c4, iteration=c5 - c0, compute=c5 - c1,
            em=g.n_iterations, K=g.K, err=rel_error(dyn.Fm, dyn.fv, H.X, H.U), metric=metric,
            heldout=(H.X, H.U)))
    out = {"task": name, "T": task.T, "dX": task.dX, "dU": task.dU, "rows": rows}
    if ref_iters:
        RefPrior, ref_fit = _ref_classes()
        rp = RefPrior(np.random.default_rng(seed))
        ref = []
        for i, (X, U) in enumerate(batches[:ref_iters]):
            c0 = _cpu()
            rp.update(X, U)
            c1 = _cpu()
            Fm, fv = ref_fit(X, U, rp)
            c2 = _cpu()
            Hx, Hu = rows[i]["heldout"]
            ref.append(dict(update=c1 - c0, fit=c2 - c1, em=rp.gmm.n_iterations, K=rp.gmm.sigma.shape[0],
                            err=rel_error(Fm, fv, Hx, Hu)))
        out["ref"] = ref
    if keep_data:
        out["batches"] = batches
    else:
        for r in rows:
            del r["heldout"]
    return out


def _med(v):
    import numpy as np

    return float(np.median(v))


def report(results: list[dict], label: str) -> None:
    import numpy as np

    print(f"\n## {label}  (CPU ms: time.process_time, single-threaded BLAS)")
    print("| task | T, dX, dU | sample | cost exp. | prior update | fit | opt | iteration | compute | EM its "
          "| update+fit | ref update+fit (EM its) | speed-up vs ref (full buffer) | rel. 1-step err | ref err |")
    print("|" + "---|" * 15)
    for res in results:
        R = res["rows"]
        ms = lambda k: 1e3 * _med([r[k] for r in R])  # noqa: E731
        uf = [r["update"] + r["fit"] for r in R]
        line = (f"| {res['task']} | {res['T']}, {res['dX']}, {res['dU']} | {ms('sample'):.0f} | "
                f"{ms('cost'):.0f} | {ms('update'):.0f} | {ms('fit'):.0f} | {ms('opt'):.0f} | "
                f"{ms('iteration'):.0f} | {ms('compute'):.0f} | {_med([r['em'] for r in R]):.0f} | ")
        if "ref" in res:
            n = len(res["ref"])
            ours = sum(uf[:n])
            ref_uf = [r["update"] + r["fit"] for r in res["ref"]]
            theirs = sum(ref_uf)
            full = slice(3, n)
            full_s = (f" ({sum(ref_uf[full]) / sum(uf[full]):.1f}x)" if n > 3 else "")
            line += (f"{1e3 * ours:.0f} (sum of {n}) | {1e3 * theirs:.0f} "
                     f"({','.join(str(r['em']) for r in res['ref'])}) | {theirs / ours:.1f}x{full_s} | ")
            line += (f"{np.mean([r['err'] for r in R[:n]]):.4f} | "
                     f"{np.mean([r['err'] for r in res['ref']]):.4f} |")
        else:
            line += f"{1e3 * _med(uf):.0f} | - | - | {np.mean([r['err'] for r in R]):.4f} | - |"
        print(line)
    print("CPU ms: medians over the iterations (update+fit and ref: sums over the first n batches); "
          "err: mean over those iterations")
    for res in results:
        R = res["rows"]
        print(f"  {res['task']}: per iteration update ms {[round(1e3 * r['update']) for r in R]}, "
              f"fit ms {[round(1e3 * r['fit']) for r in R]}, iteration ms {[round(1e3 * r['iteration']) for r in R]}, "
              f"EM its {[r['em'] for r in R]}, K {[r['K'] for r in R]}, "
              f"err {[round(r['err'], 4) for r in R]}, metric {[round(r['metric'], 3) for r in R]}")
        if "ref" in res:
            print(f"  {res['task']} ref: update ms {[round(1e3 * r['update']) for r in res['ref']]}, "
                  f"fit ms {[round(1e3 * r['fit']) for r in res['ref']]}, K {[r['K'] for r in res['ref']]}, "
                  f"err {[round(r['err'], 4) for r in res['ref']]}")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", default=",".join(TASKS))
    ap.add_argument("--iters", type=int, default=6)
    ap.add_argument("--heldout", type=int, default=10)
    ap.add_argument("--ref-iters", type=int, default=-1,
                    help="batches timed with the reference port (-1: all)")
    ap.add_argument("--no-ref", action="store_true")
    ap.add_argument("--rev", default=None, help="git revision whose gpsexp package to benchmark")
    ap.add_argument("--prior-override", action="append", default=[], help="key=value (yaml value)")
    ap.add_argument("--json", default=None, help="also write the raw results to this file")
    ap.add_argument("--save-batches", default=None,
                    help="directory: save each task's training batches and held-out rollouts (npz)")
    ap.add_argument("--_child", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.rev and not a._child:
        import revs

        with tempfile.TemporaryDirectory(prefix="bench-rev-") as tmp:
            args = [x for x in (argv if argv is not None else sys.argv[1:])]
            subprocess.run([sys.executable, os.path.abspath(__file__), *args, "--_child"],
                           env=revs.child_env(revs.package_at(a.rev, tmp)), cwd=tmp, check=True)
        return
    if a._child:
        sys.path.insert(0, os.environ["PYTHONPATH"])
    else:
        sys.path.insert(0, ROOT)
    import yaml

    import gpsexp

    over = {}
    for kv in a.prior_override:
        k, _, v = kv.partition("=")
        over[k] = yaml.safe_load(v)
    print(f"gpsexp from {os.path.dirname(gpsexp.__file__)} (rev {a.rev or 'worktree'}); "
          f"load average {os.getloadavg()[0]:.1f}; prior overrides {over}", flush=True)
    results = []
    for name in a.tasks.split(","):
        t0 = time.perf_counter()
        n_ref = 0 if a.no_ref else (a.iters if a.ref_iters < 0 else a.ref_iters)
        res = run_task(name, a.iters, a.heldout, n_ref, over, keep_data=bool(a.save_batches))
        if a.save_batches:
            import numpy as np

            os.makedirs(a.save_batches, exist_ok=True)
            arrs = {}
            for i, ((X, U), r) in enumerate(zip(res.pop("batches"), res["rows"])):
                arrs[f"X{i}"], arrs[f"U{i}"] = X, U
                arrs[f"HX{i}"], arrs[f"HU{i}"] = r.pop("heldout")
            np.savez(os.path.join(a.save_batches, f"{name}.npz"), **arrs)
        results.append(res)
        print(f"  {name} done in {time.perf_counter() - t0:.0f} s wall", flush=True)
    report(results, f"rev {a.rev or 'worktree'}, GMM prior {over or ''}, 5 samples, {a.iters} iterations")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(results, f)


if __name__ == "__main__":
    main()
