"""gpsexp.policy: the Gaussian MLP, the Appendix A objective and its LBFGS fit, the linearization.

Truths: direct evaluations of the definitions, finite differences (gradcheck), Monte-Carlo KL
and scipy's Gaussian entropy, known linear-Gaussian controllers (recovered by training and by
the linearization), the closed-form optimal variance, and a bit-exact checkpoint round trip.
"""
from __future__ import annotations

import copy
import pickle

import numpy as np
import pytest
import torch
from scipy import stats

from gpsexp.dynamics import GMMPrior
from gpsexp.policy import (
    GaussianMLP,
    PolicyPrior,
    linearize_policy,
    optimal_variance,
    policy_objective,
    train_policy,
)


def _spd(rng, n, scale=1.0):
    A = rng.normal(size=(n, n))
    return scale * (A @ A.T / n + 0.5 * np.eye(n))


def _set_linear(pol: GaussianMLP, W, b, log_std=None):
    with torch.no_grad():
        pol.layers[0].weight.copy_(torch.from_numpy(W))
        pol.layers[0].bias.copy_(torch.from_numpy(b))
        if log_std is not None:
            pol.log_std.copy_(torch.from_numpy(log_std))


# ---------------------------------------------------------------------------------- the module
@pytest.mark.parametrize("hidden", [(), (16,), (12, 7)])
@pytest.mark.parametrize("activation", ["softplus", "relu", "tanh"])
def test_numpy_policy_equals_torch_forward(hidden, activation):
    rng = np.random.default_rng(0)
    pol = GaussianMLP(5, 3, hidden, activation, init_std=0.4, seed=1)
    obs = rng.normal(size=(40, 5)) * np.array([1, 10, 0.1, 3, 1]) + 2
    pol.set_normalization(obs[:20])
    with torch.no_grad():
        pol.log_std.copy_(torch.tensor([0.1, -0.3, 0.5], dtype=torch.float64))
    ref = pol(torch.from_numpy(obs)).detach().numpy()
    npol = pol.numpy_policy()
    scale = np.abs(ref).max()
    np.testing.assert_allclose(npol.mean(obs), ref, rtol=0, atol=1e-13 * scale)
    np.testing.assert_allclose(npol.mean(obs.reshape(4, 10, 5)), ref.reshape(4, 10, 3), rtol=0, atol=1e-13 * scale)
    std = np.exp([0.1, -0.3, 0.5])
    np.testing.assert_allclose(npol.std, std, rtol=1e-15)
    np.testing.assert_allclose(npol.cov, pol.cov().detach().numpy(), rtol=1e-15)
    for i in range(5):
        xi = rng.normal(size=3)
        np.testing.assert_allclose(npol.act(obs[i], xi), ref[i] + std * xi, rtol=0, atol=1e-13 * scale)
        np.testing.assert_allclose(npol.act(obs[i]), ref[i], rtol=0, atol=1e-13 * scale)
    u1, u2 = npol.act(obs[0]), npol.act(obs[1])
    assert not np.shares_memory(u1, u2)  # a fresh array per call, buffers are internal
    clone = pickle.loads(pickle.dumps(npol))  # e.g. sent to a worker process: buffers rebuilt
    xi = rng.normal(size=3)
    np.testing.assert_array_equal(clone.act(obs[7], xi), npol.act(obs[7], xi))
    np.testing.assert_array_equal(clone.act(obs[8]), npol.act(obs[8]))


def test_softplus_is_exact_log1p_exp():
    """The hidden nonlinearity is a = log(1 + exp(z)) to round-off, also where torch's default
    threshold (20) would switch to a = z."""
    pol = GaussianMLP(1, 1, (1,), seed=0)
    z = torch.tensor([-30.0, -1.0, 0.0, 2.0, 19.0, 21.0, 30.0, 45.0], dtype=torch.float64)
    with torch.no_grad():
        pol.layers[0].weight.fill_(1.0)
        pol.layers[1].weight.fill_(1.0)
    a = pol(z[:, None])[:, 0].detach().numpy()
    np.testing.assert_allclose(a, np.logaddexp(0.0, z.numpy()), rtol=1e-15, atol=0)
    assert a[5] - 21.0 == pytest.approx(np.exp(-21.0), rel=1e-6)
    # its derivative is the logistic function 1 / (1 + exp(-z)), also beyond the threshold (1),
    # in float64 and in a float32 copy (the training dtype)
    for dtype, rtol in ((torch.float64, 1e-15), (torch.float32, 1e-6)):
        zz = z.clone().to(dtype).requires_grad_(True)
        net = pol if dtype == torch.float64 else copy.deepcopy(pol).to(dtype)
        net(zz[:, None]).sum().backward()
        expit = 1.0 / (1.0 + np.exp(-z.numpy()))
        np.testing.assert_allclose(zz.grad.numpy(), expit, rtol=rtol, atol=0)
        assert zz.grad[-1] == 1.0


def test_seeded_init_is_reproducible_and_leaves_the_global_rng_alone():
    torch.manual_seed(0)
    expected = torch.rand(3)
    torch.manual_seed(0)
    a = GaussianMLP(5, 2, (7,), seed=3)
    assert torch.equal(torch.rand(3), expected)
    b = GaussianMLP(5, 2, (7,), seed=3)
    for k, v in a.to_arrays().items():
        assert np.array_equal(v, b.to_arrays()[k]), k
    assert not np.array_equal(a.to_arrays()["layers.0.weight"], GaussianMLP(5, 2, (7,), seed=4).to_arrays()["layers.0.weight"])
    assert np.array_equal(a.to_arrays()["log_std"], np.zeros(2))  # init_std = 1


def test_normalization_from_data():
    rng = np.random.default_rng(1)
    obs = rng.normal(size=(100, 3)) * [2.0, 0.5, 0.0] + [1.0, -3.0, 7.0]
    pol = GaussianMLP(3, 1, ())
    assert not pol.is_normalized
    pol.set_normalization(obs)
    assert pol.is_normalized
    np.testing.assert_allclose(pol.obs_mean.numpy(), obs.mean(0))
    np.testing.assert_allclose(pol.obs_scale.numpy(), [1 / obs[:, 0].std(), 1 / obs[:, 1].std(), 1e3])
    z = pol.normalize(torch.from_numpy(obs)).numpy()
    np.testing.assert_allclose(z[:, :2].mean(0), 0, atol=1e-12)
    np.testing.assert_allclose(z[:, :2].std(0), 1, rtol=1e-12)


def test_arrays_round_trip_is_bit_exact(tmp_path):
    rng = np.random.default_rng(2)
    pol = GaussianMLP(4, 2, (8, 3), "tanh", init_std=0.3, seed=5)
    pol.set_normalization(rng.normal(size=(10, 4)))
    arrays = pol.to_arrays()
    assert all(isinstance(v, np.ndarray) and v.dtype == np.float64 for v in arrays.values())
    np.savez(tmp_path / "p.npz", **arrays)
    with np.load(tmp_path / "p.npz", allow_pickle=False) as f:
        loaded = {k: f[k] for k in f.files}
    back = GaussianMLP.from_arrays(loaded, **pol.config())
    assert back.config() == pol.config() == {"dO": 4, "dU": 2, "hidden": [8, 3], "activation": "tanh"}
    for k, v in back.to_arrays().items():
        assert np.array_equal(v, arrays[k]), k
    x = torch.from_numpy(rng.normal(size=(6, 4)))
    assert torch.equal(back(x), pol(x))
    assert back.is_normalized
    # shapes are inferred when the config is omitted (activation defaults to softplus)
    assert GaussianMLP.from_arrays(loaded).config()["hidden"] == [8, 3]
    with pytest.raises(ValueError, match="hidden"):
        GaussianMLP.from_arrays(loaded, hidden=[8])


@pytest.mark.slow
def test_mlflow_pt2_round_trip(tmp_path):
    """mlflow.pytorch's default pt2 format (torch.export): save and reload the module and compute
    the mean with the loaded graph alone. log_model calls the same save_model; pip_requirements
    skips MLflow's (slow) requirement inference."""
    import mlflow.pytorch

    rng = np.random.default_rng(3)
    pol = GaussianMLP(6, 2, (10,), seed=0)
    pol.set_normalization(rng.normal(size=(20, 6)) * 3)
    path = tmp_path / "policy"
    mlflow.pytorch.save_model(pol, str(path), input_example=np.zeros((2, 6)), pip_requirements=["torch"])
    loaded = mlflow.pytorch.load_model(str(path))
    assert not isinstance(loaded, GaussianMLP)
    for B in (1, 5):  # an example batch of 2 exports a dynamic batch dimension
        x = torch.from_numpy(rng.normal(size=(B, 6)))
        np.testing.assert_array_equal(loaded(x).detach().numpy(), pol(x).detach().numpy())


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"dO": 0, "dU": 2}, r"dO: must be an integer >= 1, got 0"),
        ({"dO": 3, "dU": 1.5}, r"dU: must be an integer >= 1"),
        ({"dO": 3, "dU": 2, "hidden": (40, 0)}, r"hidden: widths must be positive integers"),
        ({"dO": 3, "dU": 2, "hidden": "x"}, r"hidden: widths must be positive integers"),
        ({"dO": 3, "dU": 2, "activation": "sigmoid"}, r"activation: must be one of \('softplus', 'relu', 'tanh'\), got 'sigmoid'"),
        ({"dO": 3, "dU": 2, "init_std": 0.0}, r"init_std: must be a finite number > 0, got 0.0"),
        ({"dO": 3, "dU": 2, "init_std": float("nan")}, r"init_std: must be a finite number > 0"),
    ],
)
def test_mlp_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        GaussianMLP(**kwargs)


def test_mlp_bad_observations():
    pol = GaussianMLP(3, 1)
    with pytest.raises(ValueError, match=r"obs: expected shape \(M, 3\)"):
        pol.set_normalization(np.zeros((5, 2)))
    with pytest.raises(ValueError, match="obs: non-finite"):
        pol.set_normalization(np.full((5, 3), np.nan))
    with pytest.raises(ValueError, match=r"obs: expected shape \(\.\.\., 3\)"):
        pol.numpy_policy().mean(np.zeros((2, 4)))


# ---------------------------------------------------------------------------------- objective
def _val(t: torch.Tensor) -> float:
    return float(t.detach())


def _objective_by_definition(pol, obs, mu, prec, w, ent_reg):
    """1/W sum_i w_i [1/2 (tr(S P_i) - log|S| + d^T P_i d) + ent_reg 1/2 log|2 pi e S|] in numpy."""
    m = pol.numpy_policy()
    S = m.cov
    d = mu - m.mean(obs)
    _, logdetS = np.linalg.slogdet(S)
    H = 0.5 * np.linalg.slogdet(2 * np.pi * np.e * S)[1]
    terms = [0.5 * (np.trace(S @ P) - logdetS + di @ P @ di) + ent_reg * H for di, P in zip(d, prec)]
    return float(np.dot(w, terms) / w.sum())


def _problem(rng, M=7, dO=3, dU=2):
    obs = rng.normal(size=(M, dO))
    mu = rng.normal(size=(M, dU))
    prec = np.stack([_spd(rng, dU) for _ in range(M)])
    w = rng.uniform(0.1, 2.0, size=M)
    return obs, mu, prec, w


def test_objective_equals_its_definition_and_is_weight_scale_free():
    rng = np.random.default_rng(4)
    obs, mu, prec, w = _problem(rng)
    pol = GaussianMLP(3, 2, (5,), init_std=0.7, seed=3)
    pol.set_normalization(obs)
    for ent_reg in (0.0, 0.4):
        val = _val(policy_objective(pol, obs, mu, prec, w, ent_reg=ent_reg))
        assert val == pytest.approx(_objective_by_definition(pol, obs, mu, prec, w, ent_reg), rel=1e-12)
        assert _val(policy_objective(pol, obs, mu, prec, 1e3 * w, ent_reg=ent_reg)) == pytest.approx(val, rel=1e-12)
    # torch tensors are accepted as well
    t = [torch.from_numpy(a) for a in (obs, mu, prec, w)]
    assert _val(policy_objective(pol, *t)) == pytest.approx(_val(policy_objective(pol, obs, mu, prec, w)), rel=1e-14)


def test_objective_gradient_matches_finite_differences():
    rng = np.random.default_rng(5)
    obs, mu, prec, w = _problem(rng, M=6)
    pol = GaussianMLP(3, 2, (4,), init_std=0.8, seed=2)
    pol.set_normalization(obs)
    names = [n for n, _ in pol.named_parameters()]
    buffers = dict(pol.named_buffers())
    params = tuple(p.detach().clone().requires_grad_(True) for p in pol.parameters())

    def f(*ps):
        pol_ = dict(zip(names, ps))
        with torch.nn.utils.stateless._reparametrize_module(pol, {**pol_, **buffers}):
            return policy_objective(pol, obs, mu, prec, w, ent_reg=0.3)

    assert torch.autograd.gradcheck(f, params, eps=1e-6, atol=1e-7, rtol=1e-6)


def test_kl_terms_against_monte_carlo():
    """objective - 1/2 (dU + log|P|) = KL(pi || N(mu, P^-1)) (one point), against the average of
    log pi(u) - log p(u) over u ~ pi; the entropy term against scipy's Gaussian entropy."""
    rng = np.random.default_rng(6)
    dU = 3
    pol = GaussianMLP(2, dU, (), seed=0)
    _set_linear(pol, rng.normal(size=(dU, 2)), rng.normal(size=dU), np.log([0.5, 1.3, 0.8]))
    obs = rng.normal(size=(1, 2))
    mu = rng.normal(size=(1, dU))
    P = _spd(rng, dU, 2.0)[None]
    m = pol.numpy_policy()
    mean_pi, S = m.mean(obs)[0], m.cov
    kl = _val(policy_objective(pol, obs, mu, P, np.ones(1))) - 0.5 * (dU + np.linalg.slogdet(P[0])[1])
    u = rng.multivariate_normal(mean_pi, S, size=400_000)
    r = stats.multivariate_normal(mean_pi, S).logpdf(u) - stats.multivariate_normal(mu[0], np.linalg.inv(P[0])).logpdf(u)
    se = r.std() / np.sqrt(len(r))
    assert abs(kl - r.mean()) < 4 * se, (kl, r.mean(), se)
    assert kl > 0.1  # a non-trivial KL, well above the Monte-Carlo error
    ent = _val(policy_objective(pol, obs, mu, P, np.ones(1), ent_reg=0.5)) - _val(
        policy_objective(pol, obs, mu, P, np.ones(1)))
    assert ent == pytest.approx(0.5 * stats.multivariate_normal(mean_pi, S).entropy(), rel=1e-12)


@pytest.mark.parametrize(
    "change, match",
    [
        (lambda a: {**a, "prec": -a["prec"]}, r"prec: not positive definite at point"),
        (lambda a: {**a, "prec": a["prec"] + np.array([[0, 1.0], [0, 0]])}, r"prec: not symmetric"),
        (lambda a: {**a, "weight": -a["weight"]}, r"weight: must be >= 0"),
        (lambda a: {**a, "weight": 0 * a["weight"]}, r"weight: the sum of the weights must be > 0"),
        (lambda a: {**a, "mu": a["mu"][:, :1]}, r"mu: expected shape \(7, 2\)"),
        (lambda a: {**a, "obs": a["obs"][:, :2]}, r"obs: expected shape \(M, 3\) for this policy"),
        (lambda a: {**a, "weight": a["weight"][:3]}, r"weight: expected shape \(7,\)"),
        (lambda a: {**a, "mu": np.full_like(a["mu"], np.inf)}, r"mu: non-finite value at index \(0, 0\)"),
        (lambda a: {**a, "ent_reg": 1.0}, r"ent_reg: must be in \[0, 1\)"),
        (lambda a: {**a, "ent_reg": -0.1}, r"ent_reg: must be in \[0, 1\)"),
    ],
)
def test_objective_bad_input(change, match):
    rng = np.random.default_rng(7)
    obs, mu, prec, w = _problem(rng)
    args = change({"obs": obs, "mu": mu, "prec": prec, "weight": w})
    with pytest.raises(ValueError, match=match):
        policy_objective(GaussianMLP(3, 2, ()), **args)


# ---------------------------------------------------------------------------------- training
def _linear_gaussian_data(rng, M=600, dX=4, dU=2, C=None):
    K = rng.normal(size=(dU, dX))
    k = rng.normal(size=dU)
    C = np.diag(rng.uniform(0.05, 0.5, size=dU)) if C is None else C
    X = rng.normal(size=(M, dX)) * rng.uniform(0.5, 3.0, size=dX) + rng.normal(size=dX)
    mu = X @ K.T + k
    P = np.broadcast_to(np.linalg.inv(C), (M, dU, dU))
    return X, mu, P, K, k, C


def test_training_recovers_linear_gaussian_controller_linear_policy():
    rng = np.random.default_rng(8)
    X, mu, P, K, k, C = _linear_gaussian_data(rng)
    w = rng.uniform(0.5, 1.5, size=len(X))
    pol = GaussianMLP(4, 2, (), seed=0)
    # float64: this checks that LBFGS reaches the exact optimum (float32 stops at its round-off)
    info = train_policy(pol, X, mu, P, w, iterations=200, tolerance=1e-12, closed_form_std=False,
                        train_dtype="float64")
    assert pol.is_normalized  # set from the data
    assert info["loss_after"] < info["loss_before"]
    assert 0 < info["iterations"] <= 200 and info["evaluations"] >= info["iterations"]
    m = pol.numpy_policy()
    Xt = rng.normal(size=(50, 4)) * 2
    np.testing.assert_allclose(m.mean(Xt), Xt @ K.T + k, rtol=0, atol=1e-6)
    np.testing.assert_allclose(m.std ** 2, np.diag(C), rtol=1e-7)
    # at the optimum the objective is the constant of the KL: 1/2 (dU + log|P|) (KL = 0)
    assert info["loss_after"] == pytest.approx(0.5 * (2 + np.linalg.slogdet(P[0])[1]), rel=1e-9)


def test_training_recovers_linear_controller_with_hidden_layer():
    rng = np.random.default_rng(9)
    X, mu, P, K, k, C = _linear_gaussian_data(rng, M=800)
    pol = GaussianMLP(4, 2, (20,), seed=1)
    train_policy(pol, X, mu, P, np.ones(len(X)), iterations=400, tolerance=1e-12)
    m = pol.numpy_policy()
    err = m.mean(X) - mu
    assert np.sqrt((err ** 2).mean()) < 0.01 * mu.std()  # a softplus net fits a linear map closely
    np.testing.assert_allclose(m.std ** 2, np.diag(C), rtol=1e-6)  # variance separates: exact


def test_float32_training_matches_float64_and_keeps_a_float64_policy():
    """train_dtype="float32" (the default) trains a float32 copy and copies its weights back: the
    policy stays float64 (its weights float32 values), its objective is the float64 run's to
    float32 precision, and the float64 objective still falls."""
    rng = np.random.default_rng(21)
    X, mu, P, K, k, C = _linear_gaussian_data(rng, M=3000)
    mu = np.tanh(mu)  # a nonlinear target, so the hidden layer is used
    w = rng.uniform(0.5, 1.5, size=len(X))
    res = {}
    for dt in ("float64", "float32"):
        pol = GaussianMLP(4, 2, (16,), seed=3)
        info = train_policy(pol, X, mu, P, w, iterations=60, tolerance=1e-9, train_dtype=dt)
        assert all(p.dtype == torch.float64 for p in pol.parameters())
        assert info["loss_after"] < info["loss_before"]
        res[dt] = (pol, info)
    p32, i32 = res["float32"]
    for p in p32.layers.parameters():  # float32 values, copied back without rounding (log_std:
        assert torch.equal(p, p.float().double())  # the float64 closed form)
    assert i32["loss_after"] == pytest.approx(res["float64"][1]["loss_after"], rel=1e-3)
    np.testing.assert_allclose(p32.numpy_policy().std ** 2, np.diag(C), rtol=1e-12)  # closed form, float64
    # the float32 fit is as good a fit: rms error of the mean against the float64 one
    e32 = p32.numpy_policy().mean(X) - mu
    e64 = res["float64"][0].numpy_policy().mean(X) - mu
    assert np.sqrt((e32 ** 2).mean()) < 1.1 * np.sqrt((e64 ** 2).mean()) + 1e-4


def test_optimal_variance_with_full_covariance_and_entropy_penalty():
    """Closed form (train.py): sigma_j^2 = (1 - ent_reg) / Pbar_jj, Pbar the weighted mean of the
    precisions; here with two groups of points of different (non-diagonal) C and weights."""
    rng = np.random.default_rng(10)
    dU, ent_reg = 3, 0.3
    X, mu, P1, K, k, _ = _linear_gaussian_data(rng, M=400, dU=dU, C=_spd(rng, 3, 0.2))
    P = P1.copy()
    P[200:] = np.linalg.inv(_spd(rng, 3, 0.5))
    w = np.where(np.arange(400) < 200, 1.0, 3.0)
    pol = GaussianMLP(4, dU, (), seed=0)
    train_policy(pol, X, mu, P, w, ent_reg=ent_reg, iterations=300, tolerance=1e-12)
    m = pol.numpy_policy()
    pbar = (np.diagonal(P1[0]) * 1.0 + np.diagonal(P[-1]) * 3.0) / 4.0
    np.testing.assert_allclose(m.std ** 2, (1 - ent_reg) / pbar, rtol=1e-7)
    np.testing.assert_allclose(optimal_variance(P, w, ent_reg), (1 - ent_reg) / pbar, rtol=1e-12)
    np.testing.assert_allclose(m.mean(X), mu, atol=1e-6)  # the mean is unaffected by ent_reg
    # and the penalty shrinks the variance by exactly (1 - ent_reg) against ent_reg = 0
    pol0 = GaussianMLP(4, dU, (), seed=0)
    train_policy(pol0, X, mu, P, w, iterations=300, tolerance=1e-12)
    np.testing.assert_allclose(m.std ** 2 / pol0.numpy_policy().std ** 2, 1 - ent_reg, rtol=1e-6)


def test_training_minibatches_recover_linear_controller():
    rng = np.random.default_rng(11)
    X, mu, P, K, k, C = _linear_gaussian_data(rng, M=500)
    pol = GaussianMLP(4, 2, (), seed=0)
    info = train_policy(pol, X, mu, P, np.ones(500), iterations=300, batch_size=200, tolerance=1e-12)
    assert info["iterations"] <= 3 * 100
    np.testing.assert_allclose(pol.numpy_policy().mean(X), mu, atol=1e-5)
    np.testing.assert_allclose(pol.numpy_policy().std ** 2, np.diag(C), rtol=1e-5)


def test_training_keeps_existing_normalization_and_bad_arguments():
    rng = np.random.default_rng(12)
    X, mu, P, *_ = _linear_gaussian_data(rng, M=50)
    pol = GaussianMLP(4, 2, ())
    pol.set_normalization(X[:10])
    mean0 = pol.obs_mean.clone()
    train_policy(pol, X, mu, P, np.ones(50), iterations=2)
    assert torch.equal(pol.obs_mean, mean0)
    for kwargs, match in (
        ({"iterations": 0}, r"iterations=0 is not allowed: use an integer >= 1"),
        ({"history": 2.5}, r"history=2.5 is not allowed: use an integer >= 1"),
        ({"batch_size": 0}, r"batch_size=0 is not allowed: use null or an integer >= 1"),
        ({"tolerance": -1.0}, r"tolerance=-1.0 is not allowed: use a number >= 0"),
        ({"ent_reg": 2.0}, r"ent_reg: must be in \[0, 1\)"),
        ({"train_dtype": "float16"}, r"train_dtype='float16' is not allowed: use one of float32, float64"),
    ):
        with pytest.raises(ValueError, match=match):
            train_policy(pol, X, mu, P, np.ones(50), **kwargs)
    with pytest.raises(ValueError, match="policy: expected a GaussianMLP"):
        train_policy(lambda o: o, X, mu, P, np.ones(50))


@pytest.mark.parametrize("optimizer", ["lbfgs", "adam"])
def test_both_optimizers_reach_the_closed_form_optimum_on_a_realizable_toy(optimizer):
    """A linear policy class contains the linear-Gaussian controller: the optimum of Appendix A's
    objective is its mean exactly, and sigma_j^2 = 1 / Pbar_jj (closed form), for two groups of
    points with different precisions and weights 1 and 3."""
    rng = np.random.default_rng(21)
    X, mu, P1, K, k, _ = _linear_gaussian_data(rng, M=400, C=_spd(rng, 2, 0.2))
    P = P1.copy()
    P[200:] = np.linalg.inv(_spd(rng, 2, 0.5))
    w = np.where(np.arange(400) < 200, 1.0, 3.0)
    pol = GaussianMLP(4, 2, (), seed=0)
    if optimizer == "lbfgs":
        train_policy(pol, X, mu, P, w, iterations=300, tolerance=1e-12, train_dtype="float64")
        atol = 1e-6
    else:  # minibatch noise vanishes at the optimum (the toy is realizable): Adam converges to it
        train_policy(pol, X, mu, P, w, iterations=6000, optimizer="adam", lr=3e-3, batch_size=50,
                     train_dtype="float64")
        atol = 2e-3
    m = pol.numpy_policy()
    Xt = rng.normal(size=(50, 4))
    np.testing.assert_allclose(m.mean(Xt), Xt @ K.T + k, atol=atol * 5)
    np.testing.assert_allclose(m.mean(X), mu, atol=atol)
    pbar = (np.diagonal(P1[0]) * 1.0 + np.diagonal(P[-1]) * 3.0) / 4.0
    np.testing.assert_allclose(m.std ** 2, 1.0 / pbar, rtol=1e-9)


def test_adam_fits_a_nonlinear_target_and_weight_decay_shrinks_the_weights():
    rng = np.random.default_rng(22)
    X = rng.normal(size=(2000, 3))
    mu = np.stack([np.sin(2 * X[:, 0]) + X[:, 1] ** 2, np.tanh(X[:, 2] - X[:, 0])], axis=1)
    P = np.broadcast_to(np.eye(2) * 10, (2000, 2, 2))
    out = {}
    for name, kw in (("lbfgs", dict(iterations=500)), ("adam", dict(iterations=4000, optimizer="adam", lr=3e-3)),
                     ("adam_wd", dict(iterations=4000, optimizer="adam", lr=3e-3, weight_decay=0.5))):
        pol = GaussianMLP(3, 2, (64,), activation="relu", seed=1)
        info = train_policy(pol, X, mu, P, np.ones(2000), **kw)
        out[name] = (info["loss_before"], info["loss_after"],
                     sum(float((l.weight.detach() ** 2).sum()) for l in pol.layers))
    const = 0.5 * (2 + np.log(100.0))  # the objective at a perfect fit (KL = 0)
    for name in ("lbfgs", "adam"):  # both remove almost all of the initial misfit
        assert out[name][1] - const < 0.05 * (out[name][0] - const), name
    assert out["adam_wd"][2] < 0.7 * out["adam"][2]


def test_normalization_refit_keeps_the_function_and_follows_the_data():
    rng = np.random.default_rng(23)
    pol = GaussianMLP(5, 2, (16, 8), seed=3)
    O1 = rng.normal(size=(100, 5)) * 2 + 1
    pol.set_normalization(O1)
    O2 = rng.normal(size=(100, 5)) * [50, 1, 0.01, 3, 7] + [40, -3, 0, 2, -9]  # states far from O1's
    x = torch.from_numpy(rng.normal(size=(30, 5)) * 20)
    before = pol(x).detach().numpy()
    pol.refit_normalization(O2)
    np.testing.assert_allclose(pol(x).detach().numpy(), before, rtol=0, atol=1e-10)
    np.testing.assert_allclose(pol.obs_mean.numpy(), O2.mean(axis=0), rtol=1e-12)
    np.testing.assert_allclose(pol.obs_scale.numpy(), 1 / np.maximum(O2.std(axis=0), 1e-3), rtol=1e-12)
    # train_policy refits it when asked, before loss_before: the objective of the unchanged function
    X, mu, P, *_ = _linear_gaussian_data(rng, M=50, dX=5)
    pol2 = GaussianMLP(5, 2, (4,), seed=0)
    pol2.set_normalization(O1)
    want = float(policy_objective(copy.deepcopy(pol2), X, mu, P, np.ones(50)).detach())
    info = train_policy(pol2, X, mu, P, np.ones(50), iterations=1, refit_normalization=True)
    np.testing.assert_allclose(pol2.obs_mean.numpy(), X.mean(axis=0), rtol=1e-12)
    assert info["loss_before"] == pytest.approx(want, rel=1e-10)


def test_optimizer_bad_values_are_one_line():
    rng = np.random.default_rng(24)
    X, mu, P, *_ = _linear_gaussian_data(rng, M=20)
    pol = GaussianMLP(4, 2, ())
    for kwargs, match in (({"optimizer": "sgd"}, "optimizer='sgd' is not allowed: use one of lbfgs, adam"),
                          ({"optimizer": "adam", "lr": 0.0}, r"lr=0.0 is not allowed: use a number > 0"),
                          ({"optimizer": "adam", "weight_decay": -1.0}, "weight_decay=-1.0 is not allowed"),
                          ({"optimizer": "adam", "batch_size": 21}, "batch_size=21 is above the 20 training points")):
        with pytest.raises(ValueError, match=match):
            train_policy(pol, X, mu, P, np.ones(20), **kwargs)


# ---------------------------------------------------------------------------------- linearization
def _time_varying_linear(rng, N, T=6, dX=3, dU=2):
    K = rng.normal(size=(T, dU, dX))
    k = rng.normal(size=(T, dU))
    X = rng.normal(size=(N, T, dX)) + np.linspace(0, 2, T)[None, :, None]
    U = np.einsum("tux,ntx->ntu", K, X) + k
    return X, U, K, k


def test_linearization_recovers_linear_policy_and_adds_its_noise():
    rng = np.random.default_rng(13)
    X, U, K, k = _time_varying_linear(rng, N=8)
    pol_cov = _spd(rng, 2, 0.1)
    lin = linearize_policy(X, U, pol_cov, regularization=0.0)
    np.testing.assert_allclose(lin.K, K, atol=1e-10)
    np.testing.assert_allclose(lin.k, k, atol=1e-10)
    np.testing.assert_allclose(lin.cov, np.broadcast_to(pol_cov, (6, 2, 2)), atol=1e-10)
    reg = linearize_policy(X, U, pol_cov)  # the default ridge 1e-6 only perturbs slightly
    np.testing.assert_allclose(reg.K, K, atol=1e-4)


def test_linearization_is_in_the_state_not_the_observation():
    """A linear network on obs = A x + c is linear in x with K = W diag(scale) A; with N = 2 and a
    GMM prior over [x, pi(x)] (from buffered trajectories of the same policy) it is recovered,
    while without the prior the ridge fit with N = 2 < dX cannot recover it."""
    rng = np.random.default_rng(14)
    T, dX, dO, dU, N = 8, 5, 7, 2, 2
    A = rng.normal(size=(dO, dX))
    c = rng.normal(size=dO)
    pol = GaussianMLP(dO, dU, (), seed=0)
    W, b = rng.normal(size=(dU, dO)), rng.normal(size=dU)
    _set_linear(pol, W, b, np.log([0.2, 0.3]))
    Xbuf = rng.normal(size=(20, T, dX)) * 2
    pol.set_normalization((Xbuf @ A.T + c).reshape(-1, dO))
    s, m = pol.obs_scale.numpy(), pol.obs_mean.numpy()
    K_true = W @ np.diag(s) @ A
    k_true = b + W @ (s * (c - m))

    prior = PolicyPrior(max_trajectories=20, min_samples_per_cluster=40, max_clusters=4, rng=0)
    prior.update(Xbuf, Xbuf @ A.T + c, pol)
    X = rng.normal(size=(N, T, dX)) * 2
    npol = pol.numpy_policy()
    pol_mu = npol.mean(X @ A.T + c)
    lin = linearize_policy(X, pol_mu, npol.cov, prior=prior)
    np.testing.assert_allclose(lin.K, np.broadcast_to(K_true, (T, dU, dX)), rtol=0, atol=1e-3 * np.abs(K_true).max())
    np.testing.assert_allclose(lin.k, np.broadcast_to(k_true, (T, dU)), rtol=0, atol=1e-3 * np.abs(k_true).max())
    np.testing.assert_allclose(lin.cov, np.broadcast_to(npol.cov, (T, dU, dU)), rtol=1e-3, atol=1e-6)
    no_prior = linearize_policy(X, pol_mu, npol.cov)  # ridge: slopes only along the 1 sampled direction
    assert np.abs(no_prior.K - K_true).max() > 0.1 * np.abs(K_true).max()


def test_policy_prior_buffers_states_and_reevaluates_current_policy():
    rng = np.random.default_rng(15)
    T, dX, dU = 5, 3, 2
    pol = GaussianMLP(dX, dU, (4,), seed=0)
    prior = PolicyPrior(max_trajectories=6, min_samples_per_cluster=5, max_clusters=3, rng=0)
    batches = [rng.normal(size=(4, T, dX)) for _ in range(2)]
    prior.update(batches[0], None, pol)
    prior.update(batches[1], None, pol.numpy_policy())
    assert prior.n_trajectories == 6
    np.testing.assert_array_equal(prior.X, np.concatenate(batches)[-6:])  # the newest kept
    with torch.no_grad():  # a new policy: refresh recomputes pi at all buffered states
        pol.layers[-1].bias.add_(5.0)
    prior.refresh(pol)
    np.testing.assert_allclose(prior.gmm.points[..., dX:], pol.numpy_policy().mean(prior.X), rtol=1e-14)
    np.testing.assert_array_equal(prior.gmm.points[..., :dX], prior.X)
    prior.update(batches[0][:2], None, lambda o: np.zeros(o.shape[:-1] + (dU,)), mode="replace")
    assert prior.n_trajectories == 2 and np.all(prior.gmm.points[..., dX:] == 0)
    # plain-data state round trip: the same prior afterwards
    d = prior.state_dict()
    other = PolicyPrior(max_trajectories=6, min_samples_per_cluster=5, max_clusters=3, rng=1).load_state_dict(d)
    pts = np.concatenate([batches[1][0], np.zeros((T, dU))], axis=1)
    a, b = prior.eval(pts), other.eval(pts)
    np.testing.assert_array_equal(a.mu0, b.mu0)
    np.testing.assert_array_equal(a.Phi, b.Phi)


def test_linearization_bad_input():
    rng = np.random.default_rng(16)
    X, U, *_ = _time_varying_linear(rng, N=4)
    with pytest.raises(ValueError, match=r"pol_mu: expected leading shape \(N, T\) = \(4, 6\)"):
        linearize_policy(X, U[:, :5], np.eye(2))
    with pytest.raises(ValueError, match=r"pol_cov: expected shape \(2, 2\)"):
        linearize_policy(X, U, np.eye(3))
    with pytest.raises(ValueError, match=r"X: expected a 3-d array"):
        linearize_policy(X[0], U, np.eye(2))
    with pytest.raises(ValueError, match="N = 1 sample cannot be fitted without a prior"):
        linearize_policy(X[:1], U[:1], np.eye(2))
    with pytest.raises(ValueError, match="cov: not positive definite"):
        linearize_policy(X, U, -np.eye(2))
    with pytest.raises(ValueError, match="mode: must be 'add' or 'replace'"):
        PolicyPrior().update(X, None, lambda o: o[..., :2], mode="append")
    with pytest.raises(ValueError, match="PolicyPrior.refresh: the buffer is empty"):
        PolicyPrior().refresh(lambda o: o)
    with pytest.raises(ValueError, match="pass either gmm or GMMPrior keyword arguments"):
        PolicyPrior(gmm=GMMPrior(), max_trajectories=3)


def test_the_schema_defaults_of_the_network_are_the_api_defaults():
    """The network's options (schema.PolicyConfig, algo.policy) drive GaussianMLP, train_policy and
    linearize_policy, and GaussianMLP's own defaults are the schema's (one set of defaults)."""
    import dataclasses

    from gpsexp.policy import make_network, train_kwargs
    from gpsexp.schema import PolicyConfig

    cfg = PolicyConfig()
    assert cfg.hidden == [40] and cfg.activation == "softplus" and cfg.batch_size is None
    default = GaussianMLP(3, 2)
    assert (list(default.hidden), default.activation) == (cfg.hidden, cfg.activation)
    pol = make_network(cfg, 3, 2, seed=0)
    rng = np.random.default_rng(17)
    X, mu, P, *_ = _linear_gaussian_data(rng, M=30, dX=3)
    kw = train_kwargs(cfg, first=True)
    assert kw["iterations"] == cfg.init_iterations and train_kwargs(cfg, first=False)["iterations"] == cfg.iterations
    train_policy(pol, X, mu, P, np.ones(30), ent_reg=cfg.ent_reg, **kw)
    adam = dataclasses.replace(cfg, optimizer="adam")
    assert train_kwargs(adam, first=True)["iterations"] == cfg.init_steps
    Xs = X.reshape(3, 10, 3)
    linearize_policy(Xs, pol.numpy_policy().mean(Xs), pol.numpy_policy().cov,
                     regularization=cfg.linearization_regularization)


# -- fit-quality diagnostics (gpsexp.policy.diagnostics) ------------------------------------------
def test_condition_spread_against_a_hand_computation():
    from gpsexp.policy.diagnostics import condition_spread

    O = np.zeros((2, 4, 2))  # two conditions, T = 4, dO = 2: apart only in the second half
    O[1, 2:, 0] = 2.0        # std across the two: 1 in dimension 0, 0 in dimension 1 -> rms sqrt(1/2)
    O[1, 3, 1] = 2.0         # at t = 3 also 1 in dimension 1 -> rms 1
    np.testing.assert_allclose(condition_spread(O, 2), [0.0, (np.sqrt(0.5) + 1.0) / 2])
    np.testing.assert_allclose(condition_spread(O, 4), [0.0, 0.0, np.sqrt(0.5), 1.0])
    np.testing.assert_array_equal(condition_spread(O[:1], 2), [0.0, 0.0])


def test_fit_quality_against_a_hand_computation():
    from gpsexp.policy.diagnostics import controller_targets, fit_quality

    mu = np.array([[1.0, 0.0], [3.0, 0.0], [5.0, 0.0]])  # dimension 1 is constant: left out of r2
    pred = np.array([[2.0, 1.0], [3.0, -1.0], [4.0, 0.0]])
    prec = np.array([np.diag([1.0, 4.0]), np.diag([2.0, 1.0]), [[2.0, 1.0], [1.0, 2.0]]])
    q = fit_quality(pred, mu, prec)
    # dim 0: SSE 1 + 0 + 1 = 2, SST 4 + 0 + 4 = 8 -> r2 0.75
    assert q["r2"] == pytest.approx(0.75)
    # d = mu - pred: (-1, -1), (0, 1), (1, 0): d^T P d = 1 + 4 = 5, 1, 2 -> mean 8/3
    assert q["error"] == pytest.approx(8.0 / 3.0)
    assert q["rms"] == pytest.approx(np.sqrt(4.0 / 6.0))
    assert np.isnan(fit_quality(pred, np.ones((3, 2)), prec)["r2"])  # no target varies

    from gpsexp.lingauss import LinearGaussianController

    K = np.array([[[1.0, 2.0]], [[0.0, -1.0]]])  # T = 2, dU = 1, dX = 2
    ctrl = LinearGaussianController(K, np.array([[0.5], [1.0]]), np.array([[[0.25]], [[4.0]]]))
    X = np.array([[[1.0, 1.0], [2.0, 3.0]]])  # N = 1
    m, p = controller_targets(ctrl, X)
    np.testing.assert_allclose(m[0, :, 0], [1 + 2 + 0.5, -3 + 1.0])
    np.testing.assert_allclose(p[0, :, 0, 0], [4.0, 0.25])
