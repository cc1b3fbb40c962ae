"""The ``algo=`` group: one dataclass per algorithm, each default written once, here.

``_target_`` names the class that ``hydra.utils.instantiate`` builds; ``name`` is the option's
name (the MLflow tag ``algo``). Inheritance mirrors the algorithms': GPS and MDGPS share the
trajectory optimizer's keys (``LQRConfig``) and the policy-search keys (``PolicySearchConfig``);
the baselines share ``EpisodicConfig``.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, List, Optional

from gpsexp import checks as c
from gpsexp.schema.fields import inherit, opt
from gpsexp.schema.policy import PolicyConfig

__all__ = ["LQRConfig", "PolicySearchConfig", "GPSConfig", "MDGPSConfig", "ILQGConfig", "EpisodicConfig",
           "REPSConfig", "REPSPseudoConfig", "RWRConfig", "RWRNNConfig", "CEMConfig", "CEMNNConfig",
           "PILCOConfig", "DARTConfig", "DAggerConfig", "DUAL_RULES", "POLICY_KL_FORMS", "POLICY_PRIORS",
           "DAGGER_LABELS"]

DUAL_RULES = ("paper", "before_update", "excess", "reference")
POLICY_KL_FORMS = ("paper", "reference")
POLICY_PRIORS = ("auto", "gmm", "none")


def _auto_or(check):
    allowed = f"auto or {c.describe(check)}"
    fn = lambda v: None if v == "auto" or check(v) is None else allowed  # noqa: E731
    fn.allowed = allowed
    return fn


@dataclass
class LQRConfig:
    """Trajectory optimization under unknown dynamics (Section 3): "ours" in Figure 1."""

    _target_: str = "gpsexp.algos.lqr.LQR"
    name: str = opt("lqr", "the option's name (MLflow tag algo)")
    kl_step: float = opt(0.2, "epsilon per time step; the KL bound is kl_step * step_mult * T", c.positive)
    min_step_mult: float = opt(1.0, "floor of the adapted step_mult (the reference: 0.01, which freezes "
                                    "the swimmer: the predicted improvement is biased upwards)", c.positive)
    max_step_mult: float = opt(10.0, "ceiling of the adapted step_mult", c.positive)
    init_eta: float = opt(1.0, "first dual variable eta of the KL step", c.positive)
    noise_sigma: float = opt(2.0, "temporal smoothing of the exploration noise, in time steps", c.nonnegative)
    noise_renormalize: bool = opt(True, "renormalize the smoothed noise to unit variance", c.boolean)
    regularization: float = opt(1.0e-6, "added to the [x, u] block of the dynamics fit", c.nonnegative)
    eta_min: float = opt(1.0e-8, "lower end of the dual search on eta", c.positive)
    eta_max: float = opt(1.0e16, "upper end of the dual search on eta", c.positive)

    def cross_checks(self):
        if self.min_step_mult > self.max_step_mult:
            yield "min_step_mult", f"{self.min_step_mult!r} is above max_step_mult={self.max_step_mult!r}"
        if self.eta_min >= self.eta_max:
            yield "eta_min", f"{self.eta_min!r} is not below eta_max={self.eta_max!r}"


DAGGER_LABELS = ("clock", "phase")


@dataclass
class DARTConfig:
    """DART (Laskey et al. 2017): rollouts of the controllers with their noise widened by the
    network's own measured error, labelled by the controllers' law K_t x + k_t, join the S-step."""

    scale: float = opt(0.0, "noise covariance C_t + scale * E[(pi(x) - K_t x - k_t)(...)^T], the error measured "
                            "on the controllers' noise-free rollouts after the last S-step; 0: off", c.nonnegative)
    samples: int = opt(0, "extra such rollouts per condition and iteration (they count as samples); 0: the "
                          "iteration's own samples are drawn with the widened noise (the dynamics fit sees them)",
                       c.nonnegative_int)
    iterations: int = opt(3, "iterations whose extra rollouts the S-step keeps", c.positive_int)


@dataclass
class DAggerConfig:
    """DAgger: the network's own rollouts (with its noise), their states aggregated over iterations
    and labelled by the current controllers, join the S-step."""

    samples: int = opt(0, "policy rollouts per condition and iteration (they count as samples); 0: off",
                       c.nonnegative_int)
    iterations: int = opt(3, "iterations whose policy states the S-step keeps", c.positive_int)
    label: str = opt("clock", "clock: K_t x + k_t at the rollout's own step t; phase: at the step of the "
                              "controller's noise-free rollout nearest to x (a periodic task)",
                     c.one_of(*DAGGER_LABELS))


@dataclass
class PerturbConfig:
    """The controllers' feedback gains taught at synthetic states (Mordatch et al. 2015): copies of
    the S-step's sample states (this iteration's and the relabelled earlier ones), each state
    perturbed by ``scale`` times its samples' spread at its step, labelled by the controllers' law
    K_t x + k_t; no rollouts (no samples)."""

    copies: int = opt(0, "perturbed copies of each sample state per iteration; 0: off", c.nonnegative_int)
    scale: float = opt(1.0, "the perturbation's std in units of the samples' state std at each step and "
                            "state dimension", c.positive)


@dataclass
class PolicySearchConfig(LQRConfig):
    """What GPS and MDGPS share: the network, its data and the policy linearization's prior."""

    augment_iterations: Any = opt("auto", "previous iterations whose states, relabelled by the current "
                                          "controllers, join the policy's training set (Appendix A); auto: "
                                          "3 with a prior or <= 10 samples, else 0",
                                  _auto_or(c.nonnegative_int))
    augment_stride: int = opt(4, "the o-th earlier iteration's states enter at every augment_stride-th "
                                 "step, weighted augment_stride (1: every step)", c.positive_int)
    policy_prior: str = opt("auto", "prior of the policy linearization: gmm (Appendix A) or none; auto: "
                                    "gmm when prior=gmm", c.one_of(*POLICY_PRIORS))
    policy_prior_iterations: int = opt(20, "EM iterations (warm-started) of the policy prior per refit",
                                       c.positive_int)
    clip_targets: bool = opt(True, "the S-step's targets K_t x + k_t clipped to the actuator range (what the "
                                   "plant applies)", c.boolean)
    keep_best: bool = opt(True, "keep the policy of the iteration with the best noise-free metric on the "
                                "training conditions (never the test ones) as the run's policy", c.boolean)
    shared_step: bool = opt(False, "one step multiplier for all conditions, from their summed predicted and "
                                   "actual improvements (the reference's MDGPS)", c.boolean)
    ent_reg_schedule: Optional[List[float]] = opt(None, "the policy's entropy penalty per iteration, log-linear "
                                                        "over schedule_iterations (null: policy.ent_reg)",
                                                  c.optional(c.each(c.number_in(0.0, 1.0, hi_open=True), 1)))
    schedule_iterations: int = opt("${oc.select:iterations,20}", "iterations the schedules span (default: "
                                                                  "the run's)", c.positive_int)
    dart: DARTConfig = opt(DARTConfig(), "DART rollouts for the S-step")
    dagger: DAggerConfig = opt(DAggerConfig(), "DAgger states for the S-step")
    perturb: PerturbConfig = opt(PerturbConfig(), "synthetic states around the samples for the S-step")
    policy: PolicyConfig = opt(PolicyConfig(), "the network and its training")


@dataclass
class GPSConfig(PolicySearchConfig):
    """Guided policy search under unknown dynamics (Algorithm 1, Section 4, Appendix A)."""

    _target_: str = "gpsexp.algos.gps.GPS"
    name: str = opt("gps", "the option's name (MLflow tag algo)")
    alpha: float = opt(0.0, "dual step: lambda_t += alpha KL_t(pi || p_i) each iteration (0: the policy term's "
                            "weight stays lambda0; the paper's 10 stalls the controllers on our costs: "
                            "+preset=gps_paper; +preset=gps_dual: 0.01)", c.nonnegative)
    lambda0: float = opt(0.01, "initial lambda_{i,t} (the reference's init_pol_wt; with alpha = 0 the policy "
                               "term's fixed weight)", c.nonnegative)
    policy_kl: str = opt("paper", "paper: KL(pi || p) as in Appendix A; reference: KL(p || pi), the "
                                  "reference's C-step (no state marginals under the fitted dynamics)",
                         c.one_of(*POLICY_KL_FORMS))
    kl_inner_iterations: int = opt(30, "per-step fixed point between C_t and the mean (paper form)",
                                   c.positive_int)
    kl_passes: int = opt(3, "backward/forward passes for the state marginals in the paper form's C-step",
                         c.positive_int)
    dual_update: str = opt("paper", "paper: step 6 after the C-step; before_update: after the S-step; "
                                    "excess: only the KL beyond one trust-region step; reference: the "
                                    "reference's BADMM rule", c.one_of(*DUAL_RULES))
    relative_lambda: bool = opt(False, "lambda relative to the trust region (the policy term weighs "
                                       "lambda_t at every eta)", c.boolean)
    inner_iterations: int = opt(1, "S-step / C-step passes per iteration on the same samples (the "
                                   "reference's 4); the dual step runs once, in the last", c.positive_int)
    lg_step_schedule: List[float] = opt([1.0e-4, 1.0e-3, 1.0e-2, 1.0e-2],
                                        "dual_update=reference: its additive step, log-linear over "
                                        "schedule_iterations", c.each(c.positive, min_len=1))
    augment_iterations: Any = inherit(PolicySearchConfig, "augment_iterations", 10)
    augment_stride: int = inherit(PolicySearchConfig, "augment_stride", 1)
    perturb: PerturbConfig = opt(PerturbConfig(copies=4), "synthetic states around the samples for the S-step "
                                                          "(GPS: 4 copies, the controllers' gains)")
    policy: PolicyConfig = opt(PolicyConfig(clock=4, hidden=[256, 256], activation="relu", optimizer="adam",
                                            batch_size=256, init_steps=10000, steps=3000),
                               "the network and its training (GPS: 2x256 relu with Adam on minibatches of "
                               "256, the clock as input; +preset=gps_dual and the paper's presets: the "
                               "paper's 40 softplus units with LBFGS)")


@dataclass
class MDGPSConfig(PolicySearchConfig):
    """Mirror descent GPS (Montgomery & Levine 2016; the reference's ALG_MDGPS): each controller's KL
    step anchored at the policy's linearization, then the policy fitted to the new controllers."""

    _target_: str = "gpsexp.algos.mdgps.MDGPS"
    name: str = opt("mdgps", "the option's name (MLflow tag algo)")
    kl_step: float = opt(1.0, "epsilon per time step (the reference's MDGPS example: 1.0)", c.positive)
    min_step_mult: float = opt(0.5, "floor of the adapted step_mult (the reference's MDGPS example)",
                               c.positive)
    max_step_mult: float = opt(3.0, "ceiling of the adapted step_mult (the reference's MDGPS example)",
                               c.positive)
    sample_on_policy: bool = opt(False, "on-policy MDGPS: from the second iteration the policy, with its "
                                        "own noise, collects each condition's rollouts", c.boolean)
    policy: PolicyConfig = opt(PolicyConfig(clock=4), "the network and its training (MDGPS: the clock as "
                                                      "input, clock=4: docs/experiments/hole_spread.md)")


@dataclass
class ILQGConfig:
    """iLQG on the true MuJoCo model (Tassa, Erez & Todorov 2012): Figure 1's "iLQG, true model"."""

    _target_: str = "gpsexp.algos.ilqg.ILQG"
    name: str = opt("ilqg", "the option's name (MLflow tag algo)")
    mu_init: float = opt(1.0, "Levenberg-Marquardt regularization, initial value", c.nonnegative)
    mu_factor: float = opt(1.6, "geometric factor of the mu schedule", c.number_in(1.0, lo_open=True))
    mu_min: float = opt(1.0e-6, "below it mu = 0", c.positive)
    mu_max: float = opt(1.0e10, "above it iLQG stops", c.positive)
    regularization: str = opt("control", "control: Quu + mu I; state: Vxx + mu I", c.one_of("control", "state"))
    line_search_steps: int = opt(11, "backtracking steps on the feed-forward term", c.positive_int)
    alpha_min: float = opt(1.0e-3, "smallest line-search step", c.number_in(0.0, 1.0, lo_open=True))
    z_min: float = opt(0.0, "accept a step if actual / expected improvement > z_min",
                       c.number_in(0.0, 1.0, hi_open=True))
    tol: float = opt(1.0e-7, "stop on a relative improvement below tol", c.nonnegative)
    tol_grad: float = opt(1.0e-4, "stop when the feed-forward step is below tol_grad", c.nonnegative)
    max_retries: int = opt(20, "backward pass + line search attempts per iteration", c.positive_int)
    output_var: float = opt(1.0e-4, "covariance output_var * I of the output controller", c.positive)
    clip_actions: bool = opt(True, "forward passes clip u to the actuator ranges", c.boolean)
    init_noise: float = opt("${oc.select:task.algo_defaults.ilqg.init_noise,0.0}",
                            "std of a smoothed random perturbation of the initial feed-forward (a task may "
                            "set its own: task.algo_defaults.ilqg.init_noise)", c.nonnegative)

    def cross_checks(self):
        if self.mu_max <= self.mu_min:
            yield "mu_max", f"{self.mu_max!r} is not above mu_min={self.mu_min!r}"


@dataclass
class EpisodicConfig:
    """What the weighted-refit baselines share (REPS, RWR, CEM)."""

    _target_: str = "gpsexp.algos.weighted.RWR"
    name: str = opt("rwr", "the option's name (MLflow tag algo)")
    policy: str = opt("lingauss", "lingauss: linear-Gaussian controllers (Figure 1); nn: the network of "
                                  "algo=gps (Figure 2)", c.one_of("lingauss", "nn"))
    noise_sigma: float = opt(0.0, "temporal smoothing of the exploration noise (steps); white noise: the "
                                  "per-step refit reads smoothed noise as feedback", c.nonnegative)
    noise_renormalize: bool = opt(True, "renormalize the smoothed noise to unit variance", c.boolean)
    ridge: float = opt(1.0e-6, "regression ridge on the change of K_t", c.nonnegative)
    cov_floor: float = opt(1.0e-8, "added to the refit action covariance", c.nonnegative)
    gain_ess: float = opt(2.0, "refit the gains K_t only when the weights' ESS >= gain_ess * (dX + 1)",
                          c.nonnegative)
    dof_correction: bool = opt(True, "C_t / (1 - p / ESS): the residual degrees-of-freedom correction",
                               c.boolean)


@dataclass
class NetworkFitConfig(EpisodicConfig):
    """The network (``policy: nn``) and its weighted maximum-likelihood refit."""

    fit_iterations: int = opt(50, "policy=nn: LBFGS iterations of each weighted ML refit", c.positive_int)
    min_std: float = opt(1.0e-4, "policy=nn: floor of the refit policy std", c.positive)
    network: PolicyConfig = opt(PolicyConfig(), "policy=nn: the network of algo=gps")


@dataclass
class REPSDualConfig:
    """The REPS dual's keys (REPS and REPS (20 + 500))."""

    epsilon: float = opt(0.5, "KL bound per iteration (nats)", c.positive)
    eta_min: float = opt(1.0e-8, "lower bound of the dual's eta, in units of std(returns)", c.positive)
    eta_max: float = opt(1.0e16, "upper bound of the dual's eta", c.positive)

    def cross_checks(self):
        if self.eta_max <= self.eta_min:
            yield "eta_max", f"{self.eta_max!r} is not above eta_min={self.eta_min!r}"


@dataclass
class REPSConfig(NetworkFitConfig, REPSDualConfig):
    """Episodic REPS (Peters et al. 2010) on the controllers of Figure 1."""

    _target_: str = "gpsexp.algos.reps.REPS"
    name: str = opt("reps", "the option's name (MLflow tag algo)")


@dataclass
class REPSPseudoConfig(EpisodicConfig, REPSDualConfig):
    """"REPS (20 + 500)": REPS on the real rollouts plus pseudo-rollouts through fitted dynamics."""

    _target_: str = "gpsexp.algos.reps.REPSPseudo"
    name: str = opt("reps_pseudo", "the option's name (MLflow tag algo)")
    policy: str = opt("lingauss", "only lingauss: the pseudo-rollouts run linear-Gaussian controllers",
                      c.one_of("lingauss"))
    pseudo_samples: int = opt(500, "pseudo-rollouts per iteration (the paper's 500; 0: plain REPS)", c.nonnegative_int)
    regularization: float = opt(1.0e-6, "added to the [x, u] block of the dynamics fit", c.nonnegative)


@dataclass
class RWRConfig(NetworkFitConfig):
    """Reward-weighted regression: weights exp(beta (R_n - max R) / std(R))."""

    _target_: str = "gpsexp.algos.weighted.RWR"
    name: str = opt("rwr", "the option's name (MLflow tag algo)")
    beta: float = opt(1.0, "temperature in standard deviations of the return", c.positive)


@dataclass
class RWRNNConfig(RWRConfig):
    """Figure 2: RWR on the network policy (algo=rwr policy=nn under its own name)."""

    name: str = opt("rwr_nn", "the option's name (MLflow tag algo)")
    policy: str = opt("nn", "lingauss or nn (the network)", c.one_of("lingauss", "nn"))


@dataclass
class CEMConfig(NetworkFitConfig):
    """The cross-entropy method: the ceil(elite_fraction N) cheapest rollouts get weight 1."""

    _target_: str = "gpsexp.algos.weighted.CEM"
    name: str = opt("cem", "the option's name (MLflow tag algo)")
    elite_fraction: float = opt(0.2, "share of the rollouts kept as elites", c.number_in(0.0, 1.0, lo_open=True))


@dataclass
class CEMNNConfig(CEMConfig):
    """Figure 2: CEM on the network policy (algo=cem policy=nn under its own name)."""

    name: str = opt("cem_nn", "the option's name (MLflow tag algo)")
    policy: str = opt("nn", "lingauss or nn (the network)", c.one_of("lingauss", "nn"))


@dataclass
class PILCOConfig:
    """PILCO (Deisenroth & Rasmussen 2011): GP dynamics, analytic moment matching, L-BFGS."""

    _target_: str = "gpsexp.algos.pilco.PILCO"
    name: str = opt("pilco", "the option's name (MLflow tag algo)")
    gp_points: int = opt(100, "GP training transitions, drawn anew each iteration from all so far",
                         c.positive_int)
    gp_maxiter: int = opt(100, "L-BFGS-B iterations of the marginal likelihood", c.positive_int)
    policy_maxiter: int = opt(50, "L-BFGS-B iterations of the controller", c.positive_int)
    controller: str = opt("time_varying", "time_varying (K_t, k_t: Figure 1's class) or time_invariant",
                          c.one_of("time_varying", "time_invariant"))
    cost_width: float = opt(0.5, "sigma_c of the saturating cost, relative to the initial state's distance",
                            c.positive)
    joint_weight: float = opt(0.1, "point costs: joint-space term added to J*^T J*", c.nonnegative)
    ik_iterations: int = opt(200, "damped Gauss-Newton steps of the inverse kinematics that places q*",
                             c.positive_int)
    process_noise: bool = opt(True, "add the GP noise variances to the propagated state covariance", c.boolean)
    noise_sigma: float = opt(2.0, "exploration noise of the real rollouts: smoothing in time steps",
                             c.nonnegative)
    noise_renormalize: bool = opt(True, "renormalize the smoothed noise to unit variance", c.boolean)
    checkpoint_steps: bool = opt(True, "recompute each step's graph in the backward pass (memory O(T))",
                                 c.boolean)
    max_state_dim: int = opt(20, "refuse tasks with more state dimensions (the moment matching is "
                                 "O(dX^2 n^2 (dX + dU)) per step)", c.positive_int)
