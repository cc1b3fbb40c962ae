"""Can the GPS network imitate the walker's demonstration controller? (diagnosis, README walker)

20 noisy rollouts of the demonstration (gpsexp/data/walker_demo.npz); the upright ones are the
training set, with targets the controller's mean K_t x + k_t clipped to the actuator range and
its precision as weights (as the GPS policy step). A softplus network of 40 or 200 hidden units
is trained with LBFGS on the state observation, on state + t/T, and on state + 10 Fourier
features of t; printed: the rms error of the fitted mean, and for the state-only network its
noise-free rollout (fall, step of the fall).

    OMP_NUM_THREADS=1 python scripts/walker_imitation.py [--iterations 1000]
"""
import argparse
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402

from gpsexp.config import compose  # noqa: E402
from gpsexp.policy.mlp import GaussianMLP  # noqa: E402
from gpsexp.policy.train import train_policy  # noqa: E402
from gpsexp.sampling import sample_controller, sample_policy, smooth_noise  # noqa: E402
from gpsexp.tasks import make_task  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iterations", type=int, default=1000)
    ap.add_argument("--rollouts", type=int, default=20)
    a = ap.parse_args()
    torch.set_num_threads(1)
    task = make_task(OmegaConf.to_container(compose(["task=walker"]), resolve=True)["task"])
    cond = task.conditions[0]
    ctrl = task.init_controller(cond)
    b = sample_controller(task, cond, ctrl, smooth_noise(np.random.default_rng(0), a.rollouts, task.T, task.dU))
    X = b.X[~task.fallen(b.X)]
    n, T, dU = len(X), task.T, task.dU
    print(f"{n} of {a.rollouts} demonstration rollouts upright")
    mu = np.clip(np.einsum("tij,ntj->nti", ctrl.K, X) + ctrl.k, task.action_low, task.action_high).reshape(-1, dU)
    prec = np.broadcast_to(np.linalg.inv(ctrl.cov), (n, T, dU, dU)).reshape(-1, dU, dU)
    t = np.broadcast_to(np.arange(T)[None, :, None] / T, (n, T, 1))
    fourier = [f(2 * np.pi * k * t) for k in (1, 2, 4, 8, 16) for f in (np.sin, np.cos)]
    inputs = {"state": task.observe(X), "state + t": np.concatenate([task.observe(X), t], 2),
              "state + Fourier(t)": np.concatenate([task.observe(X), *fourier], 2)}
    for name, obs in inputs.items():
        for hidden in (40, 200):
            O = obs.reshape(n * T, -1)
            pol = GaussianMLP(O.shape[1], dU, hidden=(hidden,), activation="softplus", init_std=1.0, seed=0)
            train_policy(pol, O, mu, prec, np.ones(len(O)), iterations=a.iterations)
            npol = pol.numpy_policy()
            err = np.sqrt(np.mean((npol.mean(O) - mu) ** 2))
            line = f"{name:20s} hidden {hidden:3d}: rms error {err:.3f} (rms action {np.sqrt((mu ** 2).mean()):.3f})"
            if name == "state":
                ev = sample_policy(task, cond, npol, np.zeros((1, T, dU)))
                fall = next((t for t in range(1, T + 1) if task.fallen(ev.X[:, :t])[0]), None)  # the task's own test
                line += f"; noise-free rollout {'stays up' if fall is None else 'falls at step %d' % (fall - 1)}"
            print(line, flush=True)


if __name__ == "__main__":
    main()
