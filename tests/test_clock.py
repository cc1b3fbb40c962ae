"""The clocked network (algo.policy.clock, gpsexp/policy/clock.py): its features against a hand
computation, the wrapper's mean and act against the inner network on the concatenated inputs,
rollouts that hand the policy its step, the S-step's inputs, the checkpoint round trip, and bad
values."""
import numpy as np
import pytest
from omegaconf import OmegaConf

from gpsexp import cli
from gpsexp.algos.gps import GPS
from gpsexp.config import compose
from gpsexp.policy.clock import ClockedPolicy, clock_features, policy_inputs
from gpsexp.policy.mlp import GaussianMLP
from gpsexp.sampling import sample_policy
from gpsexp.tasks import make_task


def test_clock_features_by_hand():
    """t = 0: sin 0, cos 0 at every frequency; t = T/4: 2 pi t / T = pi/2 (sin 1, cos 0), and at the
    doubled frequency pi (sin 0, cos -1)."""
    F = clock_features([0, 25], 100, 2)
    np.testing.assert_allclose(F[0], [0.0, 1.0, 0.0, 1.0], atol=1e-15)
    np.testing.assert_allclose(F[1], [1.0, 0.0, 0.0, -1.0], atol=1e-15)
    assert clock_features([3, 4], 10, 0).shape == (2, 0)


def test_policy_inputs_append_the_features_of_each_step():
    O = np.arange(2 * 3 * 2, dtype=float).reshape(2, 3, 2)
    I = policy_inputs(O, [4, 5, 6], 8, 1)
    assert I.shape == (2, 3, 4)
    np.testing.assert_array_equal(I[..., :2], O)
    np.testing.assert_allclose(I[1, 2, 2:], [np.sin(2 * np.pi * 6 / 8), np.cos(2 * np.pi * 6 / 8)])
    assert policy_inputs(O, [0, 1, 2], 8, 0) is not None and policy_inputs(O, [0, 1, 2], 8, 0).shape == O.shape
    with pytest.raises(ValueError, match="3 steps of observations, 2 steps given"):
        policy_inputs(O, [0, 1], 8, 1)


def test_clocked_policy_is_the_inner_network_on_the_concatenated_inputs():
    net = GaussianMLP(3 + 4, 2, hidden=(5,), seed=0, clock=2, horizon=6)
    pol = net.numpy_policy()
    assert isinstance(pol, ClockedPolicy) and pol.dO == 3 and pol.dU == 2
    inner = net._numpy()
    O = np.random.default_rng(0).standard_normal((4, 6, 3))
    F = clock_features(np.arange(6), 6, 2)
    want = inner.mean(np.concatenate([O, np.broadcast_to(F, (4, 6, 4))], axis=-1))
    np.testing.assert_allclose(pol.mean(O), want, rtol=1e-13)
    xi = np.array([0.3, -1.0])
    for t in (0, 2, 5):  # each step with its own features
        np.testing.assert_allclose(pol.act_at(t, O[1, t], xi), inner.act(np.concatenate([O[1, t], F[t]]), xi),
                                   rtol=1e-13)
    np.testing.assert_allclose(pol.act_at(2, O[1, 2], None), pol.mean(O)[1, 2], rtol=1e-12)  # act = mean, in a rollout
    with pytest.raises(ValueError, match="time axis of its horizon 6"):
        pol.mean(O[:, :4])
    with pytest.raises(TypeError, match="act_at"):
        pol.act(O[0, 0], xi)
    # its config rebuilds it (the checkpoint), and a stationary network's config is unchanged
    assert net.config() == {"dO": 7, "dU": 2, "hidden": [5], "activation": "softplus", "clock": 2, "horizon": 6}
    again = GaussianMLP(**net.config()).load_arrays(net.to_arrays()).numpy_policy()
    np.testing.assert_array_equal(again.mean(O), pol.mean(O))
    assert "clock" not in GaussianMLP(3, 2, seed=0).config()


def test_rollouts_hand_a_timed_policy_its_step():
    cfg = OmegaConf.to_container(compose(["task=reach2d"]), resolve=True)
    task = make_task(cfg["task"])

    class Recorder:
        timed = True

        def __init__(self):
            self.steps = []

        def act_at(self, t, obs, xi):
            self.steps.append(t)
            return np.zeros(task.dU)

    rec = Recorder()
    sample_policy(task, task.conditions[0], rec, np.zeros((1, task.T, task.dU)))
    assert rec.steps == list(range(task.T))


def _gps(*extra):
    conds = "task.conditions=[{qpos:[0.3,0.4]},{qpos:[-0.2,0.9]}]"
    cfg = OmegaConf.to_container(compose(["task=reach2d", "algo=gps", "prior=gmm", "+preset=gps_dual", conds, *extra]), resolve=True)
    return make_task(cfg["task"]), cfg["algo"], cfg["prior"]


def test_gps_with_a_clock_trains_on_the_features_of_each_step_and_its_checkpoint_acts_the_same(monkeypatch):
    """algo.policy.clock=2: the network has dO + 4 inputs; the S-step's inputs end with the clock
    features of their steps (also for the earlier iterations' states at every augment_stride-th
    step); the checkpoint's policy (gpsexp-eval's load_policy) rolls out as the algorithm's does."""
    from gpsexp.evaluate import load_policy
    import gpsexp.policy as policy_mod

    task, algo, prior = _gps("algo.policy.clock=2", "algo.augment_iterations=1", "algo.augment_stride=2")
    alg = GPS(task, algo, prior, 3, np.random.default_rng(0))
    logs = [alg.iterate() for _ in range(2)]
    assert alg.policy.dO == task.dO + 4 and alg.policy.config()["horizon"] == task.T
    got = {}
    real = policy_mod.train_policy
    monkeypatch.setattr(policy_mod, "train_policy",
                        lambda pol, obs, mu, prec, wt, **kw: got.update(obs=obs) or real(pol, obs, mu, prec, wt, **kw))
    batches = [lt.sample(3) for lt in alg.trajs]
    alg.train_policy(batches, [lt.ctrl for lt in alg.trajs], first=False)
    T = task.T
    F = clock_features(np.arange(T), T, 2)
    obs = got["obs"]
    np.testing.assert_allclose(obs[: 3 * T, -4:], np.tile(F, (3, 1)), rtol=1e-12)  # this iteration's samples
    np.testing.assert_allclose(obs[3 * T: 3 * T + len(range(0, T, 2)), -4:], F[0::2], rtol=1e-12)  # earlier ones
    np.testing.assert_allclose(obs[:T, :task.dO], task.observe(batches[0].X[0]), rtol=1e-12)
    pol = load_policy(alg.snapshot())
    assert isinstance(pol, ClockedPolicy)
    zeros = np.zeros((1, T, task.dU))
    a = sample_policy(task, task.conditions[0], pol, zeros)
    b = sample_policy(task, task.conditions[0], alg.run_policy().numpy_policy(), zeros)
    np.testing.assert_array_equal(a.X, b.X)
    assert np.isfinite(logs[-1].metrics["policy_target_distance"])


@pytest.mark.parametrize("override, expected", [
    ("algo.policy.clock=-1", r"algo.policy.clock=-1 is not allowed: use an integer >= 0"),
    ("algo.policy.clock=abc", r"algo.policy.clock='abc' is not allowed"),
])
def test_bad_clock_values_one_line(override, expected, capsys, tmp_path):
    import re

    with pytest.raises(SystemExit) as exc:
        cli.main(["task=reach2d", "algo=gps", override, f"output_root={tmp_path}"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and re.search(expected, err), err


def test_a_baselines_network_refuses_the_clock():
    from gpsexp.algos.weighted import RWR

    cfg = OmegaConf.to_container(compose(["task=reach2d", "algo=rwr_nn", "prior=none", "algo.network.clock=1"]),
                                 resolve=True)
    with pytest.raises(ValueError, match=r"algo.network.clock=1: a clocked network is for algo=gps and algo=mdgps"):
        RWR(make_task(cfg["task"]), cfg["algo"], cfg["prior"], 5, np.random.default_rng(0))


@pytest.mark.parametrize("overrides, clock", [
    (["algo=mdgps"], 4),                                   # MDGPS's default: the clock as input
    (["+preset=mdgps_onpolicy"], 4),
    (["+preset=mdgps_blind_peg"], 0),                      # the reference's blind peg: stationary
    (["algo=gps"], 4),                                     # GPS's default too
    (["+preset=gps_dual"], 4),
    (["+preset=gps_gmm5_defaults"], 4),
    (["+preset=gps_paper"], 0),                            # the paper's GPS: stationary
    (["+preset=gps_gmm5"], 0),
    (["+preset=gps_none"], 0),
    (["+preset=gps_gains"], 0),                            # the mechanisms as measured
    (["+preset=gps_badmm"], 0),
    (["algo=mdgps", "algo.policy.clock=0"], 0),
])
def test_the_clock_defaults_per_algorithm(overrides, clock):
    cfg = compose(["task=peg2d", *overrides])
    assert cfg.algo.policy.clock == clock
