"""The Figure 1/2 baselines (issue 10): REPS, REPS (20 + 500), RWR, CEM (gpsexp.algos.reps,
gpsexp.algos.weighted, gpsexp.algos.episodic).

Truths: finite differences of the REPS dual; the KL of the REPS weights against the bound; a
known linear-Gaussian controller (and a known linear-Gaussian policy) recovered by the weighted
refits; Monte Carlo moments of pseudo-rollouts against the closed-form forward pass; on an exactly
linear-quadratic problem the expected cost of each method's controller (closed form, lqg.forward)
against the LQR optimum; the real CLI and MLflow store for every algo on reach2d.
"""
from __future__ import annotations

import os
import pickle
import subprocess
import sys

import numpy as np
import pytest

from gpsexp import lqg
from gpsexp.algos.episodic import effective_sample_size, fit_policy_weighted, sample_kl, weighted_controller_fit
from gpsexp.algos.reps import REPS, REPSPseudo, pseudo_rollouts, reps_dual, reps_weights
from gpsexp.algos.weighted import CEM, RWR, cem_weights, rwr_weights
from gpsexp.lingauss import LinearGaussianController, LinearGaussianDynamics
from gpsexp.tasks.base import Condition
from tests.lq_task import LinearTask


# ----------------------------------------------------------------------------- a known LQ problem: tests/lq_task.py
NONE = {"name": "none"}


def test_lq_problem_closed_form_matches_rollouts():
    """The exact J used below agrees with Monte Carlo rollouts of the task (so J is the truth)."""
    task = LinearTask()
    from gpsexp.sampling import sample_controller

    ctrl = task.init_controller(None)
    b = sample_controller(task, task.conditions[0], ctrl, np.random.default_rng(0).standard_normal((4000, task.T, 1)))
    mc = b.cost.sum(1)
    assert abs(mc.mean() - task.J(ctrl)) < 4 * mc.std() / np.sqrt(len(mc))
    assert task.J_star() < task.J(ctrl) - 1.0


# ----------------------------------------------------------------------------- REPS dual and weights
@pytest.mark.parametrize("eps", [0.1, 0.5, 2.0])
def test_reps_dual_gradient_matches_finite_differences(eps):
    R = np.random.default_rng(1).normal(-3.0, 2.0, 40)
    for eta in (0.05, 0.3, 1.0, 7.0):
        h = 1e-6 * eta
        fd = (reps_dual(eta + h, R, eps)[0] - reps_dual(eta - h, R, eps)[0]) / (2 * h)
        assert reps_dual(eta, R, eps)[1] == pytest.approx(fd, rel=1e-6, abs=1e-8)


def test_reps_dual_is_finite_for_huge_returns_and_small_eta():
    """The max-shift: returns of 1e5 with eta 1e-3 would overflow exp(R / eta) without it."""
    R = np.array([-1e5, -1e5 + 1.0, -2e5])
    g, grad = reps_dual(1e-3, R, 0.5)
    assert np.isfinite(g) and np.isfinite(grad)
    assert g == pytest.approx(1e-3 * 0.5 + 1e-3 * np.log(1 / 3) + (-1e5 + 1.0), rel=1e-12)


@pytest.mark.parametrize("eps", [0.05, 0.5, 1.5])
@pytest.mark.parametrize("scale", [1e-3, 1.0, 1e4])
def test_reps_weights_meet_the_kl_bound(eps, scale):
    """KL(q || uniform) measured from the weights equals the bound (active: eps < log N), and the
    dual's eta is its minimizer on a grid (independent of the optimizer)."""
    R = scale * np.random.default_rng(2).normal(0.0, 1.0, 50)
    w, d = reps_weights(R, eps)
    q = w / w.sum()
    kl = float(np.sum(q * np.log(q * len(q) + 1e-300)))
    assert kl == pytest.approx(eps, abs=1e-6)
    assert d["kl"] == pytest.approx(kl, abs=1e-9)
    grid = d["eta"] * np.exp(np.linspace(-1, 1, 41))
    g = [reps_dual(e, R, eps)[0] for e in grid]
    assert np.argmin(g) == 20
    np.testing.assert_allclose(w / w.max(), np.exp((R - R.max()) / d["eta"]), rtol=1e-6)


def test_reps_bound_above_log_n_keeps_the_best_sample():
    """KL(q || uniform) <= log N: a bound above it puts (almost) all weight on the best rollout."""
    R = np.array([1.0, 2.0, 3.0, 5.0])
    w, d = reps_weights(R, 5.0)
    assert effective_sample_size(w) == pytest.approx(1.0, abs=1e-6)
    assert d["kl"] <= np.log(4) + 1e-9 and np.argmax(w) == 3


def test_rwr_and_cem_weights():
    R = np.array([-4.0, -1.0, -3.0, -2.0, -1.0])
    w, _ = rwr_weights(R, 2.0)
    np.testing.assert_allclose(w, np.exp(2.0 * (R + 1.0) / R.std()))
    w1, _ = rwr_weights(10.0 * R + 3.0, 2.0)  # scale-free
    np.testing.assert_allclose(w1, w)
    w, d = cem_weights(R, 0.5)  # ceil(2.5) = 3 elites: the -1, -1, -2
    np.testing.assert_array_equal(w, [0, 1, 0, 1, 1])
    assert cem_weights(R, 0.01)[0].sum() == 1 and cem_weights(R, 1.0)[0].sum() == 5
    assert sample_kl(np.ones(7)) == 0.0 and sample_kl(np.array([1.0, 0, 0, 0])) == pytest.approx(np.log(4))


# ----------------------------------------------------------------------------- weighted refits
def _known_controller(T=3, dX=4, dU=2, seed=0):
    rng = np.random.default_rng(seed)
    K = rng.normal(size=(T, dU, dX))
    k = rng.normal(size=(T, dU))
    L = np.tril(rng.normal(size=(T, dU, dU))) + 2 * np.eye(dU)
    return LinearGaussianController(K, k, L @ np.swapaxes(L, 1, 2))


def test_weighted_regression_recovers_a_known_controller():
    """u = K x + k + chol(C) e on random states, weights independent of the data: the weighted
    ML fit recovers (K, k, C) to Monte Carlo accuracy."""
    true = _known_controller()
    rng = np.random.default_rng(3)
    N, T, dX = 20000, true.T, true.dX
    X = rng.normal(1.0, 2.0, (N, T, dX))
    U = np.einsum("tux,ntx->ntu", true.K, X) + true.k + np.einsum("tij,ntj->nti", true.chol, rng.standard_normal((N, T, 2)))
    w = rng.uniform(0, 1, N) ** 2
    prev = LinearGaussianController(np.zeros_like(true.K), np.zeros_like(true.k), np.repeat(np.eye(2)[None], T, 0))
    fit = weighted_controller_fit(X, U, w, prev)
    ess = effective_sample_size(w)
    tol = 6 / np.sqrt(ess)
    np.testing.assert_allclose(fit.K, true.K, atol=tol * 2.0)
    np.testing.assert_allclose(fit.k, true.k, atol=tol * 6.0)
    np.testing.assert_allclose(fit.cov, true.cov, atol=tol * np.abs(true.cov).max() * 2)


def test_weighted_regression_exact_on_noise_free_data_and_keeps_unseen_gains():
    """Noise-free actions: the gains are exact from dX + 1 weighted samples (zero-weight samples
    with other gains are ignored); a state direction without spread keeps prev's gain."""
    true = _known_controller(T=2, dX=3, dU=1, seed=4)
    rng = np.random.default_rng(5)
    X = rng.normal(size=(8, 2, 3))
    X[:, 1, 2] = 0.7  # no spread in x_2 at t = 1
    U = np.einsum("tux,ntx->ntu", true.K, X) + true.k
    w = np.array([1, 2, 3, 4, 5, 0, 0, 0], dtype=float)
    U[5:] += 100.0  # garbage on the zero-weight samples
    prev = _known_controller(T=2, dX=3, dU=1, seed=6)
    fit = weighted_controller_fit(X, U, w, prev, ridge=0.0)
    np.testing.assert_allclose(fit.K[0], true.K[0], atol=1e-8)
    np.testing.assert_allclose(fit.K[1, :, :2], true.K[1, :, :2], atol=1e-8)
    assert fit.K[1, 0, 2] == pytest.approx(prev.K[1, 0, 2], abs=1e-8)
    mean_fit = np.einsum("ux,nx->nu", fit.K[1], X[:5, 1]) + fit.k[1]
    np.testing.assert_allclose(mean_fit, U[:5, 1], atol=1e-8)
    assert np.all(fit.cov < 1e-6)


def test_dof_corrected_covariance_is_unbiased():
    """Equal weights, N = 10 samples, p = dX + 1 = 4 coefficients: the plain ML residual variance
    has mean (1 - p/N) sigma^2 (the classical result), the corrected one sigma^2 (Monte Carlo over
    2000 data sets)."""
    true = _known_controller(T=1, dX=3, dU=1, seed=11)
    rng = np.random.default_rng(12)
    prev = _known_controller(T=1, dX=3, dU=1, seed=13)
    plain, corrected = [], []
    for _ in range(2000):
        X = rng.normal(size=(10, 1, 3))
        U = np.einsum("tux,ntx->ntu", true.K, X) + true.k + np.sqrt(true.cov[0, 0, 0]) * rng.standard_normal((10, 1, 1))
        plain.append(weighted_controller_fit(X, U, np.ones(10), prev, ridge=0.0, cov_floor=0.0).cov[0, 0, 0])
        corrected.append(weighted_controller_fit(X, U, np.ones(10), prev, ridge=0.0, cov_floor=0.0,
                                                 dof_correction=True).cov[0, 0, 0])
    s2 = true.cov[0, 0, 0]
    se = np.std(plain) / np.sqrt(len(plain))
    assert np.mean(plain) == pytest.approx(0.6 * s2, abs=4 * se)
    assert np.mean(corrected) == pytest.approx(s2, abs=4 * se / 0.6)


def test_few_effective_samples_keep_the_gains():
    """ESS below gain_ess (dX + 1): K stays prev's, k and C are the weighted mean and covariance
    of the offsets u - K x (with the 1 - 1/ESS correction)."""
    rng = np.random.default_rng(14)
    prev = _known_controller(T=2, dX=3, dU=2, seed=15)
    X = rng.normal(size=(5, 2, 3))
    U = rng.normal(size=(5, 2, 2))
    w = np.array([1.0, 1.0, 1.0, 1.0, 0.0])  # ESS 4 < 2 * 4
    fit = weighted_controller_fit(X, U, w, prev, cov_floor=0.0, gain_ess=2.0, dof_correction=True)
    np.testing.assert_array_equal(fit.K, prev.K)
    off = U[:4] - np.einsum("tux,ntx->ntu", prev.K, X[:4])
    np.testing.assert_allclose(fit.k, off.mean(0), atol=1e-12)
    for t in range(2):
        np.testing.assert_allclose(fit.cov[t], np.cov(off[:, t].T), atol=1e-12)  # /(N-1) = ML / (1 - 1/4)


def test_weighted_network_fit_recovers_a_linear_gaussian_policy():
    """A linear GaussianMLP (hidden=()) fitted by weighted ML to u = W o + b + s e recovers the
    mean map and the std."""
    from gpsexp.policy import GaussianMLP

    rng = np.random.default_rng(7)
    P, dO, dU = 6000, 3, 2
    W, b, s = rng.normal(size=(dU, dO)), rng.normal(size=dU), np.array([0.3, 1.5])
    obs = rng.normal(2.0, 3.0, (P, dO))
    U = obs @ W.T + b + s * rng.standard_normal((P, dU))
    w = rng.uniform(0, 1, P)
    net = GaussianMLP(dO, dU, hidden=(), seed=0)
    info = fit_policy_weighted(net, obs, U, w, iterations=200)
    npol = net.numpy_policy()
    test = rng.normal(2.0, 3.0, (50, dO))
    np.testing.assert_allclose(npol.mean(test), test @ W.T + b, atol=0.1)
    np.testing.assert_allclose(npol.std, s, rtol=0.05)
    assert info["loss_after"] < info["loss_before"]


# ----------------------------------------------------------------------------- pseudo-rollouts
def test_pseudo_rollouts_follow_the_dynamics_marginals():
    """Monte Carlo state-action moments of pseudo_rollouts against lqg.forward (closed form)."""
    rng = np.random.default_rng(8)
    T, dX, dU = 6, 3, 2
    Fm = 0.4 * rng.normal(size=(T - 1, dX, dX + dU))
    Lc = 0.3 * rng.normal(size=(T - 1, dX, dX))
    dyn = LinearGaussianDynamics(Fm, rng.normal(size=(T - 1, dX)), Lc @ np.swapaxes(Lc, 1, 2), rng.normal(size=dX),
                                 0.2 * np.eye(dX))
    ctrl = _known_controller(T=T, dX=dX, dU=dU, seed=9)
    N = 40000
    X, Ucmd, U = pseudo_rollouts(dyn, ctrl, rng.standard_normal((N, T, dU)), np.random.default_rng(10))
    np.testing.assert_array_equal(U, Ucmd)
    mu, sigma = lqg.forward(dyn, ctrl)
    Z = np.concatenate([X, U], axis=-1)
    for t in range(T):
        sd = np.sqrt(np.diag(sigma[t]))
        np.testing.assert_allclose(Z[:, t].mean(0), mu[t], atol=5 * sd.max() / np.sqrt(N))
        np.testing.assert_allclose(np.cov(Z[:, t].T), sigma[t], atol=0.05 * np.abs(sigma[t]).max())


def test_reps_pseudo_uses_the_fitted_model_and_counts_only_real_rollouts():
    """On the exactly linear task the fitted dynamics are the true ones, so the pseudo-rollouts'
    mean cost is the controller's exact expected cost; samples are the real rollouts only and the
    refit sees real + pseudo (ESS above the real count)."""
    task = LinearTask()
    alg = REPSPseudo(task, {"pseudo_samples": 2000}, NONE, 10, np.random.default_rng(0))
    J0 = task.J(alg.ctrls[0])
    log = alg.iterate()
    assert log.samples == 10
    assert log.metrics["diag/pseudo_samples"] == 2000
    assert log.metrics["diag/pseudo_cost"] == pytest.approx(J0, rel=0.03)
    assert log.metrics["diag/ess"] > 10


# ----------------------------------------------------------------------------- convergence on the LQ problem
@pytest.mark.parametrize("cls", [REPS, REPSPseudo, RWR, CEM], ids=lambda c: c.name)
def test_each_method_improves_the_expected_cost_toward_the_optimum(cls):
    """Mean over seeds of the exact expected cost: decreases every iteration, and at least halves
    the gap to the LQR optimum within 10 iterations of 30 rollouts."""
    task = LinearTask()
    J_star, iters, seeds = task.J_star(), 10, 4
    curves = []
    for seed in range(seeds):
        alg = cls(task, {"pseudo_samples": 200} if cls is REPSPseudo else {}, NONE, 30, np.random.default_rng(seed))
        J = [task.J(alg.ctrls[0])]
        for _ in range(iters):
            alg.iterate()
            J.append(task.J(alg.ctrls[0]))
        curves.append(J)
    mean = np.mean(curves, axis=0)
    assert np.all(np.diff(mean) < 0), mean
    assert mean[-1] - J_star < 0.5 * (mean[0] - J_star), (mean, J_star)
    assert mean[-1] > J_star - 1e-9


def test_smoothed_noise_misleads_the_per_step_regression():
    """Why the baselines default to white noise (noise_sigma 0, conf/algo/*.yaml): temporally
    smoothed noise is correlated with x_t (it drove the earlier steps), the regression of u_t on
    x_t reads that as feedback, and on the LQ problem the expected cost grows instead of falling."""
    task = LinearTask()
    J0 = task.J(task.init_controller(None))
    final = {}
    for sigma in (0.0, 2.0):
        J = []
        for seed in range(3):
            alg = REPS(task, {"noise_sigma": sigma}, NONE, 30, np.random.default_rng(seed))
            for _ in range(8):
                alg.iterate()
            J.append(task.J(alg.ctrls[0]))
        final[sigma] = np.mean(J)
    assert final[0.0] < J0 < final[2.0], (J0, final)


def test_state_dict_round_trip_continues_identically():
    task = LinearTask()
    a = REPSPseudo(task, {"pseudo_samples": 50}, NONE, 8, np.random.default_rng(1))
    a.iterate()
    state = pickle.loads(pickle.dumps(a.state_dict()))
    ref = a.iterate().metrics
    b = REPSPseudo(task, {"pseudo_samples": 50}, NONE, 8, np.random.default_rng(99))
    b.load_state_dict(state)
    got = b.iterate().metrics
    for k in (k for k in ref if not k.startswith("time/")):
        assert got[k] == ref[k], k
    np.testing.assert_array_equal(a.ctrls[0].K, b.ctrls[0].K)


def test_nn_policy_variant_runs_and_counts_real_rollouts():
    """policy=nn: iteration 1 samples the initial controller, later ones the network; both count."""
    task = LinearTask()
    alg = CEM(task, {"policy": "nn", "network": {"hidden": [8]}}, NONE, 6, np.random.default_rng(0))
    logs = [alg.iterate() for _ in range(2)]
    assert [l.samples for l in logs] == [6, 6]
    m = logs[1].metrics
    assert np.isfinite(m["policy_target_distance"]) and "eval_target_distance" not in m
    assert m["diag/ess"] == pytest.approx(2.0)  # ceil(0.2 * 6) elites
    state = pickle.loads(pickle.dumps(alg.state_dict()))
    b = CEM(task, {"policy": "nn", "network": {"hidden": [8]}}, NONE, 6, np.random.default_rng(5))
    b.load_state_dict(state)
    assert b.iterate().metrics["cost"] == alg.iterate().metrics["cost"]


class _FallingTask(LinearTask):
    """LinearTask with a test condition (x_0 = (0.3, 0)) and walker-like metric_extras: a rollout
    'falls' when x_0 ever exceeds 0.6; <metric>_upright is the mean final x_0 of the others."""

    def __init__(self):
        super().__init__()
        self.test_conditions = [Condition(0, True, np.array([0.3, 0.0]), None)]

    def metric_extras(self, X, cond):
        fell = X[:, :, 0].max(axis=1) > 0.6
        return {"fall_fraction": float(fell.mean()),
                "target_distance_upright": float(X[~fell, -1, 0].mean()) if (~fell).any() else float("nan")}


@pytest.mark.parametrize("cls", [RWR, CEM])
def test_nn_policy_logs_the_task_extras_like_gps(cls):
    """Figure 2 draws every method on the same quantities: policy=nn logs the task's metric_extras
    (the walker's fall fraction and upright distance) of the policy's noise-free train rollouts
    (policy_*), of its test rollouts (test_*) and of the samples (no prefix), as algo=gps does."""
    task = _FallingTask()
    alg = cls(task, {"policy": "nn", "network": {"hidden": [8]}}, NONE, 6, np.random.default_rng(0))
    for _ in range(2):
        log = alg.iterate()
    m, ev = log.metrics, log.eval
    assert sorted(ev) == ["test0", "train0"]
    for prefix, label in (("policy_", "train0"), ("test_", "test0")):
        X = ev[label].X  # the noise-free rollout (one) of the network on that condition
        fell = X[0, :, 0].max() > 0.6
        assert m[f"{prefix}fall_fraction"] == float(fell)
        if fell:
            assert np.isnan(m[f"{prefix}target_distance_upright"])
        else:
            assert m[f"{prefix}target_distance_upright"] == pytest.approx(X[0, -1, 0])
        assert m[f"{prefix}target_distance"] == pytest.approx(ev[label].metric[0])
    assert 0.0 <= m["fall_fraction"] <= 1.0 and "eval_fall_fraction" not in m
    # the linear-Gaussian variant logs the samples' extras only (no policy rollouts)
    lin = cls(task, {}, NONE, 6, np.random.default_rng(0)).iterate().metrics
    assert "fall_fraction" in lin and not any(k.startswith(("policy_", "test_")) for k in lin)
    assert "fall_fraction" not in alg.__class__(LinearTask(), {}, NONE, 6, np.random.default_rng(0)).iterate().metrics


# ----------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("cls,cfg,needle", [
    (CEM, {"elite_fraction": 0.0}, "algo.elite_fraction=0.0"),
    (CEM, {"elite_fraction": 1.5}, "algo.elite_fraction=1.5"),
    (REPS, {"epsilon": 0.0}, "algo.epsilon=0.0"),
    (REPS, {"epsilon": -1}, "algo.epsilon=-1"),
    (RWR, {"beta": 0}, "algo.beta=0"),
    (RWR, {"policy": "mlp"}, "algo.policy='mlp'"),
    (REPSPseudo, {"policy": "nn"}, "algo.policy='nn'"),
    (REPSPseudo, {"pseudo_samples": -3}, "algo.pseudo_samples=-3"),
    (REPS, {"kl_step": 0.2}, "kl_step"),
    (RWR, {"gain_ess": -1.0}, "algo.gain_ess=-1.0"),
    (CEM, {"dof_correction": "yes"}, "algo.dof_correction='yes'"),
])
def test_bad_config_is_one_line(cls, cfg, needle):
    with pytest.raises(ValueError) as e:
        cls(LinearTask(), cfg, NONE, 5, np.random.default_rng(0))
    msg = str(e.value)
    assert needle in msg and "\n" not in msg


# ----------------------------------------------------------------------------- end to end through the CLI
_DIAG = {"reps": ["diag/kl", "diag/eta", "diag/epsilon", "diag/ess", "diag/dual_iterations"],
         "reps_pseudo": ["diag/kl", "diag/eta", "diag/ess", "diag/pseudo_samples", "diag/pseudo_cost"],
         "rwr": ["diag/ess", "diag/beta"], "cem": ["diag/ess", "diag/elites"], "rwr_nn": ["diag/ess", "diag/beta"]}


@pytest.mark.parametrize("policy", ["lingauss", "nn"])
def test_cli_runs_two_iterations_and_logs_the_metrics(policy, tmp_path):
    """One multirun over the algorithms (one process: the start-up is paid once) on reach2d, 2
    iterations: every seed run FINISHED with the common metrics and its own diagnostics. (In a
    multirun over algo the option needs ``++``: Hydra first composes the sweep with the default
    algo=lqr, which has no ``policy`` key.)"""
    from mlflow.tracking import MlflowClient

    # nn: conf/algo/rwr_nn.yaml (its own algo tag), and cem with the option policy=nn
    algos = ["reps", "reps_pseudo", "rwr", "cem"] if policy == "lingauss" else ["rwr_nn", "cem"]
    env = dict(os.environ)
    env.pop("MLFLOW_TRACKING_URI", None)
    p = subprocess.run([sys.executable, "-m", "gpsexp.cli", "-m", "task=reach2d", f"algo={','.join(algos)}",
                        *(["++algo.policy=nn"] if policy == "nn" else []), "prior=none", "samples=4", "seeds=1", "iterations=2",
                        "render_every=0", f"output_root={tmp_path}"],
                       capture_output=True, text=True, env=env, timeout=900)
    assert p.returncode == 0, p.stderr[-3000:]
    c = MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}")
    exp = c.get_experiment_by_name("gpsexp")
    runs = {r.data.tags["algo"]: r for r in c.search_runs([exp.experiment_id]) if r.data.tags.get("gpsexp.role") == "seed"}
    assert sorted(runs) == sorted(algos)
    base = ["samples", "target_distance", "cost", "time/iteration_s", "time/sample_s", "target_distance/train0"]
    base += ["eval_target_distance", "eval_cost"] if policy == "lingauss" else \
        ["policy_target_distance", "policy_target_distance/train0", "time/policy_fit_s", "diag/policy_std"]
    for algo, run in runs.items():
        assert run.info.status == "FINISHED"
        for key in base + _DIAG[algo]:
            hist = c.get_metric_history(run.info.run_id, key)
            assert [m.step for m in hist] == [1, 2], (algo, key)
            assert all(np.isfinite(m.value) for m in hist), (algo, key)
        assert [m.value for m in c.get_metric_history(run.info.run_id, "samples")] == [4, 8], algo


def test_weighted_fits_follow_weights_that_depend_on_the_data():
    """Weights that pick out part of the data (not drawn independently of it), against closed forms:
    the controller refit's gains are the q-weighted least-squares gains (normal equations with
    weights q, not q^2); the network refit's mean at a point where two action values were taken is
    their q-weighted mean, not their plain mean."""
    import torch

    from gpsexp.algos.episodic import fit_policy_weighted, weighted_controller_fit
    from gpsexp.lingauss import LinearGaussianController
    from gpsexp.policy import GaussianMLP

    rng = np.random.default_rng(3)
    N, T, dX, dU = 400, 2, 2, 1
    X = rng.standard_normal((N, T, dX))
    group = np.arange(N) < N // 2  # two laws: u = K1 x (group) and u = K2 x (the rest)
    K1, K2 = np.array([[1.0, -2.0]]), np.array([[-3.0, 0.5]])
    U = np.where(group[:, None, None], X @ K1.T, X @ K2.T) + 0.01 * rng.standard_normal((N, T, dU))
    w = np.where(group, 3.0, 1.0)  # the first law weighs three times as much
    prev = LinearGaussianController(np.zeros((T, dU, dX)), np.zeros((T, dU)), np.tile(np.eye(dU), (T, 1, 1)))
    got = weighted_controller_fit(X, U, w, prev, ridge=0.0)
    q = w / w.sum()
    for t in range(T):
        Z = np.hstack([X[:, t], np.ones((N, 1))])
        A = Z.T @ (q[:, None] * Z)
        beta = np.linalg.solve(A, Z.T @ (q[:, None] * U[:, t]))  # weighted normal equations
        np.testing.assert_allclose(got.K[t], beta[:dX].T, rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(got.k[t], beta[dX], rtol=1e-8, atol=1e-10)
        res = U[:, t] - Z @ beta  # the weighted residual covariance (no dof correction by default)
        np.testing.assert_allclose(got.cov[t], (q[:, None] * res).T @ res + 1e-8 * np.eye(dU), rtol=1e-7, atol=1e-12)
    # the network: one observation, actions +1 (weight 0.9) and -1 (weight 0.1): weighted mean 0.8
    torch.manual_seed(0)
    pol = GaussianMLP(1, 1, hidden=(8,), seed=0)
    obs = np.zeros((200, 1)) + 0.5
    Ua = np.where(np.arange(200)[:, None] < 100, 1.0, -1.0)
    wa = np.where(np.arange(200) < 100, 0.9, 0.1)
    fit_policy_weighted(pol, obs, Ua, wa, iterations=200, tolerance=1e-12, train_dtype="float64")
    assert pol.numpy_policy().mean(obs[:1])[0, 0] == pytest.approx(0.8, abs=1e-3)
