"""Speed (and accuracy) of the dynamics fit with the GMM prior (paper Sec. 3.2).

Shapes as in gps_reference.md section 8: T = 100, dX = 26, dU = 7, N = 5 or 20 rollouts per
iteration.  Data: rollouts of a chain of 13 coupled nonlinear pendula (q'' = -a sin q +
kappa * Laplacian(q) - c q' + B u, dt = 0.05, process noise) under sinusoidal open-loop
actions whose phase drifts from iteration to iteration, plus exploration noise.

"cold": a fresh prior and its first batch; "warm": a second iteration's batch on top.
Columns: ms for ``prior.update`` (GMM EM), ``dynamics.fit`` (prior eval + per-step fit), total;
K and EM iterations; one-step prediction MSE of the fit on 200 held-out rollouts of the same
iteration, and the same for a reference-style setting (tol 0 -> 100 EM iterations) for
comparison.

Run single-threaded:  OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 python benchmarks/bench_dynamics.py
"""
from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import sys  # noqa: E402
import time  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import numpy as np  # noqa: E402

from gpsexp import dynamics  # noqa: E402


def make_system(dX: int, dU: int, seed: int = 0) -> dict:
    """Parameters of a chain of dX/2 coupled pendula, dU actuated links."""
    n = dX // 2
    rng = np.random.default_rng(seed)
    B = np.zeros((n, dU))
    for j in range(dU):
        B[(j * n) // dU, j] = 1.0
    return dict(n=n, B=B, a=rng.uniform(2.0, 4.0, n), kappa=3.0, c=0.3, dt=0.05, dU=dU)


def rollouts(sys: dict, N: int, T: int, phase: float, rng, u_noise=0.5, x_noise=1e-3):
    """N rollouts (X (N, T, dX), U (N, T, dU)); ``phase`` shifts the open-loop actions."""
    n, B, dt, dU = sys["n"], sys["B"], sys["dt"], sys["dU"]
    q = rng.normal(0.0, 0.05, (N, n)) + 0.3
    qd = rng.normal(0.0, 0.05, (N, n))
    X = np.empty((N, T, 2 * n))
    U = np.empty((N, T, dU))
    w = 1.0 + 0.3 * np.arange(dU)
    for t in range(T):
        X[:, t] = np.concatenate([q, qd], axis=1)
        u = 3.0 * np.sin(w * t * dt + phase) - 0.5 * qd @ B + rng.normal(0.0, u_noise, (N, dU))
        U[:, t] = u
        lap = -2.0 * q
        lap[:, 1:] += q[:, :-1]
        lap[:, :-1] += q[:, 1:]
        qdd = -sys["a"] * np.sin(q) + sys["kappa"] * lap - sys["c"] * qd + u @ B.T
        qd = qd + dt * qdd + rng.normal(0.0, x_noise, (N, n))
        q = q + dt * qd + rng.normal(0.0, x_noise, (N, n))
    return X, U


def prediction_mse(dyn, X, U) -> float:
    """Mean over transitions of ||Fm_t [x_t; u_t] + fv_t - x_{t+1}||^2."""
    Z = np.concatenate([X[:, :-1], U[:, :-1]], axis=2)
    pred = np.einsum("tij,ntj->nti", dyn.Fm, Z) + dyn.fv
    return float(np.mean(np.sum((pred - X[:, 1:]) ** 2, axis=-1)))


def _run(N, T, dX, dU, n_iter, seed=0, **prior_kw):
    """n_iter iterations of update+fit; per iteration: wall and CPU ms, K, EM its, MSE."""
    sys_ = make_system(dX, dU, seed)
    rng = np.random.default_rng(seed + 1)
    prior = dynamics.GMMPrior(rng=np.random.default_rng(seed + 2), **prior_kw)
    out = []
    for it in range(n_iter):
        X, U = rollouts(sys_, N, T, 0.15 * it, rng)
        Xh, Uh = rollouts(sys_, 200, T, 0.15 * it, np.random.default_rng(seed + 100 + it))
        t0, c0 = time.perf_counter(), time.process_time()
        prior.update(X, U)
        t1, c1 = time.perf_counter(), time.process_time()
        dyn = dynamics.fit(X, U, prior)
        t2, c2 = time.perf_counter(), time.process_time()
        out.append(
            dict(
                update_ms=1e3 * (t1 - t0),
                fit_ms=1e3 * (t2 - t1),
                update_cpu_ms=1e3 * (c1 - c0),
                fit_cpu_ms=1e3 * (c2 - c1),
                K=prior.K,
                em_iterations=prior.gmm.n_iterations,
                mse=prediction_mse(dyn, Xh, Uh),
            )
        )
    return out


REFERENCE_STYLE = dict(init="random", shrinkage=0.0, tol=1e-5, max_iterations=100)


def rows(repeats: int = 3) -> list[dict]:
    """Rows (N, cold/warm): median timings over ``repeats`` runs of the default prior, and the
    fit accuracy of (a) the same prior run to 100 EM iterations (tol 0) and (b) a
    reference-style GMM (random hard-assignment init, no covariance shrinkage, tol 1e-5)."""
    T, dX, dU = 100, 26, 7
    _run(1, 5, 3, 1, 1)  # warm-up: numba's one-time load of the cached kernel (~0.3-0.5 s)
    result = []
    for N in (5, 20):
        runs = [_run(N, T, dX, dU, 2) for _ in range(repeats)]
        full = _run(N, T, dX, dU, 2, tol=0.0, max_iterations=100)
        ref = _run(N, T, dX, dU, 2, **REFERENCE_STYLE)
        for i, phase in enumerate(("cold", "warm")):
            med = lambda key: float(np.median([r[i][key] for r in runs]))  # noqa: E731
            result.append(
                dict(
                    N=N, T=T, dX=dX, dU=dU, phase=phase,
                    K=runs[0][i]["K"],
                    em_iterations=runs[0][i]["em_iterations"],
                    update_ms=med("update_ms"),
                    fit_ms=med("fit_ms"),
                    total_ms=med("update_ms") + med("fit_ms"),
                    total_cpu_ms=med("update_cpu_ms") + med("fit_cpu_ms"),
                    mse=runs[0][i]["mse"],
                    mse_100_em=full[i]["mse"],
                    mse_reference_style=ref[i]["mse"],
                    em_iterations_reference_style=ref[i]["em_iterations"],
                    total_ms_reference_style=ref[i]["update_ms"] + ref[i]["fit_ms"],
                )
            )
    return result


def main() -> None:
    print(
        f"threads: OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS')} "
        f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS')}"
    )
    hdr = (
        "| N | phase | K | EM its | update ms | fit ms | total ms | total CPU ms | MSE | "
        "MSE 100 EM its | MSE ref-style (EM its, total ms) |"
    )
    print(hdr)
    print("|" + "---|" * (hdr.count("|") - 1))
    for r in rows():
        print(
            f"| {r['N']} | {r['phase']} | {r['K']} | {r['em_iterations']} | "
            f"{r['update_ms']:.0f} | {r['fit_ms']:.0f} | {r['total_ms']:.0f} | "
            f"{r['total_cpu_ms']:.0f} | {r['mse']:.3e} | {r['mse_100_em']:.3e} | "
            f"{r['mse_reference_style']:.3e} ({r['em_iterations_reference_style']}, "
            f"{r['total_ms_reference_style']:.0f}) |"
        )
    print("T = 100, dX = 26, dU = 7; MSE: one-step prediction on 200 held-out rollouts")


if __name__ == "__main__":
    main()
