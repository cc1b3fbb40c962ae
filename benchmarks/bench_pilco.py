"""One PILCO iteration (algo=pilco) per task and GP training-set size, next to one algo=lqr iteration.

An iteration of ``gpsexp.algos.pilco.PILCO`` is: 5 real rollouts, the GP hyperparameters by
marginal likelihood on ``gp_points`` transitions (``gp_maxiter`` L-BFGS-B steps), then L-BFGS-B on
the controller, of which every evaluation is one moment-matching pass over the horizon and its
backward pass. A whole iteration at the default ``policy_maxiter`` = 50 takes many minutes, so this
benchmark measures the parts: the sampling, the GP fit, and ``--evals`` evaluations of the
expected cost and its gradient (the median is kept), and estimates the iteration as sampling + fit
+ (policy_maxiter + 1) evaluations (scipy's L-BFGS-B evaluates the start and about one point per
iteration when no line search backtracks; the logged ``diag/lbfgs_evaluations`` of a run gives the
real count). Beside it, the median of ``--lqr-iters`` iterations of ``algo=lqr prior=gmm`` (5
samples) on the same task, and the ratio (issue 10: "PILCO costs orders of magnitude more
computation per iteration than ours"). CPU time of this process, single-threaded torch and BLAS.

    python benchmarks/bench_pilco.py [--tasks swimmer,peg2d,peg3d] [--gp-points 100,200] [--evals 2]
"""
from __future__ import annotations

import argparse
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import sys  # noqa: E402
import time  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import numpy as np  # noqa: E402
import torch  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402

from gpsexp import gp as gplib  # noqa: E402
from gpsexp.algos import make_algorithm  # noqa: E402
from gpsexp.algos.pilco import trajectory_cost  # noqa: E402
from gpsexp.config import compose  # noqa: E402
from gpsexp.tasks import make_task  # noqa: E402


def _cfg(overrides: list[str]) -> dict:
    return OmegaConf.to_container(compose(overrides), resolve=True)


def lqr_iteration_s(task_name: str, iters: int) -> float:
    """Median CPU seconds of an algo=lqr prior=gmm iteration (5 samples), the first one left out
    (it compiles or loads the numba kernels)."""
    cfg = _cfg([f"task={task_name}", "algo=lqr", "prior=gmm", "samples=5"])
    alg = make_algorithm(make_task(cfg["task"]), cfg, np.random.default_rng(0))
    alg.iterate()
    out = []
    for _ in range(iters):
        c0 = time.process_time()
        alg.iterate()
        out.append(time.process_time() - c0)
    return float(np.median(out))


def measure(task_name: str, gp_points: int, evals: int) -> dict:
    cfg = _cfg([f"task={task_name}", "algo=pilco", f"algo.gp_points={gp_points}"])
    task = make_task(cfg["task"])
    alg = make_algorithm(task, cfg, np.random.default_rng(0))
    acfg = alg.cfg
    c = alg.conds[0]
    c0 = time.process_time()
    c.collect(alg.N, acfg)  # the first iteration's steps of PILCO.iterate, one condition
    c1 = time.process_time()
    model, _ = c.fit_model(acfg)
    c2 = time.process_time()
    x0, tgt, W = gplib._t(c.cond.x0), gplib._t(c.target), gplib._t(c.W)
    cov = gplib._t(c.ctrl.cov)
    times = []
    for _ in range(evals):
        K = torch.tensor(c.ctrl.K, dtype=gplib.DTYPE, requires_grad=True)
        k = torch.tensor(c.ctrl.k, dtype=gplib.DTYPE, requires_grad=True)
        e0 = time.process_time()
        J = trajectory_cost(model, x0, K, k, cov, tgt, W, acfg.process_noise, acfg.checkpoint_steps)[0]
        J.backward()
        times.append(time.process_time() - e0)
    ev = float(np.median(times))
    n_eval = acfg.policy_maxiter + 1
    return {"task": task_name, "T": task.T, "dX": task.dX, "dU": task.dU, "n": model.X.shape[0],
            "sample_s": c1 - c0, "fit_s": c2 - c1, "eval_s": ev, "step_ms": ev / (task.T - 1) * 1e3,
            "n_eval": n_eval, "iter_s": (c1 - c0) + (c2 - c1) + n_eval * ev}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", default="swimmer,peg2d,peg3d")
    ap.add_argument("--gp-points", default="100,200", help="comma-separated algo.gp_points values")
    ap.add_argument("--evals", type=int, default=2, help="timed evaluations of the cost and its gradient")
    ap.add_argument("--lqr-iters", type=int, default=4, help="timed algo=lqr iterations (0: none)")
    args = ap.parse_args()
    if args.evals < 1:
        ap.error(f"--evals={args.evals} is not allowed: it must be >= 1")
    torch.set_num_threads(1)
    points = [int(p) for p in args.gp_points.split(",")]
    rows, lqr = [], {}
    for t in args.tasks.split(","):
        lqr[t] = lqr_iteration_s(t, args.lqr_iters) if args.lqr_iters > 0 else float("nan")
        for p in points:
            rows.append(measure(t, p, args.evals))
            r = rows[-1]
            print(f"  {t} gp_points={p}: one evaluation {r['eval_s']:.1f} s", flush=True)
    print("\nPILCO iteration, CPU time: sampling, GP fit, one evaluation of the expected cost + gradient "
          "(median), the estimate sample + fit + (policy_maxiter + 1) evaluations; lqr: algo=lqr prior=gmm")
    print("| task | T, dX, dU | gp_points | sample s | GP fit s | eval s | per step ms | evals | "
          "iteration (est.) | lqr iteration s | ratio |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        L = lqr[r["task"]]
        print(f"| {r['task']} | {r['T']}, {r['dX']}, {r['dU']} | {r['n']} | {r['sample_s']:.2f} | {r['fit_s']:.1f} | "
              f"{r['eval_s']:.1f} | {r['step_ms']:.0f} | {r['n_eval']} | {r['iter_s'] / 60:.1f} min | "
              f"{L:.3f} | {r['iter_s'] / L:,.0f}x |")


if __name__ == "__main__":
    main()
