"""Speed of the policy step (gpsexp.policy): LBFGS training, numpy rollout action, linearization.

    python benchmarks/bench_policy.py [--threads 1] [--iterations 100] [--dtypes float32,float64]

Problem sizes as in the paper's experiments: 4 conditions x 5 samples x T steps of training
points (M = 20 T), observation dims dO 6..50, action dims dU 2..19, one softplus hidden layer.
Targets: a random time-varying linear-Gaussian controller (mu = K_t x + k_t, P = C_t^-1) on
random states, weights lambda_t = 1.  Prints per case the LBFGS wall and CPU time (on a shared machine
the CPU time of this process is the better estimate of an unloaded run), iterations, objective
evaluations and loss before/after; the single-state NumpyPolicy.act time next to
LinearGaussianController.act (same machine load); and linearize_policy's time.  Each case is trained once per ``train_policy`` train_dtype in
``--dtypes`` (from the same initial weights), so the float32 default and float64 stand side by
side with their final objective (always evaluated in float64).
"""
from __future__ import annotations

import argparse
import os
import sys
import time
import timeit

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from gpsexp.lingauss import LinearGaussianController  # noqa: E402
from gpsexp.policy import GaussianMLP, linearize_policy, train_policy  # noqa: E402

CASES = [  # name, dO (= dX here), dU, hidden, T
    ("reach-like", 6, 2, 40, 800),
    ("peg2d", 10, 3, 40, 800),
    ("peg3d", 26, 7, 40, 800),
    ("swimmer", 10, 2, 40, 800),
    ("octopus", 50, 19, 100, 800),
]


def problem(dO, dU, T, rng, n=20):
    K = rng.normal(size=(T, dU, dO)) * 0.3
    k = rng.normal(size=(T, dU))
    A = rng.normal(size=(T, dU, dU)) * 0.3
    C = A @ np.swapaxes(A, 1, 2) + 0.1 * np.eye(dU)
    X = rng.normal(size=(n, T, dO))
    mu = np.einsum("tux,ntx->ntu", K, X) + k
    P = np.linalg.inv(C)
    M = n * T
    return X.reshape(M, dO), mu.reshape(M, dU), np.broadcast_to(P, (n, T, dU, dU)).reshape(M, dU, dU), np.ones(M), X


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--iterations", type=int, default=100)
    ap.add_argument("--dtypes", default="float32,float64", help="train_dtype values, comma-separated")
    args = ap.parse_args()
    dtypes = [d for d in args.dtypes.split(",") if d]
    torch.set_num_threads(args.threads)
    rng = np.random.default_rng(0)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} thread(s), LBFGS iterations {args.iterations}")
    t, c = time.perf_counter(), time.process_time()  # one-time costs: torch._dynamo import, numba cache
    tiny = GaussianMLP(2, 1, (3,))
    train_policy(tiny, np.zeros((4, 2)), np.zeros((4, 1)), np.ones((4, 1, 1)), np.ones(4), iterations=1)
    print(f"first train_policy call in a process (one-time imports): {time.perf_counter() - t:.2f} s wall, "
          f"{time.process_time() - c:.2f} s CPU")
    a = np.random.default_rng(1).normal(size=(1000, 1000))
    c = time.process_time()
    a @ a
    print(f"calibration: 1000x1000 float64 matmul {time.process_time() - c:.3f} s CPU "
          f"({2e9 / max(time.process_time() - c, 1e-9) / 1e9:.0f} GFlop/s)")
    print(f"{'case':12s} {'dtype':7s} {'M':>6s} {'dO':>3s} {'dU':>3s} {'H':>4s} {'train_s':>8s} {'cpu_s':>6s} {'iters':>5s} {'evals':>5s}"
          f" {'loss0':>10s} {'loss1':>12s} {'act_us':>7s} {'lg_act_us':>9s} {'linearize_s':>11s}")
    for name, dO, dU, H, T in CASES:
        obs, mu, P, w, X = problem(dO, dU, T, rng)
        for dtype in dtypes:
            pol = GaussianMLP(dO, dU, hidden=(H,), seed=0)
            info = train_policy(pol, obs, mu, P, w, iterations=args.iterations, train_dtype=dtype)
            row(name, dtype, pol, info, obs, X, dO, dU, H, rng)


def row(name, dtype, pol, info, obs, X, dO, dU, H, rng):
    """One printed line: training figures, the numpy action time and the linearization time."""
    npol = pol.numpy_policy()
    o, xi = obs[0].copy(), rng.normal(size=dU)
    n = 20000
    act_us = min(timeit.repeat(lambda: npol.act(o, xi), number=n, repeat=3)) / n * 1e6
    lg = LinearGaussianController(np.zeros((1, dU, dO)), np.zeros((1, dU)), np.eye(dU)[None])
    lg_us = min(timeit.repeat(lambda: lg.act(0, o, xi), number=n, repeat=3)) / n * 1e6
    pol_mu = npol.mean(X)
    t = timeit.default_timer()
    linearize_policy(X, pol_mu, npol.cov)
    lin_s = timeit.default_timer() - t
    print(f"{name:12s} {dtype:7s} {obs.shape[0]:6d} {dO:3d} {dU:3d} {H:4d} {info['time_s']:8.2f} {info['cpu_s']:6.2f}"
          f" {info['iterations']:5d} {info['evaluations']:5d} {info['loss_before']:10.4g} {info['loss_after']:12.7g}"
          f" {act_us:7.1f} {lg_us:9.1f} {lin_s:11.3f}")


if __name__ == "__main__":
    main()
