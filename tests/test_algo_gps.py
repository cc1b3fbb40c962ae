"""algo=gps (Algorithm 1) on reach2d: end to end, the dual update, checkpoints, bad input; and the
common random numbers of the per-condition streams."""
import numpy as np
import pytest
from omegaconf import OmegaConf

from gpsexp import lqg
from gpsexp.algos.gps import GPS, action_roughness
from gpsexp.algos.mdgps import MDGPS
from gpsexp.algos.base import prior_config
from gpsexp.algos.local import LocalTrajectory, spawn
from gpsexp.schema import LQRConfig
from gpsexp.config import compose
from gpsexp.tasks import make_task

_DUAL = {"gps": ["+preset=gps_dual"], "mdgps": []}  # GPS with its dual step and the paper's network
CONDS = "task.conditions=[{qpos:[0.3,0.4]},{qpos:[-0.2,0.9]}] task.test_conditions=[{qpos:[0.05,0.65]}]"


def _setup(*extra, samples=5):
    cfg = OmegaConf.to_container(compose(["task=reach2d", "algo=gps", "prior=gmm", "+preset=gps_dual", *CONDS.split(), *extra]),
                                 resolve=True)
    task = make_task(cfg["task"])
    return task, cfg["algo"], cfg["prior"], samples


@pytest.fixture(scope="module")
def run():
    task, algo, prior, N = _setup()
    alg = GPS(task, algo, prior, N, np.random.default_rng(0))
    logs = [alg.iterate() for _ in range(8)]
    return task, alg, logs


def test_policy_cost_falls_and_metrics_are_logged(run):
    task, alg, logs = run
    first, last = logs[0].metrics, logs[-1].metrics
    assert last["policy_cost"] < 0.85 * first["policy_cost"]  # alpha = 10 slows it (README: GPS results)
    assert last["policy_target_distance"] < first["policy_target_distance"]
    for key in ("target_distance", "eval_target_distance", "policy_target_distance", "test_target_distance",
                "policy_kl", "diag/lambda", "time/policy_s", "time/policy_fit_s", "policy_target_distance/train1",
                "test_target_distance/test0", "target_distance/train0"):
        assert key in last and np.isfinite(last[key]), key
    for key in ("diag/policy_fit_r2", "diag/policy_fit_error", "diag/policy_error_on_policy"):
        assert key in last and np.isfinite(last[key]), key
    assert all(log.samples == 2 * 5 for log in logs)  # policy evaluations are not samples
    assert set(logs[0].eval) == {"train0", "train1", "test0"}


def test_fit_diagnostics_are_the_policy_against_its_targets_on_the_controllers_rollouts(run):
    """diag/policy_fit_*: the policy after the S-step against the controllers it fitted, at the
    states of those controllers' noise-free rollouts (never in its training set)."""
    task, alg, logs = run
    npol = alg.policy.numpy_policy()
    err, sq, n = 0.0, 0.0, 0
    for lt, c in zip(alg.trajs, alg.targets):
        X = logs[-1].eval[lt.cond.label].X[0]  # (T, dX): the controller's rollout
        mu = np.einsum("tux,tx->tu", c.K, X) + c.k
        d = mu - npol.mean(task.observe(X))
        err += sum(d[t] @ c.prec[t] @ d[t] for t in range(task.T))
        sq += (d ** 2).sum()
        n += task.T
    assert logs[-1].metrics["diag/policy_fit_error"] == pytest.approx(err / n, rel=1e-9)
    assert logs[-1].metrics["diag/policy_fit_rms"] == pytest.approx(np.sqrt(sq / (n * task.dU)), rel=1e-9)


def test_spread_diagnostics_are_the_conditions_apart_in_what_the_policy_sees(run):
    """diag/spread_q1..q4 (the controllers' noise-free rollouts) and diag/policy_spread_q* (the
    policy's): per step the std across the training conditions of each observed dimension, rms over
    the dimensions, averaged over each quarter of the horizon."""
    task, alg, logs = run
    for name, rollouts in (("spread", logs[-1].eval), ("policy_spread", logs[-1].policy_eval)):
        O = np.stack([task.observe(rollouts[lt.cond.label].X[0]) for lt in alg.trajs])  # (2, T, dO)
        sd = np.sqrt(((O[0] - O[1]) ** 2 / 4).mean(axis=1))  # the std of two values is |a - b| / 2
        for q, part in enumerate(np.array_split(sd, 4), 1):
            assert logs[-1].metrics[f"diag/{name}_q{q}"] == pytest.approx(part.mean(), rel=1e-9)


def _expected_conditional_kl(a, b, mu_x, sigma_x):
    """Per step E_{x ~ N(mu_x, sigma_x)} KL(a(u|x) || b(u|x)) of two linear-Gaussian controllers, by
    the closed form in numpy of tests.test_trajopt_policy (not the code's PolicyTerm.kl)."""
    from tests.test_trajopt_policy import _expected_kl

    return np.array([_expected_kl(mu_x[t], sigma_x[t], a.K[t], a.k[t], a.cov[t], b.K[t], b.k[t], b.cov[t], None)
                     for t in range(a.K.shape[0])])


def test_the_dual_step_against_the_closed_form_kl_whichever_c_step_form():
    """lambda_t += alpha E_x KL(pi || p) (the constraint as Appendix A writes it) under the new
    controller's state marginals, checked against the Gaussian closed form in numpy (not the code's
    PolicyTerm.kl), with the paper form's C-step and with the reference's (algo.policy_kl=reference,
    which minimizes KL(p || pi) in the C-step: the two runs' controllers differ, and the two
    directions of the KL differ)."""
    ctrls = {}
    for form in ("paper", "reference"):
        task, algo, prior, N = _setup("algo.alpha=3.0", "algo.lambda0=0.5", f"algo.policy_kl={form}")
        alg = GPS(task, algo, prior, N, np.random.default_rng(1))
        alg.iterate()
        before = alg.lam.copy()
        alg.iterate()
        ctrls[form] = alg.trajs[0].ctrl
        for m, lt in enumerate(alg.trajs):
            lin = lt.prev.policy.lin
            assert lt.prev.policy.form == form
            mu, sigma = lqg.forward(lt.prev.dyn, lt.ctrl)
            mx, sx = mu[:, :task.dX], sigma[:, :task.dX, :task.dX]
            kl_pi_p = _expected_conditional_kl(lin, lt.ctrl, mx, sx)
            np.testing.assert_allclose(alg.lam[m], before[m] + 3.0 * kl_pi_p, rtol=1e-7, atol=1e-10)
            assert not np.allclose(kl_pi_p, _expected_conditional_kl(lt.ctrl, lin, mx, sx), rtol=1e-3)
    assert not np.allclose(ctrls["paper"].k, ctrls["reference"].k, rtol=1e-6)


@pytest.mark.parametrize("variant", ["gps", "mdgps", "gps-perturb"])
def test_checkpoint_round_trip_is_bit_exact(variant):
    """Two iterations, the state through dumps/loads into an algorithm built from another seed, one
    more iteration on each: the same metrics to the bit (gps-perturb: the perturbed states' streams,
    derived from the run's seed, travel in the state too)."""
    from gpsexp.checkpoint import dumps, loads

    cls, setup = (MDGPS, _setup_md) if variant == "mdgps" else (GPS, _setup)
    task, algo, prior, N = setup(*(["algo.perturb.copies=2"] if variant == "gps-perturb" else []))
    a = cls(task, algo, prior, N, np.random.default_rng(2))
    a.iterate()
    a.iterate()
    b = cls(task, algo, prior, N, np.random.default_rng(99))
    b.load_state_dict(loads(dumps(a.state_dict())))
    la, lb = a.iterate(), b.iterate()
    for k, v in la.metrics.items():
        if not k.startswith("time/"):
            assert lb.metrics[k] == v, k
    if variant != "mdgps":
        np.testing.assert_array_equal(a.lam, b.lam)
    np.testing.assert_array_equal(a.step_weights(), b.step_weights())
    for x, y in zip(a.policy.parameters(), b.policy.parameters()):
        assert np.array_equal(x.detach().numpy(), y.detach().numpy())


@pytest.mark.parametrize("override, match", [
    ("algo.alpha=-1", "alpha"),
    ("algo.policy_kl=badmm", "policy_kl"),
    ("algo.policy.hidden=[0]", "hidden"),
    ("+algo.policy.width=40", r"unknown config key 'algo.policy.width'; allowed: activation, batch_size"),
    ("algo.policy.activation=sigmoid", "activation"),
    ("algo.lambda0=-0.1", "lambda0"),
    ("algo.augment_stride=0", "augment_stride"),
    ("algo.policy.train_dtype=float16", "algo.policy.train_dtype='float16' is not allowed: use one of float32, float64"),
])
def test_bad_input_is_one_line(override, match):
    task, algo, prior, N = _setup(override)
    with pytest.raises(ValueError, match=match) as exc:
        GPS(task, algo, prior, N, np.random.default_rng(0))
    assert "\n" not in str(exc.value)


def test_task_without_training_conditions_is_refused():
    task, algo, prior, N = _setup()
    task.conditions = []
    with pytest.raises(ValueError, match="no training conditions"):
        GPS(task, algo, prior, N, np.random.default_rng(0))


def test_same_seed_same_noise_whatever_the_prior():
    """Common random numbers: the exploration noise of a condition depends only on the seed."""
    task, _, _, _ = _setup()
    cfg = LQRConfig()
    gmm = LocalTrajectory(task, 1, cfg, prior_config({"name": "gmm"}), np.random.default_rng(7))
    none = LocalTrajectory(task, 1, cfg, prior_config({"name": "none"}), np.random.default_rng(7))
    for _ in range(2):
        b1, b2 = gmm.sample(4), none.sample(4)
        np.testing.assert_array_equal(b1.noise, b2.noise)
        gmm.fit(b1)  # the GMM draws from its own stream
        none.fit(b2)
    other = LocalTrajectory(task, 0, cfg, prior_config({"name": "gmm"}), np.random.default_rng(7))
    assert not np.array_equal(other.sample(4).noise, gmm.sample(4).noise)  # conditions differ


@pytest.mark.parametrize("stride", [1, 5])
def test_augmented_training_set_thins_earlier_iterations_and_keeps_their_weight(monkeypatch, stride):
    """Appendix A's augmentation: this iteration's samples at every step; the o-th earlier
    iteration's states at steps o % stride, o % stride + stride, ..., weighted stride, with the
    actions of the current controller (u = K_t x + k_t, its precision) at exactly those steps."""
    import gpsexp.policy as policy_mod

    task, algo, prior, N = _setup(f"algo.augment_stride={stride}", "algo.augment_iterations=2", "algo.policy.clock=0",
                                  samples=3)  # the observations as the stationary network sees them
    alg = GPS(task, algo, prior, N, np.random.default_rng(0))
    for _ in range(3):
        alg.iterate()
    assert [len(h) for h in alg.history] == [2, 2]
    batches = [lt.sample(N) for lt in alg.trajs]
    got = {}
    monkeypatch.setattr(policy_mod, "train_policy",
                        lambda pol, obs, mu, prec, wt, **kw: got.update(obs=obs, mu=mu, prec=prec, wt=wt)
                        or {"loss_after": 0.0, "iterations": 0})
    T, dU = task.T, task.dU
    alg.lam[1] = 2.0 * alg.lam[0].mean()  # uniform in t for condition 1 (the total weight below)
    alg.train_policy(batches, [lt.ctrl for lt in alg.trajs], first=False)
    rows = []  # (state, t, weight, condition) in the order the training set must have
    for m, (lt, b) in enumerate(zip(alg.trajs, batches)):
        rows += [(b.X[n, t], t, 1.0, m) for n in range(N) for t in range(T)]
        for o, Xh in enumerate(alg.history[m]):
            steps = list(range(o % stride, T, stride))
            rows += [(Xh[n, t], t, float(stride), m) for n in range(len(Xh)) for t in steps]
    assert len(got["wt"]) == len(rows)
    for i in (0, len(rows) // 3, len(rows) // 2, len(rows) - 1, *range(N * T, N * T + 5)):
        x, t, w, m = rows[i]
        c = alg.trajs[m].ctrl
        np.testing.assert_allclose(got["obs"][i], task.observe(x[None])[0])
        # clip_targets (the default): the law clipped to the actuators
        np.testing.assert_allclose(got["mu"][i], task.applied_actions(c.K[t] @ x + c.k[t]), rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(got["prec"][i], c.prec[t])
        assert got["wt"][i] == pytest.approx(w * alg.lam[m, t])
    # each earlier iteration keeps its total weight (condition 1: lambda uniform, stride x T / stride steps)
    assert T % stride == 0
    n1 = sum(r[3] == 1 for r in rows)
    total = N * alg.lam[1].sum() * (1 + len(alg.history[1]))
    assert got["wt"][-n1:].sum() == pytest.approx(total, rel=1e-12)
    assert got["mu"].shape == (len(rows), dU)


def test_spawn_depends_on_seed_and_key_only():
    a = spawn(np.random.default_rng(3), 0, 1).standard_normal(5)
    r = np.random.default_rng(3)
    r.standard_normal(100)  # drawing from the parent does not move the children
    np.testing.assert_array_equal(spawn(r, 0, 1).standard_normal(5), a)
    assert not np.array_equal(spawn(r, 0, 2).standard_normal(5), a)


def test_action_roughness():
    U = np.zeros((2, 4, 1))
    U[:, :, 0] = [0.0, 1.0, 3.0, 3.0]
    assert action_roughness(U) == pytest.approx((1 + 4 + 0) / 3)


# -- algo=mdgps (mirror descent GPS: the KL step anchored at the policy linearization) ----------
def _setup_md(*extra, samples=5):
    cfg = OmegaConf.to_container(compose(["task=reach2d", "algo=mdgps", "prior=gmm", *CONDS.split(), *extra]),
                                 resolve=True)
    return make_task(cfg["task"]), cfg["algo"], cfg["prior"], samples


@pytest.fixture(scope="module")
def md_run():
    task, algo, prior, N = _setup_md()
    alg = MDGPS(task, algo, prior, N, np.random.default_rng(0))
    logs = [alg.iterate() for _ in range(6)]
    return task, alg, logs


def test_mdgps_policy_improves_and_logs_no_lambda(md_run):
    task, alg, logs = md_run
    first, last = logs[0].metrics, logs[-1].metrics
    assert last["policy_cost"] < 0.8 * first["policy_cost"]
    assert last["test_target_distance"] < first["test_target_distance"]
    assert "diag/lambda" not in last and np.isfinite(last["policy_kl"])
    assert all(log.samples == 2 * 5 for log in logs)


def test_mdgps_step_is_anchored_at_the_policy_linearization(monkeypatch):
    """The C-step bounds KL(p_i || pibar_i) by epsilon_i, pibar_i the policy's fit (not the old p_i)."""
    from gpsexp.algos import local

    task, algo, prior, N = _setup_md()
    alg = MDGPS(task, algo, prior, N, np.random.default_rng(3))
    alg.iterate()
    lins, anchors = [], []
    lin0, step0 = alg.linearize, local.trajopt.kl_step
    monkeypatch.setattr(alg, "linearize", lambda *a: lins.extend(lin0(*a)) or lins)
    monkeypatch.setattr(local.trajopt, "kl_step", lambda prev, *a, **k: anchors.append(prev) or step0(prev, *a, **k))
    old = [lt.ctrl for lt in alg.trajs]
    alg.iterate()
    assert len(anchors) == len(lins) == 2
    for lt, lin, anchor, prev_ctrl in zip(alg.trajs, lins, anchors, old):
        assert anchor is lin and anchor is not prev_ctrl
        mu, sigma = lqg.forward(lt.prev.dyn, lt.ctrl)
        kl = lqg.kl_divergence(lt.ctrl, lin, mu, sigma)
        assert kl <= 1.1 * lt.epsilon
        assert lqg.kl_divergence(lt.ctrl, prev_ctrl, mu, sigma) != pytest.approx(kl)


def test_mdgps_step_rule_measures_the_policy_linearizations():
    """MDGPS's step rule (the reference's Laplace rule) compares the policy linearizations: J_act
    is the cost of the new iteration's policy linearization under the newly fitted model (its
    Laplace objective, computed here from the marginals and the expected cost), not of the
    controller."""
    from gpsexp.algos.local import trajectory_objective

    task, algo, prior, N = _setup_md()
    alg = MDGPS(task, algo, prior, N, np.random.default_rng(3))
    alg.iterate()
    seen = {}
    lin0 = alg.linearize
    alg.linearize = lambda *a: seen.setdefault("lins", lin0(*a))
    fit0 = [lt.fit for lt in alg.trajs]
    for i, lt in enumerate(alg.trajs):
        lt.fit = (lambda f, i: lambda b: seen.setdefault(f"model{i}", f(b)))(fit0[i], i)
    log = alg.iterate()
    for i, lin in enumerate(seen["lins"]):
        dyn, cost = seen[f"model{i}"]
        mu, sigma = lqg.forward(dyn, lin)
        expect = float(lqg.expected_cost(cost, mu, sigma).sum())
        assert float(trajectory_objective(lin, dyn, cost, None)) == pytest.approx(expect, rel=1e-9)
    J_act = np.mean([float(lqg.expected_cost(seen[f"model{i}"][1], *lqg.forward(seen[f"model{i}"][0], lin)).sum())
                     for i, lin in enumerate(seen["lins"])])
    assert log.metrics["diag/J_act"] == pytest.approx(J_act, rel=1e-9)


@pytest.mark.parametrize("override, match", [
    ("+algo.alpha=10", "unknown config key 'algo.alpha'"),
    ("algo.policy_prior=badmm", "policy_prior"),
    ("algo.augment_iterations=-1", "augment_iterations"),
])
def test_mdgps_bad_input_is_one_line(override, match):
    task, algo, prior, N = _setup_md(override)
    with pytest.raises(ValueError, match=match) as exc:
        MDGPS(task, algo, prior, N, np.random.default_rng(0))
    assert "\n" not in str(exc.value)


def test_gps_falls_back_to_the_reference_kl_form_when_the_paper_form_has_no_pd_step(monkeypatch, caplog):
    """A condition whose paper-form step has no PD solution at any eta (its marginals diverged)
    takes the reference's KL(p || pi) for that step: retried once with form "reference", committed
    with it, counted in diag/policy_kl_fallbacks and named in a warning; the other condition keeps
    the paper form. A reference-form failure is not retried."""
    from gpsexp.algos import local

    task, algo, prior, N = _setup()
    assert algo["policy_kl"] == "paper"
    alg = GPS(task, algo, prior, N, np.random.default_rng(4))
    alg.iterate()
    step0 = local.trajopt.kl_step
    forms = []

    def kl_step(prev, dyn, cost, eps, eta, *a, policy=None, **k):  # condition 0's first step fails
        forms.append(policy.form)
        if len(forms) == 1:
            raise lqg.NotPositiveDefinite(799, "even at eta_max = 1e+16; the state marginals diverge")
        return step0(prev, dyn, cost, eps, eta, *a, policy=policy, **k)

    monkeypatch.setattr(local.trajopt, "kl_step", kl_step)
    committed = []
    commit0 = local.LocalTrajectory.commit
    monkeypatch.setattr(local.LocalTrajectory, "commit",
                        lambda self, res, dyn, cost, policy=None, anchor=None: (committed.append(policy.form),
                                                                                commit0(self, res, dyn, cost, policy, anchor)))
    with caplog.at_level("WARNING", logger="gpsexp"):
        m = alg.iterate().metrics
    assert forms == ["paper", "reference", "paper"]
    assert committed == ["reference", "paper"]
    assert m["diag/policy_kl_fallbacks"] == 1.0
    assert "train0" in caplog.text and "algo.policy_kl=reference" in caplog.text
    task, algo, prior, N = _setup("algo.policy_kl=reference")
    ref = GPS(task, algo, prior, N, np.random.default_rng(4))
    monkeypatch.setattr(local.trajopt, "kl_step", step0)
    ref.iterate()
    forms.clear()
    monkeypatch.setattr(local.trajopt, "kl_step", kl_step)  # the same failure of the first step
    with pytest.raises(lqg.NotPositiveDefinite):
        ref.iterate()
    assert forms == ["reference"]


def test_mdgps_falls_back_to_the_controller_anchor_when_no_pd_step_exists(monkeypatch, caplog):
    from gpsexp.algos import local

    task, algo, prior, N = _setup_md()
    alg = MDGPS(task, algo, prior, N, np.random.default_rng(4))
    alg.iterate()
    step0 = local.trajopt.kl_step
    own = {id(lt.ctrl) for lt in alg.trajs}
    anchors = []

    def kl_step(prev, *a, **k):  # the anchored step of condition 0 has no PD solution
        anchors.append(prev)
        if len(anchors) == 1:
            assert id(prev) not in own
            raise lqg.NotPositiveDefinite(7, "even at eta_max = 1e+16")
        return step0(prev, *a, **k)

    monkeypatch.setattr(local.trajopt, "kl_step", kl_step)
    old = [lt.ctrl for lt in alg.trajs]
    with caplog.at_level("WARNING", logger="gpsexp"):
        m = alg.iterate().metrics
    assert m["diag/anchor_fallbacks"] == 1.0
    assert anchors[1] is old[0]  # retried, anchored at condition 0's own controller
    assert id(anchors[2]) not in own  # condition 1 keeps the policy anchor
    assert "train0" in caplog.text and "current controller" in caplog.text


def test_mdgps_keeps_the_controller_when_no_anchor_gives_a_pd_step(monkeypatch, caplog):
    """Neither the policy anchor nor the controller's own has a PD step (a fitted model that
    diverges under any controller): that condition keeps its controller for the iteration, the
    run goes on, ``diag/held_steps`` counts it; the other condition steps as usual."""
    from gpsexp.algos import local

    task, algo, prior, N = _setup_md()
    alg = MDGPS(task, algo, prior, N, np.random.default_rng(4))
    alg.iterate()
    step0 = local.trajopt.kl_step
    calls = []

    def kl_step(prev, *a, **k):  # condition 0's two attempts fail
        calls.append(prev)
        if len(calls) <= 2:
            raise lqg.NotPositiveDefinite(7, "even at eta_max = 1e+16")
        return step0(prev, *a, **k)

    monkeypatch.setattr(local.trajopt, "kl_step", kl_step)
    old = [lt.ctrl for lt in alg.trajs]
    eta0 = alg.trajs[0].eta
    with caplog.at_level("WARNING", logger="gpsexp"):
        m = alg.iterate().metrics
    assert len(calls) == 3
    assert m["diag/anchor_fallbacks"] == 1.0 and m["diag/held_steps"] == 1.0
    assert alg.trajs[0].ctrl is old[0] and alg.trajs[0].eta == eta0  # kept, eta as it was
    assert alg.trajs[1].ctrl is not old[1]  # condition 1 stepped
    assert alg.trajs[0].prev.ctrl is old[0]  # the next step adaptation compares from the kept controller
    assert "train0" in caplog.text and "controller is kept" in caplog.text
    alg.iterate()  # and the run goes on


@pytest.mark.parametrize("algo_name", ["gps", "mdgps"])
def test_the_s_step_fits_the_controllers_the_algorithm_names_through_the_observation_map(algo_name, monkeypatch):
    """After iterate, the policy was last fitted (and ``targets`` records) to: for GPS the
    controllers that sampled this iteration (Algorithm 1's S-step comes before the C-step), for
    MDGPS the new ones its C-step produced. The training inputs are what the policy sees, here a
    task whose observe() drops and reorders state dimensions (obs = x[[3, 0]] of x = (q1, q2, v1,
    v2)), the targets K_t x + k_t of the full state."""
    import copy

    import gpsexp.policy as policy_mod

    cfg = OmegaConf.to_container(compose(["task=reach2d", f"algo={algo_name}", "prior=gmm", *_DUAL[algo_name], *CONDS.split(),
                                          "+task.obs_indices=[3,0]", "algo.augment_iterations=0",
                                          "algo.policy.clock=0"]), resolve=True)  # the map alone
    task = make_task(cfg["task"])
    assert task.dO == 2 and task.dX == 4
    cls = GPS if algo_name == "gps" else MDGPS
    alg = cls(task, cfg["algo"], cfg["prior"], 3, np.random.default_rng(0))
    alg.iterate()
    real = policy_mod.train_policy
    got = {}

    def capture(pol, obs, mu, prec, wt, **kw):
        got.update(obs=obs.copy(), mu=mu.copy())
        return real(pol, obs, mu, prec, wt, **kw)

    orig = alg.train_policy
    alg.train_policy = lambda batches, targets, first: (got.update(batches=batches), orig(batches, targets, first))[1]
    monkeypatch.setattr(policy_mod, "train_policy", capture)
    sampling = [copy.deepcopy(lt.ctrl) for lt in alg.trajs]
    alg.iterate()
    new = [lt.ctrl for lt in alg.trajs]
    expect = sampling if algo_name == "gps" else new
    assert not np.allclose(sampling[0].k, new[0].k)  # the controllers did move: the two cases differ
    X = np.concatenate([b.X.reshape(-1, task.dX) for b in got["batches"]])
    np.testing.assert_array_equal(got["obs"], X[:, [3, 0]])
    T, N = task.T, got["batches"][0].X.shape[0]
    for m, (b, c) in enumerate(zip(got["batches"], expect)):
        mu = task.applied_actions(np.einsum("tux,ntx->ntu", c.K, b.X) + c.k)  # clip_targets
        np.testing.assert_allclose(got["mu"][m * N * T:(m + 1) * N * T], mu.reshape(-1, task.dU), rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(alg.targets[m].K, c.K)


def test_gps_step_rule_includes_the_policy_term():
    """GPS's step rule compares the full objective of the C-step: J_prev and J_act are sum_t E[l_t]
    plus sum_t lambda_t KL_t(pi || p) under the previous iteration's lambda and policy
    linearization (Appendix A), computed here from the marginals, the expected cost and the per-step
    KL; with a lambda large enough that the policy term is a sizable part of it."""
    task, algo, prior, N = _setup("algo.alpha=0", "algo.lambda0=5.0")
    alg = GPS(task, algo, prior, N, np.random.default_rng(2))
    alg.iterate()
    lt = alg.trajs[0]
    prev = lt.prev
    term = prev.policy
    mu, sigma = lqg.forward(prev.dyn, prev.ctrl)
    cost_part = float(lqg.expected_cost(prev.cost, mu, sigma).sum())
    dX = task.dX
    policy_part = float(term.lam @ _expected_conditional_kl(term.lin, prev.ctrl, mu[:, :dX], sigma[:, :dX, :dX]))
    assert policy_part > 0.01 * abs(cost_part)
    seen = {}
    adapt0 = lt.adapt
    lt.adapt = lambda dyn, cost, current=None, update=True: seen.setdefault("d", adapt0(dyn, cost, current=current, update=update))
    alg.iterate()
    assert seen["d"]["J_prev"] == pytest.approx(cost_part + policy_part, rel=1e-9)


def test_before_update_measures_the_new_policy_against_the_controllers_it_fitted():
    """algo.dual_update=before_update (the reference's order): after the S-step, lambda_t += alpha
    E_x KL(pi_new || p_sampling) under the sampling controllers' marginals in this iteration's
    model, before the C-step (closed form in numpy)."""
    import copy

    task, algo, prior, N = _setup("algo.alpha=2.0", "algo.lambda0=0.3", "algo.dual_update=before_update")
    alg = GPS(task, algo, prior, N, np.random.default_rng(4))
    alg.iterate()
    before = alg.lam.copy()
    sampling = [copy.deepcopy(lt.ctrl) for lt in alg.trajs]
    alg.iterate()
    for m, (lt, c) in enumerate(zip(alg.trajs, sampling)):
        mu, sigma = lqg.forward(lt.prev.dyn, c)
        kl = _expected_conditional_kl(lt.prev.policy.lin, c, mu[:, :task.dX], sigma[:, :task.dX, :task.dX])
        np.testing.assert_allclose(alg.lam[m], before[m] + 2.0 * kl, rtol=1e-7, atol=1e-10)
        np.testing.assert_array_equal(lt.prev.policy.lam, alg.lam[m])  # the C-step used the raised lambda


def test_the_paper_forms_fixed_point_settings_are_used():
    """kl_inner_iterations and kl_passes reach the C-step's policy term (and change its solution
    when cut to one): same seed, same samples, different controllers."""
    ks = {}
    for inner, passes in ((30, 3), (1, 1)):
        task, algo, prior, N = _setup("algo.lambda0=2.0", f"algo.kl_inner_iterations={inner}", f"algo.kl_passes={passes}")
        alg = GPS(task, algo, prior, N, np.random.default_rng(5))
        alg.iterate()
        alg.iterate()
        term = alg.trajs[0].prev.policy
        assert (term.inner_iterations, term.passes) == (inner, passes)
        ks[inner] = alg.trajs[0].ctrl.k
        assert np.all(np.isfinite(ks[inner]))
    assert not np.allclose(ks[30], ks[1], rtol=1e-8, atol=1e-12)


@pytest.mark.parametrize("clip", [True, False])
def test_clip_targets_clips_the_s_step_targets_to_the_actuator_range_and_only_then(monkeypatch, clip):
    """With ``clip_targets`` every S-step target lies in [action_low, action_high] and equals the
    clipped law; without it the raw law K_t x + k_t is the target (some outside the range here)."""
    import gpsexp.policy as policy_mod

    task, algo, prior, N = _setup(f"algo.clip_targets={str(clip).lower()}", "algo.augment_iterations=0", samples=3)
    alg = GPS(task, algo, prior, N, np.random.default_rng(0))
    for _ in range(3):  # by the third iteration some of the law's actions exceed 5
        alg.iterate()
    batches = [lt.sample(N) for lt in alg.trajs]
    got = {}
    monkeypatch.setattr(policy_mod, "train_policy",
                        lambda pol, obs, mu, prec, wt, **kw: got.update(mu=mu) or {"loss_after": 0.0, "iterations": 0})
    alg.train_policy(batches, [lt.ctrl for lt in alg.trajs], first=False)
    raw = np.concatenate([(np.einsum("tux,ntx->ntu", lt.ctrl.K, b.X) + lt.ctrl.k).reshape(-1, task.dU)
                          for lt, b in zip(alg.trajs, batches)])
    outside = (raw < task.action_low) | (raw > task.action_high)
    assert outside.any()  # the case is not vacuous
    if clip:
        np.testing.assert_array_equal(got["mu"], np.clip(raw, task.action_low, task.action_high))
        assert (got["mu"] >= task.action_low).all() and (got["mu"] <= task.action_high).all()
    else:
        np.testing.assert_allclose(got["mu"], raw, rtol=1e-12, atol=1e-12)
