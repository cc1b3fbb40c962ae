"""The S-step mechanisms beyond Algorithm 1 (algos/policy_search.py): DART's noise from the
network's measured error, DAgger's labels by the clock and by the nearest phase, the kept best
policy, the shared step multiplier, the per-phase fit diagnostics, and their bad values."""
import numpy as np
import pytest
from omegaconf import OmegaConf

from gpsexp import trajopt
from gpsexp.algos.gps import GPS
from gpsexp.algos.mdgps import MDGPS
from gpsexp.config import compose
from gpsexp.lingauss import LinearGaussianController
from gpsexp.policy.diagnostics import fit_quality, fit_quality_by_phase
from gpsexp.policy.labels import phase_steps, phase_targets
from gpsexp.tasks import make_task

CONDS = "task.conditions=[{qpos:[0.3,0.4]},{qpos:[-0.2,0.9]}] task.test_conditions=[{qpos:[0.05,0.65]}]"


def _setup(*extra, algo="gps"):
    cfg = OmegaConf.to_container(compose(["task=reach2d", f"algo={algo}", "prior=gmm", *(["+preset=gps_dual"] if algo == "gps" else []),
                                          *CONDS.split(), *extra]),
                                 resolve=True)
    return make_task(cfg["task"]), cfg["algo"], cfg["prior"]


def _s_step_inputs(alg, monkeypatch):
    """The S-step's inputs on 3 fresh samples per condition ({"obs", "mu"} as train_policy gets
    them, without training) and those samples."""
    import gpsexp.policy as policy_mod

    got = {}
    monkeypatch.setattr(policy_mod, "train_policy",
                        lambda pol, obs, mu, prec, wt, **kw: got.update(obs=obs, mu=mu) or {"loss_after": 0.0, "iterations": 0})
    batches = [lt.sample(3) for lt in alg.trajs]
    alg.train_policy(batches, [lt.ctrl for lt in alg.trajs], first=False)
    return got, batches


# -- DART ------------------------------------------------------------------------------------
def test_dart_noise_is_the_networks_measured_error_covariance():
    """A network whose error against its targets is known (a constant bias b plus a gain error D on
    the state): the measured covariance is E[(b + D x)(b + D x)^T] over the controllers' noise-free
    rollout states; the DART rollouts then sample with C_t + scale * that covariance."""
    cfg = OmegaConf.to_container(compose(["task=reach2d", "algo=gps", "prior=gmm", "+preset=gps_dual", "algo.dart.scale=2.0",
                                          "algo.dart.samples=3", "task.conditions=[{qpos:[0.3,0.4]}]"]),
                                 resolve=True)
    task = make_task(cfg["task"])
    alg = GPS(task, cfg["algo"], cfg["prior"], 3, np.random.default_rng(0))
    alg.iterate()
    c = alg.targets[0]
    ev = alg.trajs[0].evaluate()
    X = ev.X  # (1, T, dX)
    rng = np.random.default_rng(1)
    b, D = np.array([0.3, -0.2]), 0.1 * rng.normal(size=(2, task.dX))

    class Known:  # the targets' law plus the known error, as a function of the observed state
        def mean(self, O):
            return np.einsum("tux,ntx->ntu", c.K, O) + c.k + b + np.einsum("ux,ntx->ntu", D, O)

    assert task.observe(X) is X  # reach2d's policy sees the whole state
    alg.measure_error(Known(), {alg.trajs[0].cond.label: ev})
    err = (b + np.einsum("ux,ntx->ntu", D, X)).reshape(-1, 2)
    np.testing.assert_allclose(alg.dart_cov[0], err.T @ err / len(err), rtol=1e-10, atol=1e-14)
    # the extra rollouts draw their noise with C_t + scale * the measured covariance
    seen = []
    lt = alg.trajs[0]
    sample0 = lt.sample
    lt.sample = lambda n, widen=None, rng=None: seen.append(widen) or sample0(n, widen=widen, rng=rng)
    alg.dart_cov[0] = np.diag([0.5, 0.25])
    alg.sample_extra([2.0 * C for C in alg.dart_cov])
    np.testing.assert_allclose(seen[0], np.diag([1.0, 0.5]))
    assert alg.extra_samples == 3 and len(alg.dart_states[0]) == 2


def test_dart_widens_the_sampling_controllers_covariance_exactly():
    """LocalTrajectory.sample with ``widen``: u = K x + k + chol(C_t + W) xi, the same noise
    sequence as without W (a second controller with that covariance reproduces it)."""
    from gpsexp.sampling import sample_controller, smooth_noise

    task, algo, prior = _setup()
    alg = GPS(task, algo, prior, 3, np.random.default_rng(0))
    lt = alg.trajs[0]
    W = np.array([[0.2, 0.05], [0.05, 0.1]])
    rng_a, rng_b = np.random.default_rng(5), np.random.default_rng(5)
    got = lt.sample(2, widen=W, rng=rng_a)
    xi = smooth_noise(rng_b, 2, task.T, task.dU, lt.cfg.noise_sigma, lt.cfg.noise_renormalize)
    wide = LinearGaussianController(lt.ctrl.K, lt.ctrl.k, lt.ctrl.cov + W[None])
    want = sample_controller(task, lt.cond, wide, xi)
    np.testing.assert_array_equal(got.X, want.X)
    np.testing.assert_array_equal(got.U_cmd, want.U_cmd)


# -- DAgger labels ----------------------------------------------------------------------------
def _ctrl(T=5, dU=1, dX=2, seed=0):
    rng = np.random.default_rng(seed)
    return LinearGaussianController(rng.normal(size=(T, dU, dX)), rng.normal(size=(T, dU)),
                                    np.repeat(np.eye(dU)[None] * 0.5, T, 0) + 0.1 * np.arange(T)[:, None, None])


def test_dagger_labels_by_the_clock_and_by_the_nearest_phase_against_a_hand_computation():
    """A linear toy: nominal rollout x_t = (t, 0); a policy state near (3.2, 0) at its own step 1.
    By the clock its label is K_1 x + k_1; by phase the nominal's nearest step is 3 (distances
    scaled by the nominal's spread: dimension 1 is constant, so it does not count)."""
    from gpsexp.policy.diagnostics import controller_targets

    c = _ctrl()
    nominal = np.stack([np.arange(5.0), np.zeros(5)], axis=1)  # (T, dX)
    X = np.array([[[0.1, 0.0], [3.2, 0.4], [1.9, -3.0]]])  # (1, 3, 2): a policy rollout's first 3 steps
    mu, prec = controller_targets(c, X, slice(0, 3))
    np.testing.assert_allclose(mu[0, 1], c.K[1] @ X[0, 1] + c.k[1])
    np.testing.assert_allclose(prec[0, 1], np.linalg.inv(c.cov[1]))
    np.testing.assert_array_equal(phase_steps(X[0], nominal), [0, 3, 2])
    pmu, pprec = phase_targets(c, X[0], X[0], nominal)
    for i, tau in enumerate([0, 3, 2]):
        np.testing.assert_allclose(pmu[i], c.K[tau] @ X[0, i] + c.k[tau], rtol=1e-12)
        np.testing.assert_allclose(pprec[i], np.linalg.inv(c.cov[tau]), rtol=1e-12)


def test_dagger_states_join_the_s_step_with_their_labels(monkeypatch):
    """The policy's own rollouts (dagger.samples per condition, from their own stream) are kept
    for dagger.iterations iterations, count as samples and enter the S-step: the newest at every
    step, the earlier ones at every augment_stride-th step (as the earlier samples)."""
    task, algo, prior = _setup("algo.dagger.samples=2", "algo.dagger.iterations=2", "algo.augment_iterations=0")
    alg = GPS(task, algo, prior, 3, np.random.default_rng(0))
    logs = [alg.iterate() for _ in range(3)]
    assert all(log.samples == 2 * 3 + 2 * 2 for log in logs)
    assert [len(s) for s in alg.dagger_states] == [2, 2]
    got, batches = _s_step_inputs(alg, monkeypatch)
    T = task.T
    s = alg.augment_stride  # the newest DAgger states at every step, the earlier ones at every s-th (offset 1)
    older = len(range(1, T, s))
    assert len(got["obs"]) == 2 * (3 * T + 2 * T + 2 * older)
    c, Xg = alg.trajs[0].ctrl, alg.dagger_states[0][0]
    np.testing.assert_allclose(got["mu"][3 * T + 5], c.K[5] @ Xg[0, 5] + c.k[5], rtol=1e-12)
    Xo = alg.dagger_states[0][1]  # one iteration older: steps 1, 1 + s, ...
    law = c.K[1 + 2 * s] @ Xo[0, 1 + 2 * s] + c.k[1 + 2 * s]
    np.testing.assert_allclose(got["mu"][5 * T + 2], task.applied_actions(law), rtol=1e-12)  # clip_targets


# -- perturbed states (the controllers' gains at synthetic states) ------------------------------
def test_perturbed_states_spread_is_the_samples_std_times_scale():
    """Each copy is X + scale * s_t * xi, s_t the per-step, per-dimension std of the N samples: on
    many copies the empirical std of (copy - X) / s_t is scale, its mean 0; a dimension the samples
    do not spread in is never perturbed."""
    from gpsexp.algos.policy_search import perturbed_states

    rng = np.random.default_rng(0)
    X = rng.standard_normal((6, 4, 3)) * np.array([1.0, 0.1, 0.0])
    copies = perturbed_states(X, 400, 0.5, np.random.default_rng(1))
    sd = X.std(axis=0)
    D = np.stack(copies) - X
    np.testing.assert_allclose((D[..., :2] / sd[..., :2]).std(axis=(0, 1, 2)), 0.5, rtol=0.02)
    assert abs((D[..., :2] / sd[..., :2]).mean()) < 0.01
    assert np.all(D[..., 2] == 0.0)


def test_perturbed_states_join_the_s_step_labelled_by_the_controllers_law(monkeypatch):
    """perturb.copies=2: the S-step gets 2 more copies of the samples' states, labelled by K_t x' +
    k_t at the perturbed states x' (no rollouts: the sample count is unchanged); the streams depend
    on the seed, the iteration, the condition and the part only (the same draw after a resume);
    the earlier iterations' states are copied too, at their steps and weights."""
    from gpsexp.algos.local import PERTURB_NOISE, spawn
    from gpsexp.algos.policy_search import perturbed_states

    task, algo, prior = _setup("algo.perturb.copies=2", "algo.perturb.scale=0.7", "algo.augment_iterations=0",
                               "algo.clip_targets=false", "algo.policy.clock=0")
    alg = GPS(task, algo, prior, 3, np.random.default_rng(0))
    logs = [alg.iterate() for _ in range(2)]
    assert all(log.samples == 2 * 3 for log in logs)
    got, batches = _s_step_inputs(alg, monkeypatch)
    T = task.T
    assert len(got["obs"]) == 2 * 3 * T * 3
    Xc = perturbed_states(batches[0].X, 2, 0.7, spawn(np.random.default_rng(0), PERTURB_NOISE, alg.iteration, 0, 0))
    c = alg.trajs[0].ctrl
    np.testing.assert_allclose(got["obs"][3 * T + 7], task.observe(Xc[0][0, 7]), rtol=1e-12)
    np.testing.assert_allclose(got["mu"][2 * 3 * T + T + 9], c.K[9] @ Xc[1][1, 9] + c.k[9], rtol=1e-12)

    task, algo, prior = _setup("algo.perturb.copies=1", "algo.augment_iterations=1", "algo.augment_stride=2")
    alg = GPS(task, algo, prior, 3, np.random.default_rng(0))
    alg.iterate()
    parts = alg.training_parts(0, alg.trajs[0].sample(3))
    assert [(X.shape[0], ts, w) for X, ts, w, _ in parts] == [(3, slice(None), 1.0), (3, slice(0, None, 2), 2.0),
                                                              (3, slice(None), 1.0), (3, slice(0, None, 2), 2.0)]
    np.testing.assert_allclose(parts[3][0].std(axis=0) > 0, parts[1][0].std(axis=0) > 0)


# -- the kept best policy -----------------------------------------------------------------------
def test_keep_best_keeps_the_best_training_iterate_and_never_selects_by_the_test_metric():
    """A fake evaluation whose training metric falls then rises (best at iteration 2) while the test
    metric is best at iteration 4: the kept policy is iteration 2's, its value and iteration are
    logged, the checkpoint and the final model carry it."""
    task, algo, prior = _setup("algo.keep_best=true")
    alg = GPS(task, algo, prior, 3, np.random.default_rng(0))
    train = [0.5, 0.1, 0.3, 0.4]
    test = [0.9, 0.8, 0.7, 0.01]
    weights = []
    real = alg._evaluate_policy

    def fake(npol):
        out = real(npol)
        i = alg.iteration
        for label, b in out.items():
            b.metric = np.array([test[i] if label.startswith("test") else train[i]])
        weights.append(alg.policy.to_arrays())
        return out

    alg._evaluate_policy = fake
    logs = [alg.iterate() for _ in range(4)]
    assert [lg.metrics["best_policy_target_distance"] for lg in logs] == [0.5, 0.1, 0.1, 0.1]
    assert [lg.metrics["best_policy_iteration"] for lg in logs] == [1, 2, 2, 2]
    kept = alg.run_policy().to_arrays()
    for k, v in weights[1].items():
        np.testing.assert_array_equal(kept[k], v)
    snap = alg.snapshot()
    assert snap["best_iteration"] == 2
    np.testing.assert_array_equal(snap["best_policy"]["log_std"], weights[1]["log_std"])
    module, _ = alg.models()["policy"]
    np.testing.assert_array_equal(module.to_arrays()["log_std"], weights[1]["log_std"])
    # without keep_best the run's policy is the last one
    task, algo, prior = _setup("algo.keep_best=false")
    other = GPS(task, algo, prior, 3, np.random.default_rng(0))
    other.iterate()
    assert other.run_policy() is other.policy and "best_policy" not in other.snapshot()


def test_keep_best_survives_a_checkpoint_round_trip():
    from gpsexp.checkpoint import dumps, loads

    task, algo, prior = _setup("algo.keep_best=true")
    a = GPS(task, algo, prior, 3, np.random.default_rng(2))
    a.iterate()
    a.iterate()
    b = GPS(task, algo, prior, 3, np.random.default_rng(9))
    b.load_state_dict(loads(dumps(a.state_dict())))
    assert b.best["iteration"] == a.best["iteration"] and b.best["value"] == a.best["value"]
    la, lb = a.iterate().metrics, b.iterate().metrics
    assert {k: v for k, v in la.items() if not k.startswith("time/")} == \
        {k: v for k, v in lb.items() if not k.startswith("time/")}


# -- the shared step multiplier -----------------------------------------------------------------
def test_shared_step_multiplier_from_the_summed_improvements_by_hand():
    """Two conditions with J_prev, J_pred, J_act (10, 6, 8) and (4, 3, 5): summed predicted 5 and
    actual 1, change 5 / (2 (5 - 1)) = 0.625; each condition's own rule would give 1.0 and 0.1667."""
    from gpsexp.algos.local import shared_adapt

    task, algo, prior = _setup("algo.shared_step=true", "algo.min_step_mult=0.01", algo="mdgps")
    alg = MDGPS(task, algo, prior, 3, np.random.default_rng(0))
    for lt in alg.trajs:
        lt.step_mult = 2.0
    diags = [{"J_prev": 10.0, "J_pred": 6.0, "J_act": 8.0}, {"J_prev": 4.0, "J_pred": 3.0, "J_act": 5.0}]
    shared_adapt(alg.trajs, diags)
    assert [lt.step_mult for lt in alg.trajs] == [pytest.approx(2.0 * 0.625)] * 2
    own = [trajopt.adapt_step(d["J_prev"], d["J_pred"], d["J_act"], 2.0, min_mult=0.01, max_mult=3.0) for d in diags]
    assert own[0] != own[1] and own[0] != pytest.approx(1.25)
    # in the loop: one value for all conditions, whatever their own improvements
    logs = [alg.iterate() for _ in range(3)]
    assert len({lt.step_mult for lt in alg.trajs}) == 1 and logs[-1].metrics["diag/step_mult"] == alg.trajs[0].step_mult


# -- per-phase diagnostics ----------------------------------------------------------------------
def test_fit_quality_by_phase_against_a_hand_computation():
    """Two rollouts of 4 steps, one action: halves of the horizon; in the first half the prediction
    is exact (R^2 1, error 0), in the second it misses every target by 1 (rms 1, error = P)."""
    mu = np.array([[[0.0], [2.0], [1.0], [3.0]], [[1.0], [3.0], [0.0], [2.0]]])  # (2, 4, 1)
    pred = mu.copy()
    pred[:, 2:] += 1.0
    prec = np.full((2, 4, 1, 1), 2.0)
    first, second = fit_quality_by_phase(pred, mu, prec, parts=2)
    assert first == {"r2": 1.0, "error": 0.0, "rms": 0.0}
    assert second["rms"] == pytest.approx(1.0) and second["error"] == pytest.approx(2.0)
    sst = ((np.array([1.0, 3.0, 0.0, 2.0]) - 1.5) ** 2).sum()  # the second half's targets
    assert second["r2"] == pytest.approx(1.0 - 4.0 / sst)
    whole = fit_quality(pred.reshape(-1, 1), mu.reshape(-1, 1), prec.reshape(-1, 1, 1))
    assert whole["error"] == pytest.approx(1.0)


def test_the_per_quarter_diagnostics_are_logged():
    task, algo, prior = _setup()
    m = GPS(task, algo, prior, 3, np.random.default_rng(0)).iterate().metrics
    for q in (1, 2, 3, 4):
        assert np.isfinite(m[f"diag/policy_error_on_policy_q{q}"]) and f"diag/policy_fit_r2_q{q}" in m


# -- bad values ---------------------------------------------------------------------------------
@pytest.mark.parametrize("override, message", [
    ("algo.dart.scale=-1", "algo.dart.scale=-1.0 is not allowed: use a number >= 0"),
    ("algo.dart.samples=1.5", "algo.dart.samples='1.5' is not allowed: use an integer"),
    ("algo.dagger.label=when", "algo.dagger.label='when' is not allowed: use one of clock, phase"),
    ("algo.dagger.iterations=0", "algo.dagger.iterations=0 is not allowed: use an integer >= 1"),
    ("algo.keep_best=3", "algo.keep_best=3 is not allowed: use true or false"),
    ("algo.ent_reg_schedule=[0.1,1.5]", "algo.ent_reg_schedule=[0.1, 1.5] is not allowed: use null or a non-empty"),
    ("algo.dart.width=2", "unknown config key 'algo.dart.width'"),
])
def test_bad_values_are_one_line(override, message):
    from gpsexp.config import ConfigError, check_overrides

    with pytest.raises(ConfigError) as exc:
        check_overrides(["task=reach2d", "algo=gps", override])
    assert str(exc.value).startswith(message) and "\n" not in str(exc.value), str(exc.value)
