"""One iLQG iteration on the true model (algo=ilqg) against the cost of centered differences.

Issue target: the dynamics derivatives of one time step at least as fast as 2 (dX + dU)
simulated control steps (what centered differences of every state and action dimension cost),
and the whole iteration within 2x of that.  For each task: the time of one control step
(``frame_skip`` physics steps, ``mujoco.mj_step`` on the task's model), the reference
2 (dX + dU) control steps, the derivatives per time step (``ILQG.derivatives``: ``task.linearize``
at every step, i.e. ``mujoco.mjd_transitionFD`` per physics substep, plus the cost expansion), and
whole iterations (the derivatives, then the rest: backward passes with their Levenberg-Marquardt
retries and the line search's rollouts on the true model), as CPU time of this process (the better
estimate of an unloaded run on a shared machine; the wall time is printed at the end).

    OMP_NUM_THREADS=1 python benchmarks/bench_ilqg.py [--tasks peg3d,walker] [--iterations 10]
"""
from __future__ import annotations

import argparse
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import sys  # noqa: E402
import time  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402

from gpsexp.config import compose  # noqa: E402
from gpsexp.algos import make_algorithm  # noqa: E402
from gpsexp.tasks import make_task  # noqa: E402


def _clock():
    return time.process_time(), time.perf_counter()


def control_step_s(task, cond, repeats: int = 2000) -> float:
    """CPU seconds of one control step (frame_skip physics steps) from the condition's start."""
    phys = task.physics(cond)
    m, d = phys.model, phys.scratch
    mujoco.mj_resetData(m, d)
    mujoco.mj_forward(m, d)
    c0 = time.process_time()
    for _ in range(repeats):
        mujoco.mj_step(m, d, nstep=task.frame_skip)
    return (time.process_time() - c0) / repeats


def measure(task_name: str, iterations: int) -> dict:
    cfg = OmegaConf.to_container(compose(["algo=ilqg", f"task={task_name}", "prior=none"]), resolve=True)
    task = make_task(cfg["task"])
    alg = make_algorithm(task, cfg, np.random.default_rng(0))
    solver = alg.conds[0]  # the first training condition's nominal trajectory and its solver state
    cond = solver.cond
    step = control_step_s(task, cond)
    ref = 2 * (task.dX + task.dU) * step  # centered differences of one time step, in control steps
    its = []  # per iteration: CPU s of the derivatives, CPU s of the rest, wall s, backward passes
    for _ in range(iterations):
        times = {"time/fit_s": 0.0, "time/opt_s": 0.0}
        (c0, w0) = _clock()
        solver.derivs = solver.derivatives()  # what step() computes first after an accepted step
        (c1, _) = _clock()
        out = solver.step(times)  # backward passes (Levenberg-Marquardt retries) and line search
        (c2, w2) = _clock()
        its.append((c1 - c0, c2 - c1, w2 - w0, out["passes"]))
        if solver.converged or solver.failed:
            break
    fit, opt, wall, passes = (float(np.median([r[i] for r in its])) for i in range(4))
    deriv = fit / (task.T - 1)
    cpu = float(np.median([r[0] + r[1] for r in its]))
    worst = max(r[0] + r[1] for r in its)
    return {"task": task_name, "T": task.T, "dX": task.dX, "dU": task.dU, "frame_skip": task.frame_skip,
            "step_us": step * 1e6, "ref_ms": ref * 1e3, "deriv_ms": deriv * 1e3, "iter_cpu_s": cpu,
            "iter_wall_s": wall, "fit_s": fit, "opt_s": opt, "passes": passes, "n": len(its),
            "worst_s": worst, "pass_counts": [int(r[3]) for r in its],
            "ref_iter_s": ref * (task.T - 1)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", default="peg3d,walker")
    ap.add_argument("--iterations", type=int, default=10)
    args = ap.parse_args()
    rows = [measure(t, args.iterations) for t in args.tasks.split(",")]
    print("iLQG on the true model, CPU time: step, ref (= 2 (dX + dU) control steps) and deriv per time step; "
          "iter s, its deriv and rest: medians over the iterations")
    print(f"{'task':<8}{'T':>5}{'dX':>4}{'dU':>4}{'skip':>5}{'step us':>9}{'ref ms':>8}{'deriv ms':>10}"
          f"{'deriv/ref':>10}{'iter s':>8}{'deriv':>8}{'rest':>8}{'iter/(T ref)':>13}{'passes':>7}")
    for r in rows:
        print(f"{r['task']:<8}{r['T']:>5}{r['dX']:>4}{r['dU']:>4}{r['frame_skip']:>5}{r['step_us']:>9.1f}"
              f"{r['ref_ms']:>8.3f}{r['deriv_ms']:>10.3f}{r['deriv_ms'] / r['ref_ms']:>10.2f}"
              f"{r['iter_cpu_s']:>8.2f}{r['fit_s']:>8.2f}{r['opt_s']:>8.2f}"
              f"{r['iter_cpu_s'] / r['ref_iter_s']:>13.2f}{r['passes']:>7.0f}")
    print("targets: deriv/ref <= 1 (derivatives at least as fast as centered differences), "
          "iter/(T ref) <= 2 (the iteration within 2x of that); iteration: median over the iterations")
    for r in rows:
        print(f"  {r['task']}: {r['n']} iterations, backward passes per iteration {r['pass_counts']} "
              f"(each retry after a failed line search costs up to line_search_steps rollouts); slowest "
              f"{r['worst_s']:.2f} s = {r['worst_s'] / r['ref_iter_s']:.2f} x T ref; median wall {r['iter_wall_s']:.2f} s")


if __name__ == "__main__":
    main()
