"""The dual steps of guided policy search (gpsexp.algos.dual): each rule's formula on hand-made
numbers, and its lambda sequence through GPS.iterate against an independent numpy computation of
E_x KL(pi || p) (closed form over the state marginals)."""
import numpy as np
import pytest
from omegaconf import OmegaConf

from gpsexp import lqg
from gpsexp.algos import dual
from gpsexp.algos.gps import GPS
from gpsexp.algos.mdgps import MDGPS
from gpsexp.config import compose
from gpsexp.tasks import make_task

CONDS = "task.conditions=[{qpos:[0.3,0.4]},{qpos:[-0.2,0.9]}] task.test_conditions=[{qpos:[0.05,0.65]}]"


def _setup(*extra, algo="gps"):
    cfg = OmegaConf.to_container(compose(["task=reach2d", f"algo={algo}", "prior=gmm", "iterations=3", *(["+preset=gps_dual"] if algo == "gps" else []),
                                          *CONDS.split(), *extra]), resolve=True)
    return make_task(cfg["task"]), cfg["algo"], cfg["prior"]


def _gauss_kl(a, Ca, b, Cb):
    P = np.linalg.inv(Cb)
    d = b - a
    return 0.5 * (np.trace(P @ Ca) + d @ P @ d - len(a) + np.log(np.linalg.det(Cb) / np.linalg.det(Ca)))


def _expected_kl_steps(pi, p, mu, sigma):
    """(T,) E_{x_t ~ N(mu_t, sigma_t)} KL(pi(u|x_t) || p(u|x_t)), per step, by the closed form of
    a Gaussian KL whose mean difference is linear in x (mean term plus trace term)."""
    dX = pi.K.shape[2]
    out = []
    for t in range(pi.K.shape[0]):
        m, S = mu[t, :dX], sigma[t, :dX, :dX]
        D = pi.K[t] - p.K[t]
        d0 = D @ m + pi.k[t] - p.k[t]
        P = np.linalg.inv(p.cov[t])
        base = _gauss_kl(np.zeros(len(d0)), pi.cov[t], np.zeros(len(d0)), p.cov[t])
        out.append(base + 0.5 * (d0 @ P @ d0 + np.trace(S @ D.T @ P @ D)))
    return np.array(out)


# -- the formulas ------------------------------------------------------------------------------
def test_paper_and_excess_steps_by_hand():
    lam = np.array([[0.1, 0.2, 0.3]])
    kl = np.array([[0.5, 0.05, 0.0]])
    np.testing.assert_allclose(dual.paper_step(lam, kl, 10.0), [[5.1, 0.7, 0.3]])
    # only the KL above eps_t = 0.1 counts: 0.4 at the first step, nothing at the others
    np.testing.assert_allclose(dual.excess_step(lam, kl, 10.0, 0.1), [[4.1, 0.2, 0.3]])


def test_reference_step_doubles_above_and_halves_below_the_spread_by_hand():
    kl = np.array([[0.0, 1.0, 1.0, 1.0, 7.0], [2.0, 2.0, 2.0, 2.0, 2.0]])
    lam = np.full((2, 5), 0.1)
    # row 0: mean 2, std sqrt((4 + 1 + 1 + 1 + 25) / 5) = 2.5298; upper 2 + 0.5 * 2.53 = 3.26 (step 4
    # doubles), lower 2 - 2.53 < 0 (nothing halves); lam + 0.01 kl first. Row 1: std 0, every kl
    # equals mean + 0.5 * 0: all double.
    got = dual.reference_step(lam, kl, lg_step=0.01)
    want0 = [0.1, 0.11, 0.11, 0.11, 2 * (0.1 + 0.07)]
    np.testing.assert_allclose(got[0], want0)
    np.testing.assert_allclose(got[1], 2 * (0.1 + 0.02) * np.ones(5))
    # kl [0, 10, 10, 10, 10]: mean 8, std 4; lower 4 (step 0 halves), upper 10 (the others double)
    got = dual.reference_step(np.ones(5), np.array([0.0, 10, 10, 10, 10]), lg_step=0.0)
    np.testing.assert_allclose(got, [0.5, 2, 2, 2, 2])
    # kl [0, 4, 5, 6, 10]: mean 5, std 3.162; lower 1.84 (step 0 halves), upper 6.58 (step 4 doubles)
    got = dual.reference_step(np.ones(5), np.array([0.0, 4, 5, 6, 10]), lg_step=0.0)
    np.testing.assert_allclose(got, [0.5, 1, 1, 1, 2])


def test_schedule_is_log_linear_over_the_run():
    sch = [1e-4, 1e-3, 1e-2, 1e-2]
    # s = (k + 1) / (K - 1): K = 3 gives s = 0.5 at k = 0 (between 1e-3 at 1/3 and 1e-2 at 2/3), 1 after
    assert dual.schedule(sch, 0, 3) == pytest.approx(np.sqrt(1e-3 * 1e-2))
    assert dual.schedule(sch, 1, 3) == pytest.approx(1e-2)
    assert dual.schedule(sch, 5, 3) == pytest.approx(1e-2)
    assert dual.schedule(0.5, 7, 10) == 0.5


# -- through GPS.iterate --------------------------------------------------------------------------
def _after_kl(lt):
    """KL(pibar || p_new) per step, p_new's marginals under the model the step used."""
    mu, sigma = lqg.forward(lt.prev.dyn, lt.ctrl)
    return _expected_kl_steps(lt.prev.policy.lin, lt.ctrl, mu, sigma)


def _before_kl(lt):
    """KL(pibar || p_sampled) per step (the new policy against the controller it was fitted to)."""
    mu, sigma = lqg.forward(lt.prev.dyn, lt.prev.ctrl)
    return _expected_kl_steps(lt.prev.policy.lin, lt.prev.ctrl, mu, sigma)


@pytest.mark.parametrize("rule", ["paper", "excess", "relative", "before_update", "reference", "relative_before"])
def test_lambda_sequence_of_each_rule_matches_a_hand_computation(rule):
    """relative: the paper's rule with relative_lambda=true; relative_before: before_update with it."""
    relative = rule.startswith("relative")
    name = {"relative": "paper", "relative_before": "before_update"}.get(rule, rule)
    task, algo, prior = _setup(f"algo.dual_update={name}", "algo.alpha=3.0", "algo.lambda0=0.5",
                               "algo.policy_kl=reference", f"algo.relative_lambda={str(relative).lower()}")
    alg = GPS(task, algo, prior, 5, np.random.default_rng(1))
    sch = algo["lg_step_schedule"]
    changed = []
    for it in range(3):
        lam0 = alg.lam.copy()
        alg.iterate()
        for m, lt in enumerate(alg.trajs):
            term = lt.prev.policy  # the term the kept C-step used
            if rule == "relative":  # stored in cost units: eta lambda, eta of the step
                np.testing.assert_allclose(term.lam, lt.eta * lam0[m], rtol=1e-12)
                assert lt.eta > alg.cfg.eta_min
            elif rule == "relative_before":
                np.testing.assert_allclose(term.lam, lt.eta * alg.lam[m], rtol=1e-12)
            elif rule in ("before_update", "reference"):
                np.testing.assert_array_equal(term.lam, alg.lam[m])  # the C-step already saw the new lambda
            else:
                np.testing.assert_array_equal(term.lam, lam0[m])
            if rule in ("paper", "relative"):
                want = lam0[m] + 3.0 * _after_kl(lt)
            elif rule == "excess":
                eps_t = lt.epsilon / task.T  # the epsilon of this step (adapted at the start of the next)
                want = lam0[m] + 3.0 * np.maximum(_after_kl(lt) - eps_t, 0.0)
            elif rule in ("before_update", "relative_before"):
                want = lam0[m] + 3.0 * _before_kl(lt)
            else:
                kl = _before_kl(lt)
                lg = np.exp(np.interp(min((it + 1) / 2, 1.0), np.linspace(0, 1, 4), np.log(sch)))
                want = lam0[m] + lg * kl
                if it >= 1:
                    hi, lo = kl.mean() + 0.5 * kl.std(), kl.mean() - kl.std()
                    want = np.where(kl >= hi, 2 * want, np.where(kl < lo, 0.5 * want, want))
            np.testing.assert_allclose(alg.lam[m], want, rtol=1e-6, atol=1e-10)
        changed.append(not np.array_equal(alg.lam, lam0))
    assert all(changed) if rule != "excess" else any(changed)  # excess: only where KL > eps_t


def test_relative_rule_spends_the_trust_region_where_the_paper_rule_stalls():
    """With a large lambda the paper's rule pins the controllers to the policy (eta falls to its
    floor and the KL step is far inside epsilon); the relative rule, whose policy term scales
    with eta, still takes a step of size epsilon."""
    out = {}
    for rule in ("paper", "relative"):
        task, algo, prior = _setup(f"algo.relative_lambda={str(rule == 'relative').lower()}", "algo.lambda0=50.0",
                                   "algo.alpha=0.0", "algo.policy_kl=reference")
        alg = GPS(task, algo, prior, 5, np.random.default_rng(0))
        logs = [alg.iterate() for _ in range(2)]
        out[rule] = logs[-1].metrics
    assert out["paper"]["diag/kl"] < 0.2 * out["paper"]["diag/epsilon"]
    assert abs(out["relative"]["diag/kl"] - out["relative"]["diag/epsilon"]) <= 0.1 * out["relative"]["diag/epsilon"]


def test_inner_iterations_fit_the_new_controllers_and_step_from_the_sampling_ones():
    task, algo, prior = _setup("algo.inner_iterations=2")
    alg = GPS(task, algo, prior, 5, np.random.default_rng(0))
    sampled = [lt.ctrl for lt in alg.trajs]
    got = []
    orig = alg.train_policy
    alg.train_policy = lambda batches, targets, first: (got.append(list(targets)), orig(batches, targets, first))[1]
    alg.iterate()
    assert len(got) == 2
    assert all(a is b for a, b in zip(got[0], sampled))  # the first S-step: the controllers that sampled
    for lt, c in zip(alg.trajs, got[1]):
        assert lt.prev.ctrl is not c  # the second: the first inner C-step's controllers, not kept ...
        assert lt.prev.ctrl is sampled[alg.trajs.index(lt)]  # ... the kept step is anchored at the sampling one
    assert alg.targets == got[1]


@pytest.mark.parametrize("cls", [GPS, MDGPS])
def test_s_step_targets_are_the_controllers_the_algorithm_names(cls):
    """GPS fits the controllers that sampled (Algorithm 1: step 4 before step 5), MDGPS the new
    ones (the S-step after the C-step)."""
    task, algo, prior = _setup(algo=cls.Config.name)
    alg = cls(task, algo, prior, 5, np.random.default_rng(0))
    for _ in range(2):
        sampled = [lt.ctrl for lt in alg.trajs]
        alg.iterate()
        want = sampled if cls is GPS else [lt.ctrl for lt in alg.trajs]
        assert all(a is b for a, b in zip(alg.targets, want))
        if cls is MDGPS:
            assert all(a is not b for a, b in zip(alg.targets, sampled))


@pytest.mark.parametrize("bad, msg", [
    ("algo.dual_update=sideways", "algo.dual_update='sideways' is not allowed: use one of paper, before_update"),
    ("algo.inner_iterations=0", "algo.inner_iterations=0 is not allowed: use an integer >= 1"),
    ("algo.relative_lambda=3", "algo.relative_lambda=3 is not allowed: use true or false"),
    ("algo.lg_step_schedule=[0.1,-1]", "algo.lg_step_schedule=[0.1, -1.0] is not allowed: use a non-empty list"),
])
def test_bad_dual_options_are_one_line(bad, msg):
    from gpsexp.config import ConfigError, check_overrides

    with pytest.raises(ConfigError, match=msg.replace("[", r"\[").replace("]", r"\]")) as exc:
        check_overrides(["task=reach2d", "algo=gps", bad])
    assert "\n" not in str(exc.value)


def test_the_defaults_and_the_presets_that_keep_the_dual_and_the_papers_network():
    """algo=gps: the policy term's weight fixed at 0.01 (alpha = 0), Appendix A's KL form, the
    controllers' gains at 4 perturbed copies of every state, the 10 earlier iterations at every step,
    a 2x256 relu network with Adam, the clock. +preset=gps_dual keeps the dual step (alpha = 0.01)
    and the paper's network class; the paper's presets (alpha = 10) and the mechanisms' start from it."""
    a = compose(["algo=gps"]).algo
    assert (a.alpha, a.lambda0, a.policy_kl, a.augment_iterations, a.augment_stride, a.perturb.copies) == \
        (0.0, 0.01, "paper", 10, 1, 4)
    assert (list(a.policy.hidden), a.policy.activation, a.policy.optimizer, a.policy.batch_size, a.policy.clock) == \
        ([256, 256], "relu", "adam", 256, 4)

    def paper_net(a):
        return (list(a.policy.hidden), a.policy.activation, a.policy.optimizer, a.perturb.copies, a.augment_stride,
                a.policy_kl, a.lambda0)

    d = compose(["+preset=gps_dual"]).algo
    assert d.name == "gps" and d.alpha == 0.01 and paper_net(d) == ([40], "softplus", "lbfgs", 0, 4, "paper", 0.01)
    for preset in ("gps_paper", "gps_gmm5", "gps_none", "gps_none20"):
        cfg = compose([f"+preset={preset}", "task=octopus"])
        assert cfg.algo.name == "gps" and cfg.algo.alpha == 10.0, preset
        assert paper_net(cfg.algo) == paper_net(d) and cfg.algo.policy.clock == 0, preset
    for preset, alpha in (("gps_badmm", 0.01), ("gps_dart", 0.01), ("gps_dagger", 0.01), ("gps_fixed_lambda", 0.0)):
        m = compose([f"+preset={preset}"]).algo
        assert m.alpha == alpha and paper_net(m) == paper_net(d) and m.policy.clock == 0, preset
