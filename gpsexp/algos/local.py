"""Per-condition state of the Section 3 trajectory optimizer, shared by ``algo=lqr`` and ``algo=gps``.

A ``LocalTrajectory`` holds one condition's linear-Gaussian controller p(u|x), its dual variable
eta, the step multiplier, the model fitted at the previous iteration (for the step adaptation),
the dynamics prior (built from the ``prior`` config with ``hydra.utils.instantiate``) and its
own random streams. Its methods are the steps of an iteration:
``sample`` (rollouts with smoothed noise), ``fit`` (cost expansion + dynamics fit, Sec. 3.2),
``adapt`` (epsilon from predicted vs actual improvement, Sec. 3.1) and ``update`` (the KL step,
with the policy term of Appendix A when given).

Random streams (common random numbers): every consumer draws from its own generator, spawned
from the seed by a fixed key (``spawn``), so two configurations with the same seed see the same
exploration noise whatever else they draw (e.g. a GMM prior's initialization).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from gpsexp import lqg, trajopt
from gpsexp.lingauss import LinearGaussianController, LinearGaussianDynamics, QuadraticCost
from gpsexp.sampling import sample_controller, sample_policy, smooth_noise

__all__ = ["LocalTrajectory", "build_prior", "spawn", "trajectory_objective", "shared_adapt", "step_metrics"]

# Keys of the random streams spawned from the seed (see ``spawn``).
NOISE, DYNAMICS_PRIOR, POLICY_INIT, POLICY_PRIOR = 0, 1, 2, 3
DART_NOISE, DAGGER_NOISE = 4, 5  # the S-step's extra rollouts (algos.policy_search)
PERTURB_NOISE = 6  # the S-step's synthetic states (algos.policy_search, per iteration and condition)


def spawn(rng: np.random.Generator, *key: int) -> np.random.Generator:
    """An independent generator for one consumer, derived from rng's seed and a fixed key.

    Uses rng's SeedSequence (np.random.default_rng(seed) has one) with spawn_key extended by key,
    so the stream depends only on the seed and the key, not on what other streams draw.
    """
    ss = getattr(rng.bit_generator, "seed_seq", None)
    if not isinstance(ss, np.random.SeedSequence):
        raise ValueError("rng: expected a generator made by np.random.default_rng(seed)")
    child = np.random.SeedSequence(ss.entropy, spawn_key=tuple(ss.spawn_key) + tuple(int(k) for k in key),
                                   pool_size=ss.pool_size)
    return np.random.default_rng(child)


def build_prior(prior_cfg, rng: np.random.Generator):
    """The dynamics prior of one condition: its config (``gpsexp.schema.priors``) built with
    ``hydra.utils.instantiate`` (``update(X, U)``, ``fit_dynamics(X, U, regularization)``)."""
    from gpsexp.tasks import build

    return build(prior_cfg, rng=rng)


def trajectory_objective(ctrl: LinearGaussianController, dyn: LinearGaussianDynamics,
                         cost: QuadraticCost, policy: lqg.PolicyTerm | None = None,
                         marginals=None) -> float:
    """Laplace estimate of the objective: sum_t E[l_t] (+ sum_t lambda_t KL(pi || p) with a policy
    term, Appendix A) under ctrl's forward marginals (computed unless given)."""
    mu, sigma = lqg.forward(dyn, ctrl) if marginals is None else marginals
    J = float(lqg.expected_cost(cost, mu, sigma).sum())
    if policy is not None and policy.active:
        J += float(policy.lam @ policy.kl(ctrl, mu, sigma))
    return J


@dataclass
class _Model:
    """The controller that produced a batch, with the dynamics and cost fitted to that batch, the
    policy term it was updated with, and J_pred: the objective the KL step predicted for the new
    controller under this model."""

    ctrl: LinearGaussianController
    dyn: LinearGaussianDynamics
    cost: QuadraticCost
    J_pred: float
    policy: lqg.PolicyTerm | None = None

    def state_dict(self) -> dict:
        d = {"ctrl": self.ctrl.state_dict(), "dyn": self.dyn.state_dict(),
             "cost": {"Cm": self.cost.Cm, "cv": self.cost.cv, "cc": self.cost.cc},
             "J_pred": self.J_pred}
        if self.policy is not None:
            d["policy"] = {"lin": self.policy.lin.state_dict(), "lam": self.policy.lam,
                           "form": self.policy.form, "inner_iterations": self.policy.inner_iterations,
                           "tol": self.policy.tol, "passes": self.policy.passes}  # commit keeps it in cost units
        return d

    @classmethod
    def from_state_dict(cls, d: dict) -> "_Model":
        policy = None
        if d.get("policy") is not None:
            p = dict(d["policy"])
            policy = lqg.PolicyTerm(LinearGaussianController.from_state_dict(p.pop("lin")), **p)
        return cls(LinearGaussianController.from_state_dict(d["ctrl"]),
                   LinearGaussianDynamics.from_state_dict(d["dyn"]), QuadraticCost(**d["cost"]),
                   float(d["J_pred"]), policy)


class LocalTrajectory:
    """One condition's trajectory distribution p_i and everything the KL step carries over.

    cfg: the trajectory optimizer's keys (``schema.LQRConfig`` or a config that extends it;
    kl_step is epsilon per time step: the bound is kl_step * step_mult * T); prior_cfg: the
    ``prior`` config. rng: the seed's generator; this condition's noise and prior streams are
    spawned from it with the condition index m.
    """

    def __init__(self, task, m: int, cfg, prior_cfg, rng: np.random.Generator):
        self.task, self.m, self.cond = task, m, task.conditions[m]
        self.cfg = cfg
        self.noise_rng = spawn(rng, NOISE, m)
        self.prior = build_prior(prior_cfg, spawn(rng, DYNAMICS_PRIOR, m))
        self.ctrl = task.init_controller(self.cond)
        self.eta = float(cfg.init_eta)
        self.slope = trajopt.FIRST_SLOPE  # d log KL / d log eta of the last step: the dual search's first extrapolation
        self.step_mult = 1.0
        self.prev: _Model | None = None

    # -- the steps of an iteration -------------------------------------------------------
    def _noise(self, N: int) -> np.ndarray:
        """N smoothed standard-normal exploration sequences (N, T, dU) from this condition's stream."""
        task, cfg = self.task, self.cfg
        return smooth_noise(self.noise_rng, N, task.T, task.dU, cfg.noise_sigma, cfg.noise_renormalize)

    def sample(self, N: int, widen: np.ndarray | None = None, rng: np.random.Generator | None = None):
        """N rollouts of the current controller with smoothed exploration noise (SampleBatch);
        ``widen`` (dU, dU) PSD: the noise covariance C_t + widen instead of C_t (DART); ``rng``: draw
        the noise from this stream instead of the condition's own."""
        ctrl = self.ctrl if widen is None else LinearGaussianController(self.ctrl.K, self.ctrl.k,
                                                                        self.ctrl.cov + widen[None])
        noise = self._noise(N) if rng is None else smooth_noise(rng, N, self.task.T, self.task.dU,
                                                                self.cfg.noise_sigma, self.cfg.noise_renormalize)
        return sample_controller(self.task, self.cond, ctrl, noise, kinematics=True)

    def sample_policy(self, policy, N: int, rng: np.random.Generator | None = None):
        """N rollouts of a stationary policy (``NumpyPolicy``) with its own noise, smoothed as the
        controller's (on-policy sampling: these are then the condition's samples); ``rng``: draw
        the noise from this stream instead of the condition's own."""
        noise = self._noise(N) if rng is None else smooth_noise(rng, N, self.task.T, self.task.dU,
                                                                self.cfg.noise_sigma, self.cfg.noise_renormalize)
        return sample_policy(self.task, self.cond, policy, noise, kinematics=True)

    def evaluate(self):
        """One noise-free rollout of the controller's mean (not a training sample)."""
        return sample_controller(self.task, self.cond, self.ctrl, np.zeros((1, self.task.T, self.task.dU)))

    def fit(self, batch) -> tuple[LinearGaussianDynamics, QuadraticCost]:
        """Quadratic cost expansion around the samples and the dynamics fit (Sec. 3.2)."""
        if getattr(batch, "kin", None) is not None:  # the sampler's kinematics pass (any object with X, U fits)
            cost = self.task.cost_expansion(batch.X, batch.U, self.cond, kin=batch.kin)
        else:
            cost = self.task.cost_expansion(batch.X, batch.U, self.cond)
        self.prior.update(batch.X, batch.U)
        return self.prior.fit_dynamics(batch.X, batch.U, self.cfg.regularization), cost

    def adapt(self, dyn: LinearGaussianDynamics, cost: QuadraticCost,
              current: LinearGaussianController | None = None, update: bool = True) -> dict | None:
        """Adapt step_mult from the previous step's predicted vs actual improvement (Sec. 3.1).

        J_prev: the previous step's anchor (the controller it was constrained to) under its model;
        J_pred: the controller that step produced, under that same model, as the KL step
        predicted; J_act: ``current`` (default: the current controller, i.e. what the step
        produced) under the newly fitted model. A value whose forward pass overflowed (an unstable
        fitted closed loop) is +inf: J_act = +inf shrinks the step by the rule's smallest change,
        an infinite J_prev or J_pred (the previous model diverged) leaves it unchanged, since there
        is no improvement to compare. With a policy term all three include it (the
        previous step's lambda and policy linearization). MDGPS passes the policy linearizations
        as anchor and current (the reference's Laplace step rule). ``update=False``: the values only
        (``shared_adapt`` sets one multiplier for all conditions). Returns the three values (None at
        the first iteration).
        """
        prev = self.prev
        if prev is None:
            return None
        with np.errstate(over="ignore", invalid="ignore"):  # a diverging forward pass: below
            J_prev = trajectory_objective(prev.ctrl, prev.dyn, prev.cost, prev.policy)
            J_act = trajectory_objective(self.ctrl if current is None else current, dyn, cost, prev.policy)
        # a forward pass through an unstable fitted closed loop overflows: +inf (NaN: inf - inf on the way)
        J_prev, J_pred, J_act = (float(v) if np.isfinite(v) else math.inf for v in (J_prev, prev.J_pred, J_act))
        if update and J_prev < math.inf and J_pred < math.inf:  # else the previous model diverged: nothing to compare
            self.step_mult = trajopt.adapt_step(J_prev, J_pred, J_act, self.step_mult,
                                                min_mult=self.cfg.min_step_mult,
                                                max_mult=self.cfg.max_step_mult)
        return {"J_prev": J_prev, "J_pred": J_pred, "J_act": J_act}

    @property
    def epsilon(self) -> float:
        return self.cfg.kl_step * self.step_mult * self.task.T

    def update(self, dyn: LinearGaussianDynamics, cost: QuadraticCost,
               policy: lqg.PolicyTerm | None = None,
               anchor: LinearGaussianController | None = None) -> trajopt.StepResult:
        """The KL-constrained step (Sec. 3.1; with the policy term of Appendix A if given):
        KL(p || anchor) <= epsilon, anchor = the current controller unless given (MDGPS: the
        policy linearization). ``step`` then ``commit``."""
        res = self.step(dyn, cost, policy, anchor)
        self.commit(res, dyn, cost, policy, anchor)
        return res

    def step(self, dyn: LinearGaussianDynamics, cost: QuadraticCost, policy: lqg.PolicyTerm | None = None,
             anchor: LinearGaussianController | None = None) -> trajopt.StepResult:
        """The KL step of ``update`` without changing this trajectory's state (inner S/C
        iterations try several before one is kept)."""
        cfg = self.cfg
        anchor = self.ctrl if anchor is None else anchor
        return trajopt.kl_step(anchor, dyn, cost, self.epsilon, self.eta, eta_min=cfg.eta_min,
                               eta_max=cfg.eta_max, policy=policy, slope=self.slope)

    def hold(self, dyn: LinearGaussianDynamics, cost: QuadraticCost) -> trajopt.StepResult:
        """No step: the current controller kept, as the StepResult of a step of KL 0 (its
        marginals under ``dyn``, non-finite where that model diverges), committed as ``update``
        commits a step. For a condition whose KL step has no positive-definite solution at any
        eta (MDGPS's last resort)."""
        with np.errstate(over="ignore", invalid="ignore"):
            mu, sigma = lqg.forward(dyn, self.ctrl)
        res = trajopt.StepResult(self.ctrl, self.eta, 0.0, 0, False, self.epsilon, mu, sigma, (), self.slope)
        self.commit(res, dyn, cost)
        return res

    def commit(self, res: trajopt.StepResult, dyn: LinearGaussianDynamics, cost: QuadraticCost,
               policy: lqg.PolicyTerm | None = None, anchor: LinearGaussianController | None = None) -> None:
        """Keep a ``step``'s result: the new controller and eta, and the model for the next
        step adaptation (anchor: what the step was constrained to, default the current controller)."""
        anchor = self.ctrl if anchor is None else anchor
        if policy is not None and policy.relative:  # the step adaptation compares objectives in cost units
            policy = replace(policy, lam=policy.weights(res.eta), relative=False)
        with np.errstate(over="ignore", invalid="ignore"):  # non-finite: adapt() handles it
            J_pred = trajectory_objective(res.ctrl, dyn, cost, policy, marginals=(res.mu, res.sigma))
        self.prev = _Model(anchor, dyn, cost, J_pred, policy)
        self.ctrl, self.eta, self.slope = res.ctrl, res.eta, res.slope

    # -- checkpoints ---------------------------------------------------------------------
    def state_dict(self) -> dict:
        return {"ctrl": self.ctrl.state_dict(), "eta": self.eta, "slope": self.slope, "step_mult": self.step_mult,
                "prev": None if self.prev is None else self.prev.state_dict(),
                "prior": self.prior.state_dict(),
                "noise_rng": self.noise_rng.bit_generator.state}

    def load_state_dict(self, d: dict) -> None:
        self.ctrl = LinearGaussianController.from_state_dict(d["ctrl"])
        self.eta = float(d["eta"])
        self.slope = float(d.get("slope", -1.0))  # checkpoints written before the slope was carried: -1
        self.step_mult = float(d["step_mult"])
        self.prev = None if d["prev"] is None else _Model.from_state_dict(d["prev"])
        if d["prior"]:
            self.prior.load_state_dict(d["prior"])
        self.noise_rng.bit_generator.state = d["noise_rng"]


def shared_adapt(trajs: list[LocalTrajectory], diags: list) -> None:
    """One step multiplier for all conditions (``algo.shared_step``; the reference's MDGPS): the
    Section 3.1 rule on the summed J_prev, J_pred and J_act of the conditions whose previous model
    did not diverge (``adapt(..., update=False)`` values; an infinite J_act shrinks the step)."""
    used = [d for d in diags if d is not None and d["J_prev"] < math.inf and d["J_pred"] < math.inf]
    if not used:
        return
    total = {k: sum(d[k] for d in used) for k in ("J_prev", "J_pred", "J_act")}
    cfg = trajs[0].cfg
    mult = trajopt.adapt_step(total["J_prev"], total["J_pred"], total["J_act"], trajs[0].step_mult,
                              min_mult=cfg.min_step_mult, max_mult=cfg.max_step_mult)
    for lt in trajs:
        lt.step_mult = mult


def step_metrics(trajs: list[LocalTrajectory], results: list, diags: list) -> dict:
    """The diag/ metrics of one iteration's KL steps (means over conditions)."""
    out = {"diag/kl": float(np.mean([r.kl for r in results])),
           "diag/eta": float(np.mean([r.eta for r in results])),
           "diag/epsilon": float(np.mean([r.epsilon for r in results])),
           "diag/step_mult": float(np.mean([t.step_mult for t in trajs])),
           "diag/dual_iterations": float(np.mean([r.iterations for r in results])),
           "diag/kl_converged": float(np.mean([r.converged for r in results]))}
    diags = [d for d in diags if d is not None]
    if diags:  # Laplace estimates behind the step adaptation (from the 2nd iteration on)
        for key in ("J_prev", "J_pred", "J_act"):
            out[f"diag/{key}"] = float(np.mean([d[key] for d in diags]))
        out["diag/predicted_improvement"] = out["diag/J_prev"] - out["diag/J_pred"]
        out["diag/actual_improvement"] = out["diag/J_prev"] - out["diag/J_act"]
    return out
