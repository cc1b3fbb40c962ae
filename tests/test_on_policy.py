"""On-policy MDGPS (algo=mdgps algo.sample_on_policy=true): after its first iteration the policy,
with its own noise, collects the samples; they are the counted samples, the dynamics are fitted
on them and the S-step trains on their states. Checked with a policy of known action."""
import numpy as np
import pytest
import torch
from omegaconf import OmegaConf

from gpsexp.algos.gps import GPS
from gpsexp.algos.mdgps import MDGPS
from gpsexp.config import compose
from gpsexp.tasks import make_task

CONDS = "task.conditions=[{qpos:[0.3,0.4]},{qpos:[-0.2,0.9]}] task.test_conditions=[{qpos:[0.05,0.65]}]"


def _setup(*extra, algo="mdgps"):
    cfg = OmegaConf.to_container(compose(["task=reach2d", f"algo={algo}", "prior=gmm", *(["+preset=gps_dual"] if algo == "gps" else []),
                                          *CONDS.split(), *extra]),
                                 resolve=True)
    return make_task(cfg["task"]), cfg["algo"], cfg["prior"]


def _set_linear_policy(policy, W, b, std):
    """The policy's mean is W o + b exactly (identity normalization), its std ``std``."""
    with torch.no_grad():
        policy.layers[0].weight.copy_(torch.from_numpy(W))
        policy.layers[0].bias.copy_(torch.from_numpy(b))
        policy.obs_mean.zero_()
        policy.obs_scale.fill_(1.0)
        policy.normalized.fill_(1.0)
        policy.log_std.fill_(np.log(std))


def test_on_policy_samples_come_from_the_policy_and_are_the_counted_samples():
    task, algo, prior = _setup("algo.sample_on_policy=true", "algo.policy.hidden=[]", "algo.policy.clock=0")
    N = 3
    alg = MDGPS(task, algo, prior, N, np.random.default_rng(0))
    first = alg.iterate()  # iteration 0 samples the initial controllers (the policy is untrained)
    assert first.samples == N * len(task.conditions)
    rng = np.random.default_rng(5)
    W, b = rng.normal(size=(task.dU, task.dO)) * 0.3, rng.normal(size=task.dU) * 0.2
    _set_linear_policy(alg.policy, W, b, std=1e-9)
    seen, controller_calls = [], []
    for lt in alg.trajs:
        fit, sample = lt.fit, lt.sample
        lt.fit = lambda batch, fit=fit: (seen.append(batch), fit(batch))[1]
        lt.sample = lambda n, sample=sample: (controller_calls.append(n), sample(n))[1]
    trained = {}
    orig = alg.train_policy
    alg.train_policy = lambda batches, targets, first: (trained.update(X=[b.X for b in batches]),
                                                         orig(batches, targets, first))[1]
    log = alg.iterate()
    assert controller_calls == []  # no controller rollout was a sample
    assert log.samples == N * len(task.conditions)
    assert len(seen) == len(task.conditions)
    for batch in seen:
        assert batch.X.shape[0] == N
        want = np.einsum("uo,nto->ntu", W, task.observe(batch.X)) + b  # the known action at every visited state
        np.testing.assert_allclose(batch.U_cmd, want, atol=1e-7)
        assert np.ptp(batch.X[:, -1], axis=0).max() < 1e-6  # noise std 1e-9: the rollouts coincide
    for Xs, batch in zip(trained["X"], seen):  # the S-step trained on the policy's states
        np.testing.assert_array_equal(Xs, batch.X)


def test_off_policy_mdgps_samples_the_controllers():
    task, algo, prior = _setup("algo.policy.hidden=[]")
    alg = MDGPS(task, algo, prior, 3, np.random.default_rng(0))
    alg.iterate()
    calls = []
    for lt in alg.trajs:
        sample = lt.sample
        lt.sample = lambda n, sample=sample, **kw: (calls.append(n), sample(n, **kw))[1]
    alg.iterate()
    assert calls == [3, 3]


def test_on_policy_mdgps_learns_on_reach2d():
    task, algo, prior = _setup("algo.sample_on_policy=true")
    alg = MDGPS(task, algo, prior, 5, np.random.default_rng(0))
    logs = [alg.iterate() for _ in range(8)]
    first, last = logs[0].metrics["policy_target_distance"], logs[-1].metrics["policy_target_distance"]
    assert last < 0.5 * first
    assert np.isfinite(logs[-1].metrics["diag/policy_fit_r2"])


def test_sample_on_policy_with_gps_is_one_line():
    """algo=gps samples from its controllers (Algorithm 1): the key is MDGPS's, and the line says so."""
    from gpsexp.config import ConfigError, check_overrides

    with pytest.raises(ConfigError, match=r"^unknown config key 'algo.sample_on_policy' \(a key of algo=mdgps\)"):
        check_overrides(["task=reach2d", "algo=gps", "algo.sample_on_policy=true"])
