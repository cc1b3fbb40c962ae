"""Speed of the LQG core: backward, forward, KL and a whole KL-constrained step (kl_step).

Problems mimic the reference's harness (gps_reference.md section 8): the previous controller
is the reference's init_lqr (guessed double-integrator dynamics with unit gains, a cost holding
x0, init_var 1), the dynamics a stable, noisy, slightly time-varying discretized mechanical
system, the cost a quadratic target-reaching cost; epsilon = 0.2 T, eta0 = 1.

    python benchmarks/bench_lqg.py            # table of medians (ms) after warm-up
    python benchmarks/bench_lqg.py --reference DIR   # (or $GPS_REFERENCE) the public reference's own
        # update on the same (100, 26, 7) problems in this process, single-threaded: one cold step
        # (eta0 = 1) and a sequence of steps that carry their eta as a run does; ratios and passes
    python benchmarks/bench_lqg.py --vs 15cdd1f [--rounds 3]
        # kl_step on (T, dX, dU) = (100, 26, 7), this worktree's gpsexp against revision 15cdd1f's
        # (the last before the policy term and the feedback coordinates), alternating child
        # processes; prints each side's median and the ratio

Default ``--vs``: ``BASELINE_REV``, so that a regression of the plain KL step shows.
"""
from __future__ import annotations

import os
import sys
import time

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):  # small matrices: threads only cost
    os.environ.setdefault(_v, "1")

import numpy as np  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # benchmarks/revs.py
# the gpsexp package: this checkout's, or another revision's in a child of compare()
sys.path.insert(0, os.environ.get("GPSEXP_FROM", os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")))

from gpsexp import lqg, trajopt  # noqa: E402
from gpsexp.lingauss import LinearGaussianDynamics, QuadraticCost  # noqa: E402

SHAPES = [(100, 26, 7), (500, 18, 6), (800, 12, 6), (400, 10, 2)]
BASELINE_REV = "15cdd1f"
REFERENCE_MS = {(100, 26, 7): 179, (500, 18, 6): 601, (800, 12, 6): 1596, (400, 10, 2): 443}


def init_lqr(T: int, dX: int, dU: int, x0: np.ndarray, dt: float = 0.05, init_var: float = 1.0,
             stiffness: float = 1.0, stiffness_vel: float = 0.5):
    """The reference's init_lqr: LQR on guessed dynamics x = [q(dU), qd(dU), rest], holding x0."""
    n = dX + dU
    A = np.eye(dX)
    A[:dU, dU:2 * dU] = dt * np.eye(dU)
    A[2 * dU:, 2 * dU:] = 0.0
    B = np.zeros((dX, dU))
    B[:dU] = dt ** 2 * np.eye(dU)
    B[dU:2 * dU] = dt * np.eye(dU)
    Fm = np.broadcast_to(np.hstack([A, B]), (T - 1, dX, n)).copy()
    diag = np.concatenate([stiffness * np.ones(dU), stiffness * stiffness_vel * np.ones(dU),
                           np.zeros(dX - 2 * dU), np.ones(dU)]) / init_var
    Ltt = np.diag(diag)
    z0 = np.concatenate([x0, np.zeros(dU)])
    guess = LinearGaussianDynamics(Fm, np.zeros((T - 1, dX)), np.zeros((T - 1, dX, dX)),
                                   x0, np.zeros((dX, dX)))
    hold = QuadraticCost(np.broadcast_to(Ltt, (T, n, n)).copy(),
                         np.broadcast_to(-Ltt @ z0, (T, n)).copy(), np.zeros(T))
    return lqg.backward(guess, hold)


def make_problem(T: int, dX: int, dU: int, seed: int = 0, dt: float = 0.05):
    """(prev, dyn, cost): noisy damped mass-spring system with dU joints, 'rest' = sensor features."""
    rng = np.random.default_rng(seed)
    nq = dU
    nr = dX - 2 * nq
    n = dX + dU
    Fm = np.zeros((T - 1, dX, n))
    for t in range(T - 1):
        stiff = np.diag(rng.uniform(0.5, 2.0, nq))
        damp = np.diag(rng.uniform(0.5, 1.5, nq))
        Bq = np.diag(rng.uniform(0.5, 2.0, nq)) + 0.1 * rng.standard_normal((nq, nq))
        A = np.eye(2 * nq)
        A[:nq, nq:] = dt * np.eye(nq)
        A[nq:, :nq] = -dt * stiff
        A[nq:, nq:] -= dt * damp
        Fm[t, :2 * nq, :2 * nq] = A
        Fm[t, :nq, dX:] = dt ** 2 * Bq
        Fm[t, nq:2 * nq, dX:] = dt * Bq
        if nr:
            J = rng.standard_normal((nr, nq)) / np.sqrt(nq)  # features of the next position
            Fm[t, 2 * nq:, :2 * nq] = J @ A[:nq]
            Fm[t, 2 * nq:, dX:] = J @ Fm[t, :nq, dX:]
    fv = 0.01 * rng.standard_normal((T - 1, dX))
    dyn_cov = np.broadcast_to(1e-4 * np.eye(dX), (T - 1, dX, dX)).copy()
    x0 = np.concatenate([rng.uniform(-0.5, 0.5, nq), np.zeros(dX - nq)])
    dyn = LinearGaussianDynamics(Fm, fv, dyn_cov, x0, 1e-6 * np.eye(dX))
    target = np.zeros(dX)
    target[:nq] = rng.uniform(-1, 1, nq)
    w = np.zeros(n)
    w[:nq] = 1.0
    w[nq:2 * nq] = 0.01
    w[dX:] = 1e-3
    Cm = np.broadcast_to(np.diag(w), (T, n, n)).copy()
    Cm[-1, :dX, :dX] *= 10.0
    zt = np.concatenate([target, np.zeros(dU)])
    cv = -np.einsum("tij,j->ti", Cm, zt)
    cc = 0.5 * np.einsum("i,tij,j->t", zt, Cm, zt)
    cost = QuadraticCost(Cm, cv, cc)
    return init_lqr(T, dX, dU, x0, dt), dyn, cost


def _times_ms(fn, reps: int, clock=time.perf_counter) -> np.ndarray:
    fn()  # warm-up
    times = []
    for _ in range(reps):
        t0 = clock()
        fn()
        times.append(clock() - t0)
    return 1e3 * np.array(times)


def _median_ms(fn, reps: int) -> float:
    return float(np.median(_times_ms(fn, reps)))


def first_call_s() -> float:
    """Seconds for the first backward+forward of this process (numba cache load or compile)."""
    prev, dyn, cost = make_problem(5, 4, 2)
    t0 = time.perf_counter()
    lqg.forward(dyn, lqg.backward(dyn, cost))
    return time.perf_counter() - t0


def reference_rule_passes(prev, dyn, cost, epsilon: float, eta: float = 1.0) -> int:
    """Backward passes of the reference HEAD's eta search (gps_reference.md 1.6), for comparison.

    Geometric bisection in log eta, each step limited to a factor 10 while the other end of the
    bracket is at its initial extreme; accept |KL - eps| < 0.1 eps. (Our problems are PD.)
    """
    lo, hi = 1e-8, 1e16
    for i in range(1, 51):
        ctrl = lqg.backward(dyn, trajopt.augmented_cost(cost, prev, eta))
        mu, sigma = lqg.forward(dyn, ctrl)
        con = lqg.kl_divergence(ctrl, prev, mu, sigma) - epsilon
        if abs(con) < 0.1 * epsilon:
            return i
        if con < 0:
            hi = eta
            eta = max(np.sqrt(lo * hi), 0.1 * hi)
        else:
            lo = eta
            eta = min(np.sqrt(lo * hi), 10.0 * lo)
    return 50


def pass_counts(eps_per_step=(0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0)) -> list[dict]:
    """Mean backward passes of kl_step vs the reference rule over a range of epsilon (eta0 = 1)."""
    out = []
    for T, dX, dU in SHAPES:
        prev, dyn, cost = make_problem(T, dX, dU)
        ours = [trajopt.kl_step(prev, dyn, cost, e * T, eta=1.0).iterations for e in eps_per_step]
        ref = [reference_rule_passes(prev, dyn, cost, e * T) for e in eps_per_step]
        out.append({"T": T, "dX": dX, "dU": dU, "ours": ours, "reference_rule": ref,
                    "ours_mean": float(np.mean(ours)), "ref_mean": float(np.mean(ref))})
    return out


def rows(reps: int = 21) -> list[dict]:
    out = []
    for T, dX, dU in SHAPES:
        prev, dyn, cost = make_problem(T, dX, dU)
        eps = 0.2 * T
        aug = trajopt.augmented_cost(cost, prev, 1.0)
        ctrl = lqg.backward(dyn, aug)
        mu, sigma = lqg.forward(dyn, ctrl)
        res = trajopt.kl_step(prev, dyn, cost, eps, eta=1.0)
        row = {
            "T": T, "dX": dX, "dU": dU,
            "n_bwd": res.iterations, "eta": res.eta, "kl/eps": res.kl / eps,
            "converged": res.converged,
            "bwd_ms": _median_ms(lambda: lqg.backward(dyn, aug), reps),
            "fwd_ms": _median_ms(lambda: lqg.forward(dyn, ctrl), reps),
            "kl_ms": _median_ms(lambda: lqg.kl_divergence(ctrl, prev, mu, sigma), reps),
            "aug_ms": _median_ms(lambda: trajopt.augmented_cost(cost, prev, 1.0), reps),
        }
        step = _times_ms(lambda: trajopt.kl_step(prev, dyn, cost, eps, eta=1.0), reps)
        row.update({
            "kl_step_ms": float(np.median(step)), "kl_step_min_ms": float(step.min()),
            # CPU time of this thread: robust against other processes sharing the cores
            "kl_step_cpu_ms": float(np.median(_times_ms(
                lambda: trajopt.kl_step(prev, dyn, cost, eps, eta=1.0), reps, time.thread_time))),
            "ref_kl_step_ms": REFERENCE_MS[(T, dX, dU)],
        })
        row["speedup"] = row["ref_kl_step_ms"] / row["kl_step_ms"]
        out.append(row)
    return out


def kl_step_median_ms(reps: int = 101, shape=(100, 26, 7), clock=time.thread_time) -> float:
    """Median time of one kl_step (epsilon 0.2 T, eta0 1) after 5 warm-up calls; default clock: this
    thread's CPU time (steadier than wall time on a shared host)."""
    prev, dyn, cost = make_problem(*shape)
    eps = 0.2 * shape[0]
    for _ in range(5):
        trajopt.kl_step(prev, dyn, cost, eps, eta=1.0)
    return float(np.median(_times_ms(lambda: trajopt.kl_step(prev, dyn, cost, eps, eta=1.0), reps, clock)))


def sequence(steps: int = 20, shape=(100, 26, 7), seed: int = 1):
    """A run-like sequence of KL steps on one system: step i's problem is the previous step's
    controller, the dynamics refitted (Fm and fv perturbed by 1% noise) and epsilon = 0.2 T times
    a step multiplier in [0.5, 2]; yields (prev, dyn, cost, epsilon) with prev from our own chain
    (both sides solve the same problems; each carries its own eta, and ours its slope)."""
    T, dX, dU = shape
    prev, dyn0, cost = make_problem(T, dX, dU)
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(steps):
        dyn = LinearGaussianDynamics(dyn0.Fm * (1 + 0.01 * rng.standard_normal(dyn0.Fm.shape)),
                                     dyn0.fv + 0.01 * rng.standard_normal(dyn0.fv.shape) * np.abs(dyn0.fv),
                                     dyn0.cov, dyn0.x0mu, dyn0.x0cov)
        eps = 0.2 * T * float(np.exp(rng.uniform(np.log(0.5), np.log(2.0))))
        out.append((prev, dyn, cost, eps))
        prev = trajopt.kl_step(prev, dyn, cost, eps).ctrl
    return out


def against_reference(path: str, reps: int = 15) -> None:
    """Our kl_step and the public reference's update (benchmarks/reference.py) on the same
    problems in this process, in thread CPU time: one cold step (T, dX, dU) = (100, 26, 7),
    epsilon 0.2 T, eta0 = 1 (medians over ``reps`` alternating calls), and the ``sequence`` with
    each side carrying its eta from step to step (total time over the sequence, median of 3)."""
    import reference

    ref = reference.reference_update(path)
    prev, dyn, cost = make_problem(100, 26, 7)
    eps = 0.2 * 100
    res = trajopt.kl_step(prev, dyn, cost, eps, eta=1.0)
    K, k, cov, r_eta, r_passes = ref(prev, dyn, cost, eps, 1.0)
    ours_t, ref_t = [], []
    for _ in range(reps):
        t0 = time.thread_time()
        trajopt.kl_step(prev, dyn, cost, eps, eta=1.0)
        ours_t.append(time.thread_time() - t0)
        t0 = time.thread_time()
        ref(prev, dyn, cost, eps, 1.0)
        ref_t.append(time.thread_time() - t0)
    o, r = 1e3 * np.median(ours_t), 1e3 * np.median(ref_t)
    print(f"cold kl_step (100, 26, 7), eps 0.2 T, eta0 1: ours {o:.2f} ms ({res.iterations} passes, eta "
          f"{res.eta:.4g}, KL/eps {res.kl / eps:.3f}) | reference {r:.1f} ms ({r_passes} passes, eta {r_eta:.4g})"
          f" | ratio {r / o:.1f}x")
    seq = sequence()
    tot = {"ours": [], "reference": []}
    passes = {"ours": 0, "reference": 0}
    for rnd in range(3):
        for side in ("ours", "reference"):
            eta, slope, n, t = 1.0, None, 0, 0.0
            for p, d, c, e in seq:
                t0 = time.thread_time()
                if side == "ours":
                    out = trajopt.kl_step(p, d, c, e, eta, slope=slope)
                    eta, slope, n = out.eta, out.slope, n + out.iterations
                else:
                    *_, eta, m = ref(p, d, c, e, eta)
                    n += m
                t += time.thread_time() - t0
            tot[side].append(t)
            passes[side] = n
    o, r = (1e3 * np.median(tot[s]) / len(seq) for s in ("ours", "reference"))
    print(f"sequence of {len(seq)} steps carrying eta: ours {o:.2f} ms per step ({passes['ours'] / len(seq):.2f} "
          f"passes) | reference {r:.1f} ms per step ({passes['reference'] / len(seq):.2f} passes) | ratio {r / o:.1f}x")


def compare(rev: str, rounds: int = 3) -> None:
    """kl_step on (100, 26, 7): this worktree's gpsexp against revision ``rev``'s, in alternating
    child processes (the same problem, built by this script)."""
    import subprocess
    import tempfile

    import revs

    here = os.path.abspath(__file__)
    with tempfile.TemporaryDirectory(prefix="bench-rev-") as tmp:
        sides = {"worktree": revs.child_env(revs.ROOT), rev: revs.child_env(revs.package_at(rev, tmp))}
        got = {k: [] for k in sides}
        for _ in range(rounds):
            for name, env in sides.items():
                out = subprocess.run([sys.executable, here, "--_kl-step"], env=env, check=True,
                                     capture_output=True, text=True).stdout
                got[name].append(float(out.split()[-1]))
    med = {k: float(np.median(v)) for k, v in got.items()}
    for k, v in got.items():
        print(f"kl_step (100, 26, 7) {k:>10}: median {med[k]:.2f} CPU ms over {rounds} processes "
              f"({', '.join(f'{x:.2f}' for x in v)})")
    print(f"worktree / {rev}: {med['worktree'] / med[rev]:.2f}x")


def main() -> None:
    if "--_kl-step" in sys.argv:  # a child of compare(): one number
        import gpsexp

        want = os.environ.get("GPSEXP_FROM")
        if want and not os.path.abspath(gpsexp.__file__).startswith(os.path.abspath(want)):
            raise SystemExit(f"imported gpsexp from {gpsexp.__file__}, not {want}")
        print(f"{kl_step_median_ms():.4f}")
        return
    if "--reference" in sys.argv or os.environ.get("GPS_REFERENCE"):
        import reference

        path = reference.reference_path()
        if path is None:
            raise SystemExit("--reference DIR / $GPS_REFERENCE: not a checkout's python folder (needs gps/algorithm); "
                             "fetch github:cbfinn/gps and point at its python/")
        against_reference(path)
        return
    if "--vs" in sys.argv:
        i = sys.argv.index("--vs")
        rev = sys.argv[i + 1] if i + 1 < len(sys.argv) else BASELINE_REV
        rounds = int(sys.argv[sys.argv.index("--rounds") + 1]) if "--rounds" in sys.argv else 3
        compare(rev, rounds)
        return
    print(f"first backward+forward call (numba cache load / compile): {first_call_s():.2f} s; "
          f"load average {os.getloadavg()[0]:.2f}")
    table = rows()
    cols = ["T", "dX", "dU", "n_bwd", "eta", "kl/eps", "converged", "bwd_ms", "fwd_ms", "kl_ms",
            "aug_ms", "kl_step_ms", "kl_step_min_ms", "kl_step_cpu_ms", "ref_kl_step_ms", "speedup"]
    print(" | ".join(cols))
    for r in table:
        cells = []
        for c in cols:
            v = r[c]
            cells.append(f"{v:.3g}" if isinstance(v, float) else str(v))
        print(" | ".join(cells))
    print("\nbackward passes over epsilon/T in (0.02, 0.05, 0.1, 0.2, 0.5, 1, 2), eta0 = 1:")
    for r in pass_counts():
        print(f"T={r['T']} dX={r['dX']} dU={r['dU']}: kl_step {r['ours']} (mean {r['ours_mean']:.2f})"
              f" | reference rule {r['reference_rule']} (mean {r['ref_mean']:.2f})")


if __name__ == "__main__":
    main()
