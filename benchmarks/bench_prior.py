"""The GMM dynamics prior from scratch against the public reference's own, on real rollouts.

For each task: two batches of 5 rollouts of its first condition (the initial controller's, then the
controller after one ``algo=lqr`` iteration; ``bench_tasks.run_task``), and 10 held-out rollouts of
the second batch's controller. Timed from scratch, in CPU time of this process, single-threaded
(median of ``--repeats``): a fresh prior, ``update`` with batch 1, ``update`` with batch 2, and the
dynamics fit to batch 2 under the prior. Ours: the composed ``prior=gmm`` config
(``build_prior``, its ``update`` and ``fit_dynamics``); the reference: its unmodified ``DynamicsPriorGMM`` and
``DynamicsLRPrior`` (imported from a cbfinn/gps checkout's ``python`` folder, ``benchmarks/reference.py``)
with the same clusters and buffer (max_clusters 20, min_samples_per_cluster 40, max_samples 20,
strength 1, regularization 1e-6). Columns: ms of each, the ratio, EM iterations of the second
update, and the one-step relative prediction error of each fit on the held-out rollouts
(``bench_tasks.rel_error``).

    python benchmarks/bench_prior.py --reference DIR [--tasks peg2d,peg3d,octopus,swimmer] [--repeats 3]
    python benchmarks/bench_prior.py --reference DIR --override prior.e_step=float32   # a prior option
    python benchmarks/bench_prior.py --reference DIR --rev REV   # another revision's package (child)
"""
from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.environ.get("GPSEXP_FROM", os.path.join(HERE, "..")))

import numpy as np  # noqa: E402

REF_PRIOR = {"min_samples_per_cluster": 40, "max_clusters": 20, "max_samples": 20, "strength": 1.0}


def batches(task: str, seed: int = 0, overrides=()):
    """(batch 1, batch 2, held-out) as (X, U) pairs, and the composed prior config (with Hydra
    ``overrides`` such as ``prior.e_step=float32``)."""
    from omegaconf import OmegaConf

    import bench_tasks
    from gpsexp.config import compose

    out = bench_tasks.run_task(task, iters=2, heldout=10, ref_iters=0, prior_over={}, seed=seed, keep_data=True)
    (X1, U1), (X2, U2) = out["batches"]
    held = out["rows"][1]["heldout"]
    pcfg = OmegaConf.to_container(compose([f"task={task}", "algo=lqr", "prior=gmm", *overrides]), resolve=True)["prior"]
    return (X1, U1), (X2, U2), held, pcfg


def ours(b1, b2, pcfg, seed: int = 0):
    from gpsexp.algos.local import build_prior

    prior = build_prior(pcfg, np.random.default_rng(seed))
    prior.update(*b1)
    prior.update(*b2)
    dyn = prior.fit_dynamics(*b2, 1e-6)
    return dyn.Fm, dyn.fv, prior.gmm.n_iterations


def theirs(path: str):
    import reference

    reference._import(path)  # the stubs its modules need
    from gps.algorithm.dynamics.dynamics_lr_prior import DynamicsLRPrior
    from gps.algorithm.dynamics.dynamics_prior_gmm import DynamicsPriorGMM

    def run(b1, b2, seed: int = 0):
        np.random.seed(seed)  # its GMM initializes from the global stream
        dyn = DynamicsLRPrior({"regularization": 1e-6, "prior": {"type": DynamicsPriorGMM, **REF_PRIOR}})
        dyn.prior.update(*b1)
        dyn.prior.update(*b2)
        Fm, fv, _ = dyn.fit(*b2)
        return Fm, fv, None

    return run


def timed(fn, repeats: int):
    times, out = [], None
    for _ in range(repeats):
        t0 = time.process_time()
        out = fn()
        times.append(time.process_time() - t0)
    return 1e3 * float(np.median(times)), out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reference", default=os.environ.get("GPS_REFERENCE"))
    ap.add_argument("--tasks", default="peg2d,peg3d,octopus,swimmer")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--override", action="append", default=[],
                    help="a Hydra override of our prior, e.g. prior.e_step=float32 (repeatable)")
    ap.add_argument("--rev", default=None, help="git revision whose gpsexp package to benchmark")
    ap.add_argument("--_child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    bad = [o for o in args.override if not o.startswith("prior.") or "=" not in o]
    if bad:
        raise SystemExit(f"--override {bad[0]!r}: expected prior.<key>=<value>")
    if args.rev and not args._child:
        import revs

        with tempfile.TemporaryDirectory(prefix="bench-rev-") as tmp:
            rest = argv if argv is not None else sys.argv[1:]
            subprocess.run([sys.executable, os.path.abspath(__file__), *rest, "--_child"],
                           env=revs.child_env(revs.package_at(args.rev, tmp)), cwd=tmp, check=True)
        return
    import bench_tasks
    import reference

    path = reference.reference_path(["--reference", args.reference or ""])
    if path is None:
        raise SystemExit("--reference DIR / $GPS_REFERENCE: a cbfinn/gps checkout's python folder (with gps/algorithm)")
    ref = theirs(path)
    import gpsexp

    print(f"gpsexp from {os.path.dirname(gpsexp.__file__)} (rev {args.rev or 'worktree'}); "
          f"overrides {args.override or 'none'}")
    print("task | ours ms | reference ms | ratio | EM its (ours) | one-step error ours / reference")
    for task in args.tasks.split(","):
        b1, b2, (Hx, Hu), pcfg = batches(task, overrides=args.override)
        t_o, (Fm, fv, em) = timed(lambda: ours(b1, b2, pcfg), args.repeats)
        t_r, (Fr, fr, _) = timed(lambda: ref(b1, b2), args.repeats)
        e_o = bench_tasks.rel_error(Fm, fv, Hx, Hu)
        e_r = bench_tasks.rel_error(Fr, fr, Hx, Hu)
        print(f"{task} | {t_o:.0f} | {t_r:.0f} | {t_r / t_o:.1f}x | {em} | {e_o:.4f} / {e_r:.4f}", flush=True)


if __name__ == "__main__":
    main()
