"""algo=pilco: the GP against closed forms and finite differences, moment matching against Monte
Carlo, the controller optimization on a linear-quadratic problem, bad config, and the CLI."""
from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from gpsexp import gp as G
from gpsexp.algos.pilco import PILCO, optimize_controller, saturating_target, trajectory_cost
from gpsexp.schema import PILCOConfig
from gpsexp.tasks import Task
from gpsexp.lingauss import LinearGaussianController
from gpsexp.tasks.base import Condition
from gpsexp.tasks.costs import StateTargetCost


# -- closed forms in numpy (independent of gpsexp.gp) ----------------------------------------
def _np_kernel(A, B, ell, sf2):
    d = (A[:, None, :] - B[None, :, :]) / ell
    return sf2 * np.exp(-0.5 * (d * d).sum(-1))


def _np_nlml(X, y, ell, sf2, sn2):
    Ky = _np_kernel(X, X, ell, sf2) + (sn2 + G.JITTER * sf2) * np.eye(len(X))  # the model's jitter
    return 0.5 * y @ np.linalg.solve(Ky, y) + 0.5 * np.linalg.slogdet(Ky)[1] + 0.5 * len(X) * np.log(2 * np.pi)


def _toy_data(rng, n=30, E=3):
    X = rng.standard_normal((n, E))
    Y = np.stack([np.sin(X[:, 0]) + X[:, 1] * X[:, 2], np.cos(X[:, 1])], 1) + 0.05 * rng.standard_normal((n, 2))
    return X, Y


def test_gp_posterior_matches_numpy_closed_form():
    rng = np.random.default_rng(0)
    X, Y = rng.standard_normal((6, 2)), rng.standard_normal((6, 2))
    hyp = G.GPHyper(np.log([[0.7, 1.3], [2.0, 0.5]]), np.log([1.5, 0.4]), np.log([0.01, 0.05]))
    Xs = rng.standard_normal((4, 2))
    mean, var = G.GP(X, Y, hyp).predict(Xs)
    for a in range(2):
        ell, sf2, sn2 = np.exp(hyp.log_ell[a]), np.exp(hyp.log_sf2[a]), np.exp(hyp.log_sn2[a])
        Ky = _np_kernel(X, X, ell, sf2) + (sn2 + G.JITTER * sf2) * np.eye(6)  # the model's jitter
        Ks = _np_kernel(Xs, X, ell, sf2)
        np.testing.assert_allclose(mean[:, a].numpy(), Ks @ np.linalg.solve(Ky, Y[:, a]), rtol=1e-6, atol=1e-9)
        np.testing.assert_allclose(var[:, a].numpy(), sf2 - np.einsum("ij,ji->i", Ks, np.linalg.solve(Ky, Ks.T)),
                                   rtol=1e-6, atol=1e-9)


def test_marginal_likelihood_value_and_gradient():
    rng = np.random.default_rng(1)
    X, y = rng.standard_normal((8, 2)), rng.standard_normal(8)
    theta = np.array([np.log(0.8), np.log(1.4), np.log(1.2), np.log(0.1)])  # log ell (2), log sf2, log sn2

    def np_f(th):
        return _np_nlml(X, y, np.exp(th[:2]), np.exp(th[2]), np.exp(th[3]))

    t = torch.tensor(theta, requires_grad=True)
    f = G.neg_log_marginal_likelihood(X, y[:, None], t[None, :2], t[2:3], t[3:4]).sum()
    f.backward()
    assert float(f.detach()) == pytest.approx(np_f(theta), rel=1e-6)
    h = 1e-6
    fd = np.array([(np_f(theta + h * e) - np_f(theta - h * e)) / (2 * h) for e in np.eye(4)])
    np.testing.assert_allclose(t.grad.numpy(), fd, rtol=1e-5, atol=1e-7)


def test_fit_hyperparameters_increases_the_likelihood():
    X, Y = _toy_data(np.random.default_rng(2))
    x0, _ = G._bounds(X, Y)
    D, E = Y.shape[1], X.shape[1]
    start = float(G.neg_log_marginal_likelihood(X, Y, torch.tensor(x0[:D * E].reshape(D, E)),
                                                torch.tensor(x0[D * E:D * E + D]), torch.tensor(x0[D * E + D:])).sum())
    hyp, nlml = G.fit_hyperparameters(X, Y, maxiter=100)
    assert nlml < start - 1.0
    assert np.all(np.exp(hyp.log_sn2) < 0.05 * Y.var(0))  # the noise is small (std 0.05 of signal ~0.7)


@pytest.fixture(scope="module")
def toy_gp():
    X, Y = _toy_data(np.random.default_rng(3))
    hyp, _ = G.fit_hyperparameters(X, Y, maxiter=100)
    return G.GP(X, Y, hyp)


def test_moment_matching_against_monte_carlo(toy_gp):
    """Samples x ~ N(mu, Sigma), y = m(x) + sqrt(var(x)) xi + sn xi' (the GP's predictive
    distribution at x). Each MC estimate (mean, covariance, input-output covariance) is a mean of
    i.i.d. terms; it must lie within 5 standard errors of the analytic value (each check fails by
    chance with probability < 1e-6), and dropping any term of the formulas moves it by far more."""
    rng = np.random.default_rng(4)
    mu = np.array([1.2, -0.8, 1.0])  # partly outside the data (n = 30 standard normal inputs)
    A = rng.standard_normal((3, 3)) * 0.6
    Sig = A @ A.T
    M, S, C = (v.numpy() for v in G.moment_match(toy_gp, torch.tensor(mu), torch.tensor(Sig), noise=True))
    N = 200_000
    xs = rng.multivariate_normal(mu, Sig, N)
    m, v = (a.numpy() for a in toy_gp.predict(xs))
    sn = np.sqrt(toy_gp.sn2.numpy())
    y = m + np.sqrt(np.maximum(v, 0)) * rng.standard_normal(m.shape) + sn * rng.standard_normal(m.shape)
    yc = y - y.mean(0)

    def check(est_terms, analytic):
        est, se = est_terms.mean(0), est_terms.std(0) / np.sqrt(N)
        assert np.all(np.abs(est - analytic) < 5 * se), (est, analytic, se)

    check(y, M)
    check(yc[:, :, None] * yc[:, None, :], S)
    check((xs - mu)[:, :, None] * yc[:, None, :], C)
    # the latent variance term E[var(x)] = sf2 - tr(iK Q) matters here (the tolerance is not
    # vacuous): leaving it out would move S_00 by more than 5 SE
    assert v[:, 0].mean() > 5 * (yc[:, 0] ** 2).std() / np.sqrt(N)


def test_moment_matching_at_a_point_is_the_posterior(toy_gp):
    """At Sigma = 0 the moment-matched output is the posterior at the point. The covariance is a
    difference of large terms (sf2 - k^T iK k, beta^T Q beta - M^2), so it agrees to the rounding
    of those terms, not to a fixed relative tolerance: the bound is eps times their magnitudes
    (sf2 and ||iK|| |k|^2 on the diagonal, (|beta_a| . |k_a|) (|beta_b| . |k_b|) everywhere); with
    this toy GP (sf2 67 and cond(K) 4e5 on the first output) the bound is 1.4e-7 against an
    output variance of 7e-3 (rounding 5e-9 measured), so a missing term (sn2 = 5e-3, or the
    variance) fails by 4 orders."""
    x = np.array([0.3, -0.4, 0.8])
    M, S, C = G.moment_match(toy_gp, torch.tensor(x), torch.zeros(3, 3, dtype=torch.float64), noise=True)
    m, v = toy_gp.predict(x[None])
    np.testing.assert_allclose(M.numpy(), m[0].numpy(), rtol=1e-9, atol=1e-12)
    k = G.se_ard(torch.tensor(x[None]), toy_gp.X, toy_gp.log_ell, toy_gp.log_sf2)[:, 0, :].numpy()  # (D, n)
    iK, beta, sf2 = toy_gp.iK.numpy(), toy_gp.beta.numpy(), toy_gp.sf2.numpy()
    bk = np.abs(beta) @ np.abs(k).T  # (D, D); the diagonal is |beta_a| . |k_a|
    diag = sf2 + np.linalg.norm(iK, 2, axis=(1, 2)) * np.sum(k * k, axis=1)
    bound = 4 * np.finfo(float).eps * (np.outer(np.diag(bk), np.diag(bk)) + np.diag(diag))
    err = np.abs(S.numpy() - np.diag(v[0].numpy() + toy_gp.sn2.numpy()))
    assert np.all(err <= bound), (err, bound)
    assert bound[0, 0] < 1e-4 * (v[0, 0].item() + toy_gp.sn2[0].item())  # the check stays sharp
    np.testing.assert_allclose(C.numpy(), 0.0, atol=1e-14)


def test_expected_saturating_cost_against_monte_carlo():
    rng = np.random.default_rng(5)
    m, z = np.array([0.5, -0.2]), np.array([0.0, 0.3])
    A = rng.standard_normal((2, 2)) * 0.5
    S, W = A @ A.T, np.array([[2.0, 0.3], [0.3, 0.5]])
    exact = float(G.expected_saturating_cost(*(torch.tensor(a) for a in (m, S, z, W))))
    c = G.saturating_cost(rng.multivariate_normal(m, S, 400_000), z, W)
    assert abs(c.mean() - exact) < 5 * c.std() / np.sqrt(len(c))


def test_checkpointed_rollout_gradient_matches_finite_differences(toy_gp):
    """The gradient of the moment-matching rollout cost (with per-step recomputation) against
    central differences: a 3-step rollout of a 2-state system (inputs: 2 states + 1 action).
    Fixed hyperparameters with noise 0.01 sf2: with a near-noiseless fit, tr(iK Q) sums terms of
    size 1/sn2 that cancel, and the forward pass's roundoff (~1e-10) swamps central differences."""
    X, Y = _toy_data(np.random.default_rng(6), n=25)
    gp2 = G.GP(X, Y, G.GPHyper(np.log([[1.0, 1.5, 2.0], [0.8, 1.2, 3.0]]), np.log([1.0, 0.5]), np.log([0.01, 0.005])))
    T = 4
    x0 = torch.tensor([0.1, -0.2], dtype=torch.float64)
    cov = torch.tensor(np.tile(0.05 * np.eye(1), (T, 1, 1)))
    tgt, W = torch.tensor([0.5, 0.5], dtype=torch.float64), torch.eye(2, dtype=torch.float64)
    th0 = np.random.default_rng(7).standard_normal(T * 3) * 0.3

    def f(th, ckpt=True):
        K, k = th[: T * 2].reshape(T, 1, 2), th[T * 2:].reshape(T, 1)
        return trajectory_cost(gp2, x0, K, k, cov, tgt, W, True, ckpt)[0]

    th = torch.tensor(th0, requires_grad=True)
    f(th).backward()
    h = 1e-6
    with torch.no_grad():
        fd = np.array([(float(f(torch.tensor(th0 + h * e))) - float(f(torch.tensor(th0 - h * e)))) / (2 * h)
                       for e in np.eye(len(th0))])
    np.testing.assert_allclose(th.grad.numpy(), fd, rtol=1e-5, atol=1e-8)


@pytest.mark.parametrize("keep", [False, True])
def test_quadratic_forms_of_q_match_the_explicit_matrix_and_its_gradient(keep):
    """The fused O(p n^2) part of the moment matching (Q formed again in the backward pass, or
    kept from the forward pass): values against the explicit Q = exp(A Bm^T), and
    torch.autograd.gradcheck (central differences) of both outputs with respect to both factors."""
    torch.manual_seed(0)
    D, n, r = 3, 7, 5
    ia, ib = G._pairs(D)
    p = len(ia)
    A = (0.3 * torch.randn(p, n, r, dtype=torch.float64)).requires_grad_()
    Bm = (0.3 * torch.randn(p, n, r, dtype=torch.float64)).requires_grad_()
    beta = torch.randn(D, n, dtype=torch.float64)
    M = torch.randn(D, n, n, dtype=torch.float64)
    iK = M @ M.transpose(1, 2)
    d = G._diagonal_pairs(D)
    assert torch.equal(ia[d], torch.arange(D)) and torch.equal(ib[d], torch.arange(D))

    def f(A, Bm):
        return G._QuadraticForms.apply(A, Bm, beta[ia], beta[ib], iK, d, keep)

    Q = torch.exp(A @ Bm.transpose(1, 2))
    E, tr = f(A, Bm)
    torch.testing.assert_close(E, torch.einsum("pi,pij,pj->p", beta[ia], Q, beta[ib]), rtol=1e-12, atol=0)
    torch.testing.assert_close(tr, torch.stack([(iK[a] * Q[d[a]]).sum() for a in range(D)]), rtol=1e-12, atol=0)
    assert torch.autograd.gradcheck(f, (A, Bm))


# -- a linear-quadratic problem: a double integrator driven to x = 1 -------------------------
class LinearTask(Task):
    """x' = A x + B u (double integrator, dt 0.1), target position 1: the saturating target is
    (1, free velocity); cost 1/2 (x_0 - 1)^2; metric |x_0(T) - 1|."""

    name, dX, dU, T, dt = "lin", 2, 1, 15, 0.1
    metric_name, metric_goal, actions = "target_distance", "min", "commanded"

    def __init__(self, dX=2):
        self.dX = dX
        self.A = np.eye(dX) + 0.1 * np.eye(dX, k=1)
        self.B = np.zeros((dX, 1))
        self.B[-1, 0] = 0.1
        self.conditions = [Condition(0, False, np.zeros(dX), None)]
        self.test_conditions = []
        self.cost_terms = [StateTargetCost(index=0, target=1.0, weight=1.0)]

    def reset(self, cond):
        self.x = cond.x0.copy()
        return self.x.copy()

    def step(self, u):
        self.x = self.A @ self.x + self.B @ u
        return self.x.copy()

    def evaluate(self, X, U, cond, kin=None):
        return 0.5 * (X[..., 0] - 1.0) ** 2, np.abs(X[:, -1, 0] - 1.0)

    def observe(self, X):
        return X

    def init_controller(self, cond):
        T = self.T
        return LinearGaussianController(np.zeros((T, 1, self.dX)), np.zeros((T, 1)), np.tile(0.5 * np.eye(1), (T, 1, 1)))

    def true_cost(self, ctrl, target, W):
        """Mean over t = 1..T-1 of E[c(x_t)] under the exact (linear-Gaussian) state marginals."""
        m, S, out = self.conditions[0].x0.copy(), np.zeros((self.dX, self.dX)), []
        for t in range(self.T - 1):
            F = self.A + self.B @ ctrl.K[t]
            m = F @ m + self.B @ ctrl.k[t]
            S = F @ S @ F.T + self.B @ ctrl.cov[t] @ self.B.T
            out.append(float(G.expected_saturating_cost(*(torch.tensor(a) for a in (m, S, target, W)))))
        return float(np.mean(out))


SMALL = {"gp_points": 80, "gp_maxiter": 50, "policy_maxiter": 10}


def test_saturating_target_from_a_state_term():
    task = LinearTask()
    xs, W = saturating_target(task, task.conditions[0], PILCOConfig(cost_width=0.5))
    np.testing.assert_allclose(xs, [1.0, 0.0])
    np.testing.assert_allclose(W, np.diag([1 / 0.25, 0.0]))  # sigma_c = 0.5 * |x0 - 1|


def test_pilco_improves_the_true_expected_cost_on_a_linear_problem():
    task = LinearTask()
    algo = PILCO(task, SMALL, {}, 5, np.random.default_rng(0))
    c = algo.conds[0]
    J = [task.true_cost(c.ctrl, c.target, c.W)]
    logs = []
    for _ in range(2):
        logs.append(algo.iterate())
        J.append(task.true_cost(c.ctrl, c.target, c.W))
    assert J[1] < J[0] - 0.2 and J[2] <= J[1] + 0.02, J  # starts near 1 (far from the target)
    assert logs[0].samples == 5 and logs[0].metrics["diag/J_pred"] < logs[0].metrics["diag/J_prev"]
    assert abs(logs[1].metrics["diag/J_pred"] - J[2]) < 0.1  # the model's prediction is close to the truth
    assert logs[1].metrics["target_distance"] < logs[0].metrics["target_distance"]


def test_time_invariant_controller_improves_and_stays_time_invariant():
    task = LinearTask()
    algo = PILCO(task, {**SMALL, "controller": "time_invariant"}, {}, 5, np.random.default_rng(1))
    c = algo.conds[0]
    J0 = task.true_cost(c.ctrl, c.target, c.W)
    algo.iterate()
    assert task.true_cost(c.ctrl, c.target, c.W) < J0 - 0.2
    np.testing.assert_array_equal(c.ctrl.K, np.broadcast_to(c.ctrl.K[0], c.ctrl.K.shape))


def test_state_dict_is_plain_and_resumes_identically():
    cfg = {"gp_points": 60, "gp_maxiter": 20, "policy_maxiter": 5}
    a = PILCO(LinearTask(), cfg, {}, 3, np.random.default_rng(2))
    a.iterate()
    state = a.state_dict()

    def plain(v):
        if isinstance(v, dict):
            return all(isinstance(k, str) and plain(x) for k, x in v.items())
        if isinstance(v, list):
            return all(plain(x) for x in v)
        return isinstance(v, (np.ndarray, int, float, bool, str, type(None)))

    assert plain(state)
    b = PILCO(LinearTask(), cfg, {}, 3, np.random.default_rng(99))
    b.load_state_dict(state)
    la, lb = a.iterate(), b.iterate()
    np.testing.assert_array_equal(a.conds[0].ctrl.K, b.conds[0].ctrl.K)
    assert la.metrics["cost"] == lb.metrics["cost"] and la.iteration == lb.iteration == 1


# -- bad input -------------------------------------------------------------------------------
@pytest.mark.parametrize("cfg, word", [({"gp_pointz": 10}, "gp_pointz"), ({"gp_points": 0}, "gp_points"),
                                       ({"controller": "rbf"}, "controller"), ({"cost_width": -1.0}, "cost_width"),
                                       ({"process_noise": "yes"}, "process_noise")])
def test_bad_config_is_one_line(cfg, word):
    with pytest.raises(ValueError) as e:
        PILCO(LinearTask(), cfg, {}, 5, np.random.default_rng(0))
    assert word in str(e.value) and "\n" not in str(e.value)


def test_refuses_high_dimensional_tasks_by_config():
    task = LinearTask(dX=24)
    task.name = "bigarm"
    with pytest.raises(ValueError) as e:
        PILCO(task, {}, {}, 5, np.random.default_rng(0))
    msg = str(e.value)
    assert "bigarm" in msg and "max_state_dim=20" in msg and "\n" not in msg
    PILCO(task, {"max_state_dim": 24, "gp_points": 10}, {}, 5, np.random.default_rng(0))  # the key decides


# -- tasks and the CLI ----------------------------------------------------------------------
def test_point_cost_target_by_inverse_kinematics():
    from gpsexp.tasks import make_task
    from omegaconf import OmegaConf
    from gpsexp.paths import conf_dir

    task = make_task(OmegaConf.load(conf_dir() / "task" / "reach2d.yaml"))
    cond = task.conditions[0]
    xs, W = saturating_target(task, cond, PILCOConfig(cost_width=0.25))
    tip = task.kinematics(xs[None, None], cond, jacobian=False)["point"][0, 0]
    np.testing.assert_allclose(tip, cond.target, atol=1e-6)
    assert np.all(np.linalg.eigvalsh(W[:2, :2]) > 0) and np.all(W[2:] == 0)
    assert G.saturating_cost(cond.x0, xs, W) == pytest.approx(1 - np.exp(-0.5 / 0.25 ** 2))


def _cli(args, tmp_path):
    env = dict(os.environ)
    env.pop("MLFLOW_TRACKING_URI", None)
    return subprocess.run([sys.executable, "-m", "gpsexp.cli", f"output_root={tmp_path}", *args],
                          capture_output=True, text=True, env=env, timeout=900)


def test_cli_refuses_the_octopus_in_one_line(tmp_path):
    p = _cli(["task=octopus", "algo=pilco", "seeds=1", "iterations=1"], tmp_path)
    assert p.returncode == 2
    err = p.stderr.strip().splitlines()
    assert len(err) == 1 and "octopus" in err[0] and "max_state_dim" in err[0], p.stderr


def test_cli_end_to_end_on_reach2d(tmp_path):
    from mlflow.tracking import MlflowClient

    p = _cli(["task=reach2d", "algo=pilco", "prior=none", "samples=2", "iterations=2", "seeds=1", "n_jobs=1",
              "render_every=0", "algo.gp_points=30", "algo.gp_maxiter=10", "algo.policy_maxiter=2"], tmp_path)
    assert p.returncode == 0, p.stderr[-3000:]
    c = MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}")
    runs = c.search_runs([c.get_experiment_by_name("gpsexp").experiment_id])
    child = [r for r in runs if r.data.tags.get("gpsexp.role") == "seed"][0]
    rid = child.info.run_id
    assert sorted((m.step, m.value) for m in c.get_metric_history(rid, "samples")) == [(1, 2.0), (2, 4.0)]
    for key in ("target_distance", "eval_target_distance", "cost", "diag/J_pred", "diag/J_act",
                "time/fit_s", "time/opt_s", "time/iteration_s"):
        assert len(c.get_metric_history(rid, key)) == 2, key
    assert child.data.tags["algo"] == "pilco"


def test_one_step_propagation_against_monte_carlo():
    """PILCO's state update x' = x + delta(x, u) under x ~ N(m, S), u = K x + k + noise: the
    propagated covariance against Monte Carlo through the GP's predictive distribution. The
    dynamics delta = 0.5 x (plus u) correlate x and delta strongly, so Cov[x, delta] + Cov[delta, x]
    is most of S' (without it S' would be about S + 0.25 S instead of 2.25 S)."""
    from gpsexp.algos.pilco import _step

    rng = np.random.default_rng(5)
    n = 60
    Xin = np.column_stack([rng.uniform(-2, 2, n), rng.uniform(-1, 1, n)])  # (x, u)
    D = (0.5 * Xin[:, 0] + 0.2 * Xin[:, 1])[:, None] + 0.01 * rng.standard_normal((n, 1))
    hyp, _ = G.fit_hyperparameters(Xin, D, maxiter=200)
    gp = G.GP(Xin, D, hyp)
    f64 = lambda v: torch.tensor(v, dtype=torch.float64)  # noqa: E731
    m, S = f64([0.3]), f64([[0.09]])
    K, k, cov = f64([[0.5]]), f64([0.1]), f64([[0.01]])
    m1, S1 = (v.detach().numpy() for v in _step(gp, True, 1, m, S, K, k, cov))
    N = 200_000
    x = 0.3 + 0.3 * rng.standard_normal(N)
    u = 0.5 * x + 0.1 + 0.1 * rng.standard_normal(N)
    mean, var = (a.numpy() for a in gp.predict(np.column_stack([x, u])))
    sn = np.sqrt(gp.sn2.numpy())
    d = mean[:, 0] + np.sqrt(np.maximum(var[:, 0], 0)) * rng.standard_normal(N) + sn[0] * rng.standard_normal(N)
    xn = x + d
    se_m, se_v = xn.std() / np.sqrt(N), (xn - xn.mean()).__pow__(2).std() / np.sqrt(N)
    assert abs(m1[0] - xn.mean()) < 5 * se_m
    assert abs(S1[0, 0] - xn.var()) < 5 * se_v + 1e-4
    assert S1[0, 0] > 1.8 * 0.09  # the cross-covariance terms are in it


def test_moment_matching_without_noise_is_the_latent_function(toy_gp):
    """noise=False: the moments of h(x~) itself. Against Monte Carlo of the latent predictive
    distribution (no sn2 term), and equal to noise=True minus diag(sn2), with the same mean and
    input-output covariance."""
    rng = np.random.default_rng(6)
    mu, Sig = np.array([0.4, -0.2, 0.3]), np.diag([0.2, 0.1, 0.3])
    Mn, Sn, Cn = (v.numpy() for v in G.moment_match(toy_gp, torch.tensor(mu), torch.tensor(Sig), noise=True))
    M0, S0, C0 = (v.numpy() for v in G.moment_match(toy_gp, torch.tensor(mu), torch.tensor(Sig), noise=False))
    np.testing.assert_allclose(Sn - S0, np.diag(toy_gp.sn2.numpy()), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(M0, Mn, rtol=1e-12)
    np.testing.assert_allclose(C0, Cn, rtol=1e-12)
    N = 200_000
    xs = rng.multivariate_normal(mu, Sig, N)
    m, v = (a.numpy() for a in toy_gp.predict(xs))
    y = m + np.sqrt(np.maximum(v, 0)) * rng.standard_normal(m.shape)
    yc = y - y.mean(0)
    terms = yc[:, :, None] * yc[:, None, :]
    est, se = terms.mean(0), terms.std(0) / np.sqrt(N)
    assert np.all(np.abs(est - S0) < 5 * se), (est, S0, se)
    assert np.any(np.abs(est - Sn) > 5 * se)  # the noisy moments are not the latent ones here


def test_fit_hyperparameters_recovers_known_ones_and_is_a_stationary_point():
    """Data drawn from a GP with known SE-ARD hyperparameters (numpy, not gpsexp.gp): the fit
    recovers them (relevant length-scale and noise within a factor 1.6, the irrelevant input's
    length-scale much longer), and its NLML is at a minimum: nudging the relevant length-scale, the
    signal or the noise variance by +-5% in log raises it."""
    rng = np.random.default_rng(11)
    n = 150
    X = rng.uniform(-3, 3, (n, 2))
    ell, sf2, sn2 = np.array([0.8, 50.0]), 1.5, 0.01  # input 1 is irrelevant
    Kf = _np_kernel(X, X, ell, sf2) + 1e-9 * np.eye(n)
    y = np.linalg.cholesky(Kf) @ rng.standard_normal(n) + np.sqrt(sn2) * rng.standard_normal(n)
    hyp, nlml = G.fit_hyperparameters(X, y[:, None], maxiter=200)
    got_ell = np.exp(hyp.log_ell[0])
    assert 0.8 / 1.6 < got_ell[0] < 0.8 * 1.6 and got_ell[1] > 5 * got_ell[0]
    assert sn2 / 1.6 < np.exp(hyp.log_sn2[0]) < sn2 * 1.6
    assert 0.3 < np.exp(hyp.log_sf2[0]) < 5.0
    theta = np.concatenate([hyp.log_ell[0], hyp.log_sf2, hyp.log_sn2])

    def f(th):
        return float(G.neg_log_marginal_likelihood(X, y[:, None], torch.tensor(th[:2])[None], torch.tensor(th[2:3]),
                                                   torch.tensor(th[3:4])).sum())

    base = f(theta)
    assert base == pytest.approx(nlml, rel=1e-6, abs=1e-6)
    for i in (0, 2, 3):  # the relevant length-scale, the signal and the noise variance
        for h in (0.05, -0.05):
            th = theta.copy()
            th[i] += h
            assert f(th) > base - 1e-6, (i, h)
