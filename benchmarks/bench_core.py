"""Speed of the math core (issue: math core): the LQG/trajopt table and the dynamics-fit table.

    OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 python benchmarks/bench_core.py

Prints, for (T, dX, dU) = (100, 26, 7), (500, 18, 6), (800, 12, 6), (400, 10, 2), milliseconds for
one backward pass, one forward pass, one KL and one whole kl_step (with its number of backward
passes) against the reference implementation's timings, then the GMM-prior dynamics fit at
N = 5 and 20 (T = 100, dX = 26, dU = 7; cold and warm GMM). Single-threaded BLAS: small matrices,
and a shared 2-core machine, make threads a loss.
"""
from __future__ import annotations

import os
import sys

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import bench_dynamics  # noqa: E402
import bench_lqg  # noqa: E402


def main() -> None:
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs\n")
    print("== LQG core (bench_lqg) ==")
    bench_lqg.main()
    print("\n== dynamics fit with the GMM prior (bench_dynamics) ==")
    bench_dynamics.main()


if __name__ == "__main__":
    main()
