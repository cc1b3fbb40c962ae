"""Can a stationary network walk where the demonstration walks? An offline oracle (diagnosis, claim 11)

The teacher is the walker's demonstration controller (gpsexp/data/walker_demo.npz, u = K_t x + k_t
with covariance 1e-3 I). Round 0 fits the network (the task's observation: all but the world x) to
``--rollouts`` rollouts of the teacher with its noise scaled by ``--noise`` (DART: wider noise, the
states labelled by the teacher's mean law, clipped to the actuators). Each further round (DAgger)
rolls the network out (noise-free and ``--policy-rollouts`` with its own noise), labels its states
by the teacher (``--label clock``: K_t x + k_t at the rollout's step; ``phase``: at the nearest
step of the teacher's noise-free rollout, the unobserved world x taken from that step), adds them
to the data and refits. Printed per round: the fit's rms error on held-out teacher rollouts, the
noise-free rollout's distance (0 if it fell) and step of the fall, and the falls of 20 noisy
rollouts of the network.

    OMP_NUM_THREADS=1 python scripts/walker_oracle.py [--noise 1 2 4] [--rounds 5] [--label phase]
"""
import argparse
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402

from gpsexp.config import compose  # noqa: E402
from gpsexp.algos.policy_search import perturbed_states  # noqa: E402
from gpsexp.policy.clock import policy_inputs  # noqa: E402
from gpsexp.policy.labels import phase_steps  # noqa: E402
from gpsexp.policy.mlp import GaussianMLP  # noqa: E402
from gpsexp.policy.train import train_policy  # noqa: E402
from gpsexp.sampling import sample_controller, sample_policy, smooth_noise  # noqa: E402
from gpsexp.tasks import make_task  # noqa: E402


def labels(task, ctrl, X, steps):
    """The teacher's clipped mean K_s x + k_s at states X (n, dX) of steps s (n,)."""
    mu = np.einsum("nux,nx->nu", ctrl.K[steps], X) + ctrl.k[steps]
    return task.applied_actions(mu)


def flat(X):
    """States (N, T, dX) and their steps as (N T, dX), (N T,)."""
    N, T, _ = X.shape
    return X.reshape(N * T, -1), np.tile(np.arange(T), N)


def phase_label_states(task, X, X_nom):
    """States X (n, dX) with the unobserved components set to those of the nearest nominal step,
    and those steps (n,)."""
    tau = phase_steps(task.observe(X), task.observe(X_nom))
    X = X.copy()
    hidden = np.setdiff1d(np.arange(X.shape[1]), np.asarray(task.obs_indices))
    X[:, hidden] = X_nom[tau][:, hidden]
    return X, tau


def evaluate(task, cond, npol, n_noisy: int, seed: int):
    """(distance of the noise-free rollout, step of its fall or None, falls of n_noisy rollouts, X)."""
    ev = sample_policy(task, cond, npol, np.zeros((1, task.T, task.dU)))
    fallen = [t for t in range(1, task.T + 1) if task.fallen(ev.X[:, :t])[0]]
    noisy = sample_policy(task, cond, npol, smooth_noise(np.random.default_rng(seed), n_noisy, task.T, task.dU))
    return float(ev.metric[0]), (fallen[0] - 1 if fallen else None), int(task.fallen(noisy.X).sum()), ev.X, noisy.X


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rollouts", type=int, default=40, help="teacher rollouts in round 0")
    ap.add_argument("--noise", type=float, nargs="+", default=[1.0, 2.0, 4.0], help="teacher noise scales")
    ap.add_argument("--rounds", type=int, default=0, help="DAgger rounds after round 0")
    ap.add_argument("--policy-rollouts", type=int, default=5, help="noisy network rollouts per DAgger round")
    ap.add_argument("--label", choices=["clock", "phase"], default="clock")
    ap.add_argument("--hidden", type=int, nargs="+", default=[40])
    ap.add_argument("--activation", default="softplus")
    ap.add_argument("--optimizer", choices=["lbfgs", "adam"], default="lbfgs")
    ap.add_argument("--iterations", type=int, default=500)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--clock", action="store_true", help="the clock as an extra input (not stationary)")
    ap.add_argument("--perturb", type=float, default=0.0,
                    help="also label copies of the teacher's states perturbed by this many state std's "
                         "(the teacher's gains at synthetic states, no rollouts)")
    ap.add_argument("--copies", type=int, default=1, help="perturbed copies per teacher state")
    a = ap.parse_args()
    torch.set_num_threads(1)
    task = make_task(OmegaConf.to_container(compose(["task=walker"]), resolve=True)["task"])
    cond = task.conditions[0]
    ctrl = task.init_controller(cond)
    T, dU = task.T, task.dU
    n_clock = 4 if a.clock else 0  # sin, cos of 2 pi k t / T, k = 1, 2, 4, 8 (gpsexp.policy.clock)
    X_nom = sample_controller(task, cond, ctrl, np.zeros((1, T, dU))).X[0]
    Xh = sample_controller(task, cond, ctrl, smooth_noise(np.random.default_rng(10_000 + a.seed), 10, T, dU)).X
    Oh, sh = flat(Xh)
    muh = labels(task, ctrl, Oh, sh)
    prec = np.linalg.inv(ctrl.cov[0])
    print(f"hidden {a.hidden} {a.activation} {a.optimizer} {a.iterations}; {a.rollouts} teacher rollouts; "
          f"label {a.label}; seed {a.seed}")
    for scale in a.noise:
        rng = np.random.default_rng(a.seed)
        Xt = sample_controller(task, cond, ctrl, scale * smooth_noise(rng, a.rollouts, T, dU)).X
        up = ~task.fallen(Xt)
        S, st = flat(Xt)  # the fallen rollouts' states are labelled too: the teacher's law holds there
        data = [(S, labels(task, ctrl, S, st), Xt)]
        if a.perturb > 0:  # synthetic states around the teacher's, labelled by its law at their step
            for Xc in perturbed_states(Xt, a.copies, a.perturb, np.random.default_rng(a.seed + 1)):
                Sc, sc = flat(Xc)
                data.append((Sc, labels(task, ctrl, Sc, sc), Xc))
        pol = GaussianMLP(task.dO + 2 * n_clock, dU, hidden=tuple(a.hidden), activation=a.activation, init_std=1.0,
                          seed=a.seed, clock=n_clock, horizon=T)  # its numpy_policy takes observations
        for r in range(a.rounds + 1):
            S_all = np.concatenate([d[0] for d in data])
            O_all = np.concatenate([policy_inputs(task.observe(d[2]), np.arange(T), T, n_clock).reshape(len(d[0]), -1)
                                    for d in data])
            mu_all = np.concatenate([d[1] for d in data])
            n = len(S_all)
            train_policy(pol, O_all, mu_all, np.broadcast_to(prec, (n, dU, dU)), np.ones(n),
                         iterations=a.iterations, optimizer=a.optimizer, seed=r,
                         batch_size=256 if a.optimizer == "adam" else None)
            npol = pol.numpy_policy()
            err = np.sqrt(np.mean((npol.mean(task.observe(Xh)).reshape(len(Oh), -1) - muh) ** 2))
            dist, fall, falls, Xe, Xn = evaluate(task, cond, npol, 20, 7 + r)
            print(f"noise x{scale:g} ({up.sum()}/{a.rollouts} teacher upright) round {r}: {n} states, held-out rms "
                  f"{err:.3f}; noise-free {dist:.2f} m{'' if fall is None else f' (falls at step {fall})'}; "
                  f"{falls}/20 noisy fall", flush=True)
            Xp = np.concatenate([Xe, Xn[: a.policy_rollouts]])
            Sp, sp = flat(Xp)
            if a.label == "phase":
                Sl, sp = phase_label_states(task, Sp, X_nom)
                data.append((Sp, labels(task, ctrl, Sl, sp), Xp))
            else:
                data.append((Sp, labels(task, ctrl, Sp, sp), Xp))


if __name__ == "__main__":
    main()
