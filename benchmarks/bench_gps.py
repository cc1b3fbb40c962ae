"""One GPS iteration (Algorithm 1) and one MDGPS iteration on peg2d_holes next to one algo=lqr iteration on the same 4 conditions.

4 conditions x 5 samples, T = 800, GMM prior; warm-up iterations first (numba compile, GMM cold
start), then, with the three algorithms' iterations interleaved, the median over the measured
iterations of the whole iteration's CPU time (the ratio to LQR) and of each phase (wall):
sampling, dynamics fit (prior update + fit), policy training (LBFGS), policy linearization
(policy GMM prior + per-step fit), trajectory update (KL step with the policy term), policy
evaluation (8 noise-free rollouts).

    OMP_NUM_THREADS=1 python benchmarks/bench_gps.py [--iterations 6] [--warmup 2] [--mechanisms] [override ...]

``--mechanisms`` adds GPS with DART (``+preset=gps_dart``'s settings: 5 extra rollouts per condition),
with DAgger (``gps_dagger``: 5 network rollouts per condition) and with perturbed states
(``algo.perturb.copies=4``), each also as a ratio to the MDGPS iteration.

Overrides (e.g. ``prior.stride=4``) are applied to all three algorithms; ``--policy-override``
(e.g. ``algo.augment_stride=4``, repeatable) to GPS and MDGPS only.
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
from omegaconf import OmegaConf  # noqa: E402

from gpsexp.config import compose  # noqa: E402
from gpsexp.algos import make_algorithm  # noqa: E402
from gpsexp.tasks import make_task  # noqa: E402

PHASES = ["time/sample_s", "time/fit_s", "time/policy_s", "time/policy_fit_s", "time/opt_s", "time/eval_s"]


def build(algo: str, extra=()):
    cfg = OmegaConf.to_container(compose([f"algo={algo}", "task=peg2d_holes", "prior=gmm", "samples=5", *extra]),
                                 resolve=True)
    task = make_task(cfg["task"])
    return make_algorithm(task, cfg, np.random.default_rng(0))


def measure(algos: dict, iterations: int, warmup: int) -> dict:
    """Iterations of the algorithms interleaved (one of each in turn), so that a drift of the
    shared host's speed falls on all of them alike; per algorithm the median over the measured
    iterations of each phase (wall seconds, as logged) and of the whole iteration in CPU seconds
    (``total``, time.process_time) and wall seconds (``wall``)."""
    rows = {a: [] for a in algos}
    for i in range(warmup + iterations):
        for a, alg in algos.items():
            c0, t0 = time.process_time(), time.perf_counter()
            m = alg.iterate().metrics
            m["total"], m["wall"] = time.process_time() - c0, time.perf_counter() - t0
            if i >= warmup:
                rows[a].append(m)
    return {a: {k: float(np.median([r.get(k, 0.0) for r in rs])) for k in PHASES + ["total", "wall"]}
            for a, rs in rows.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iterations", type=int, default=6)
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--policy-override", action="append", default=[],
                    help="Hydra override for GPS and MDGPS only, e.g. algo.augment_stride=4 (repeatable)")
    ap.add_argument("overrides", nargs="*", help="Hydra overrides for all algorithms, e.g. prior.stride=4")
    ap.add_argument("--mechanisms", action="store_true", help="also GPS with DART, DAgger and perturbed states")
    args = ap.parse_args()
    variants = {"lqr": ("lqr", []), "gps": ("gps", []), "mdgps": ("mdgps", [])}
    if args.mechanisms:
        variants.update({"gps+dart": ("gps", ["algo.dart.scale=1.0", "algo.dart.samples=5"]),
                         "gps+dagger": ("gps", ["algo.dagger.samples=5"]),
                         "gps+perturb": ("gps", ["algo.perturb.copies=4"])})
    algos = tuple(variants)
    res = measure({a: build(algo, args.overrides + ([] if a == "lqr" else args.policy_override) + extra)
                   for a, (algo, extra) in variants.items()}, args.iterations, args.warmup)
    print(f"peg2d_holes, 4 conditions x 5 samples, T = 800, GMM prior {' '.join(args.overrides + args.policy_override)}; median of "
          f"{args.iterations} iterations after {args.warmup} warm-up (s)")
    print(f"{'phase':<22}" + "".join(f"{a:>12}" for a in algos))
    for k in PHASES + ["wall", "total"]:
        print(f"{k:<22}" + "".join(f"{res[a][k]:>12.3f}" for a in algos))
    for a in algos[1:]:
        print(f"{a} / lqr iteration: {res[a]['total'] / res['lqr']['total']:.2f}x (CPU time; wall "
              f"{res[a]['wall'] / res['lqr']['wall']:.2f}x)")
    for a in algos[3:]:
        print(f"{a} / mdgps iteration: {res[a]['total'] / res['mdgps']['total']:.2f}x (CPU time)")

if __name__ == "__main__":
    main()
