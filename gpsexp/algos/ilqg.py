"""``algo=ilqg``: iterative LQG on the true MuJoCo model (Figure 1's "iLQG, true model" line).

Tassa, Erez & Todorov (2012) style, one condition at a time:

1. derivatives around the nominal trajectory (x̄_t, ū_t): dynamics Jacobians from the task's
   ``linearize(cond, x, u)`` (MuJoCo ``mjd_transitionFD``, centered, chained over the substeps),
   the cost's quadratic expansion from ``task.cost_expansion`` (a ``QuadraticCost`` in absolute
   coordinates, turned into derivatives at z̄_t);
2. backward pass (:func:`backward_pass`) in deviation coordinates with Levenberg-Marquardt
   regularization mu (``regularization: control``: Quu + mu I; ``state``: Vxx + mu I inside
   Quu and Qux, Tassa et al.'s choice), returning K_t, k_t and the expected improvement terms;
3. forward pass on the true model with a backtracking line search on the feed-forward term,
   u_t = ū_t + alpha k_t + K_t (x_t - x̄_t), alpha = 1 ... alpha_min (log-spaced), accepting the
   first alpha whose actual / expected improvement exceeds ``z_min``;
4. mu decreases (geometrically, Tassa's dmu schedule) after an accepted step and increases on a
   non-PD Quu or a failed line search (derivatives are reused: the nominal did not move);
   iLQG stops when the relative improvement falls below ``tol`` (or the feed-forward step below
   ``tol_grad``, or mu exceeds ``mu_max``). Later iterations then log the converged values.

The objective is the task's cost on the nominal actions. With ``clip_actions`` (default) the
forward passes clip the actions to the actuator ranges, so the nominal stays feasible, its
derivatives informative (MuJoCo differences a control one-sided at its limit; beyond it the
column of fu would be zero) and the objective equals the logged cost; without it the commanded
actions may leave the ranges and the objective is the cost on them. The output controller is N(K_t x + ū_t - K_t x̄_t, output_var I): the gains of the last
backward pass around the nominal it produced, whose mean rollout reproduces that nominal
exactly. It is the per-iteration checkpoint artifact (``snapshot``: {"ctrl": [...]}, the same
shape as algo=lqr's), which ``init: {from: <file>}`` in a task config can load.

An iteration uses no sampled rollouts (it logs samples = 0); its metrics are those of the
noise-free rollout of the output controller (``<metric>`` = ``eval_<metric>``, ``cost`` =
``eval_cost``), with ``diag/J`` (the objective), ``diag/lambda`` (mu), ``diag/alpha``,
``diag/predicted_improvement``, ``diag/actual_improvement``, ``diag/backward_passes``,
``diag/converged``, the task's ``metric_extras`` at the top level (the walker's
``fall_fraction``, ``distance_travelled_upright``) and ``time/fit_s`` (derivatives), ``time/opt_s`` (backward passes and line
search), ``time/sample_s`` (the evaluation rollout). The dynamics prior config is irrelevant
(the model is known): any prior is accepted and ignored.
"""
from __future__ import annotations

import logging
import time

import numpy as np
import scipy.linalg

from gpsexp.algos.base import Configured, IterationLog, extras_summary, sample_metrics
from gpsexp.lingauss import LinearGaussianController, QuadraticCost
from gpsexp.algos.local import spawn
from gpsexp.sampling import rollout, sample_controller, smooth_noise
from gpsexp.schema import ILQGConfig

__all__ = ["ILQG", "backward_pass", "derivatives_from_cost", "BackwardResult"]

log = logging.getLogger(__name__)
INIT_NOISE = 10  # key of the initial-perturbation random stream (see algos.local.spawn)

def derivatives_from_cost(cost: QuadraticCost, X: np.ndarray, U: np.ndarray, dX: int):
    """Cost derivatives at z̄_t = [x̄_t; ū_t] of l_t(z) = 1/2 z^T Cm z + z^T cv + cc.

    X (T, dX), U (T, dU) -> (lx (T, dX), lu (T, dU), lxx (T, dX, dX), luu (T, dU, dU), lux (T, dU, dX)).
    """
    Z = np.concatenate([X, U], axis=1)
    g = np.einsum("tij,tj->ti", cost.Cm, Z) + cost.cv
    H = cost.Cm
    return g[:, :dX], g[:, dX:], H[:, :dX, :dX], H[:, dX:, dX:], H[:, dX:, :dX]


class BackwardResult:
    """K (T, dU, dX), k (T, dU), dV (2,) = (sum k^T Qu, 1/2 sum k^T Quu k): the expected change
    of the objective for step alpha is alpha dV[0] + alpha^2 dV[1]; Vxx (T, dX, dX), Vx (T, dX)."""

    def __init__(self, K, k, dV, Vxx, Vx):
        self.K, self.k, self.dV, self.Vxx, self.Vx = K, k, dV, Vxx, Vx


def backward_pass(fx, fu, lx, lu, lxx, luu, lux, mu: float = 0.0, regularization: str = "control"):
    """The iLQG backward pass in deviation coordinates (Tassa et al. 2012, eqs. 5-11).

    fx (T-1, dX, dX), fu (T-1, dX, dU): dynamics Jacobians (no step after the last action);
    l*: cost derivatives at the nominal (``derivatives_from_cost``). With V_T = 0, for t = T-1..0:
    Q = l + f^T V' f (first and second order), Quu~ = Quu + mu I (``control``) or
    Quu~ = Quu + mu fu^T fu, Qux~ = Qux + mu fu^T fx (``state``: Vxx + mu I),
    k = -Quu~^-1 Qu, K = -Quu~^-1 Qux~, V_x = Qx + K^T Quu k + K^T Qu + Qux^T k,
    V_xx = Qxx + K^T Quu K + K^T Qux + Qux^T K.
    Returns a BackwardResult, or the failing time step (int) when Quu~ is not positive definite.
    """
    T, dU, dX = lux.shape
    K = np.zeros((T, dU, dX))
    k = np.zeros((T, dU))
    Vxx_all = np.zeros((T, dX, dX))
    Vx_all = np.zeros((T, dX))
    Vx = np.zeros(dX)
    Vxx = np.zeros((dX, dX))
    dV = np.zeros(2)
    eye = np.eye(dU)
    for t in range(T - 1, -1, -1):
        if t < T - 1:
            A, B = fx[t], fu[t]
            VA, VB = Vxx @ A, Vxx @ B
            Qx, Qu = lx[t] + A.T @ Vx, lu[t] + B.T @ Vx
            Qxx = lxx[t] + A.T @ VA
            Quu = luu[t] + B.T @ VB
            Qux = lux[t] + B.T @ VA
            if regularization == "state":
                Quu_r, Qux_r = Quu + mu * (B.T @ B), Qux + mu * (B.T @ A)
            else:
                Quu_r, Qux_r = Quu + mu * eye, Qux
        else:
            Qx, Qu, Qxx, Quu, Qux = lx[t], lu[t], lxx[t], luu[t], lux[t]
            Quu_r, Qux_r = Quu + mu * eye, Qux
        Quu_r = 0.5 * (Quu_r + Quu_r.T)
        try:
            cf = scipy.linalg.cho_factor(Quu_r, lower=True, check_finite=False)
        except np.linalg.LinAlgError:
            return t
        if not np.all(np.isfinite(cf[0])):
            return t
        kK = -scipy.linalg.cho_solve(cf, np.column_stack([Qu, Qux_r]), check_finite=False)
        k[t], K[t] = kK[:, 0], kK[:, 1:]
        kt, Kt = k[t], K[t]
        dV += (kt @ Qu, 0.5 * kt @ Quu @ kt)
        Vx = Qx + Kt.T @ (Quu @ kt) + Kt.T @ Qu + Qux.T @ kt
        Vxx = Qxx + Kt.T @ Quu @ Kt + Kt.T @ Qux + Qux.T @ Kt
        Vxx = 0.5 * (Vxx + Vxx.T)
        Vxx_all[t], Vx_all[t] = Vxx, Vx
    return BackwardResult(K, k, dV, Vxx_all, Vx_all)


class _Condition:
    """The iLQG state of one condition: nominal (X, U), gains K, objective J, mu schedule."""

    def __init__(self, task, cond, cfg, rng: np.random.Generator | None = None):
        self.task, self.cond, self.cfg = task, cond, cfg
        ctrl = task.init_controller(cond)
        self.K = np.array(ctrl.K, dtype=np.float64)
        ff = ctrl.k
        if cfg.init_noise > 0:  # leave a saddle of the cost (e.g. the straight swimmer at rest)
            ff = ff + cfg.init_noise * smooth_noise(rng, 1, task.T, task.dU, 2.0)[0]
        X, U = rollout(task, cond, lambda t, x: ctrl.K[t] @ x + ff[t])
        self.X, self.U = X, U
        self.J = self.objective(X, U)
        if not np.isfinite(self.J):
            raise ValueError(f"algo=ilqg: the initial controller's rollout of {cond.label} has a non-finite cost")
        self.mu, self.dmu = cfg.mu_init, 1.0
        self.converged, self.failed = False, False
        self.derivs = None  # cached (fx, fu, lx, lu, lxx, luu, lux) around the current nominal

    def objective(self, X: np.ndarray, U: np.ndarray) -> float:
        return float(self.task.cost(X[None], U[None], self.cond).sum())

    def controller(self) -> LinearGaussianController:
        """N(K_t x + ū_t - K_t x̄_t, output_var I): reproduces the nominal as its mean rollout."""
        task = self.task
        k = self.U - np.einsum("tux,tx->tu", self.K, self.X)
        cov = np.repeat(self.cfg.output_var * np.eye(task.dU)[None], task.T, 0)
        return LinearGaussianController(self.K.copy(), k, cov)

    def derivatives(self):
        task, X, U = self.task, self.X, self.U
        T = task.T
        fx = np.empty((T - 1, task.dX, task.dX))
        fu = np.empty((T - 1, task.dX, task.dU))
        for t in range(T - 1):
            fx[t], fu[t] = task.linearize(self.cond, X[t], U[t])
        cost = task.cost_expansion(X[None], U[None], self.cond)
        return (fx, fu, *derivatives_from_cost(cost, X, U, task.dX))

    def forward(self, K, k, alpha) -> tuple[np.ndarray, np.ndarray, float]:
        """Rollout of u = ū + alpha k + K (x - x̄) on the true model: (X, U, J) (J = inf if the
        simulation became unstable)."""
        Xb, Ub = self.X, self.U
        ff = Ub + alpha * k
        try:
            clip = self.task.applied_actions if self.cfg.clip_actions else (lambda u: u)
            X, U = rollout(self.task, self.cond, lambda t, x: clip(ff[t] + K[t] @ (x - Xb[t])))
        except Exception as exc:  # SimulationError: a diverging step is a rejected step
            if type(exc).__name__ != "SimulationError":
                raise
            return Xb, Ub, np.inf
        J = self.objective(X, U)
        return X, U, (J if np.isfinite(J) else np.inf)

    def _increase_mu(self) -> None:
        f = self.cfg.mu_factor
        self.dmu = max(self.dmu * f, f)
        self.mu = max(self.mu * self.dmu, self.cfg.mu_min)

    def _decrease_mu(self) -> None:
        f = self.cfg.mu_factor
        self.dmu = min(self.dmu / f, 1.0 / f)
        self.mu = self.mu * self.dmu
        if self.mu < self.cfg.mu_min:
            self.mu = 0.0

    def step(self, times: dict) -> dict:
        """One iLQG iteration (derivatives, then backward pass + line search until a step is
        accepted or max_retries); returns its diagnostics."""
        cfg = self.cfg
        out = {"alpha": 0.0, "predicted": 0.0, "actual": 0.0, "passes": 0}
        if self.converged or self.failed:
            return out
        t0 = time.perf_counter()
        if self.derivs is None:
            self.derivs = self.derivatives()
        t1 = time.perf_counter()
        times["time/fit_s"] += t1 - t0
        alphas = 10.0 ** np.linspace(0.0, np.log10(cfg.alpha_min), cfg.line_search_steps)
        for _ in range(cfg.max_retries):
            out["passes"] += 1
            res = backward_pass(*self.derivs, mu=self.mu, regularization=cfg.regularization)
            if isinstance(res, (int, np.integer)):
                self._increase_mu()
                if self.mu > cfg.mu_max:
                    break
                continue
            step_size = np.max(np.abs(res.k) / (np.abs(self.U) + 1.0), axis=1).mean()
            if step_size < cfg.tol_grad and self.mu < 1e-5:
                self.converged = True
                break
            accepted = False
            for alpha in alphas:
                expected = -(alpha * res.dV[0] + alpha**2 * res.dV[1])
                X, U, J = self.forward(res.K, res.k, alpha)
                actual = self.J - J
                z = actual / expected if expected > 0 else np.sign(actual)
                if np.isfinite(J) and z > cfg.z_min:
                    accepted = True
                    break
            if accepted:
                rel = actual / max(abs(self.J), 1e-12)
                self.X, self.U, self.K, self.J = X, U, res.K, J
                self.derivs = None
                self._decrease_mu()
                out.update(alpha=float(alpha), predicted=float(expected), actual=float(actual))
                if rel < cfg.tol:
                    self.converged = True
                break
            self._increase_mu()
            if self.mu > cfg.mu_max:
                break
        if self.mu > cfg.mu_max:
            self.failed = True
            log.info(f"algo=ilqg: {self.cond.label}: mu above mu_max={cfg.mu_max:g}; stopped")
        times["time/opt_s"] += time.perf_counter() - t1
        return out

    def state_dict(self) -> dict:
        return {"X": self.X, "U": self.U, "K": self.K, "J": self.J, "mu": self.mu, "dmu": self.dmu,
                "converged": self.converged, "failed": self.failed}

    def load_state_dict(self, d: dict) -> None:
        self.X, self.U, self.K = (np.asarray(d[k], dtype=np.float64) for k in ("X", "U", "K"))
        self.J, self.mu, self.dmu = float(d["J"]), float(d["mu"]), float(d["dmu"])
        self.converged, self.failed = bool(d["converged"]), bool(d["failed"])
        self.derivs = None


class ILQG(Configured):
    """iLQG with the known model, one nominal trajectory per training condition (module docstring).

    Options: ``schema.ILQGConfig``; the prior config and samples are ignored (no samples are drawn).
    """

    Config = ILQGConfig

    def __init__(self, task, cfg=None, prior=None, samples=1, rng=None, **options):
        super().__init__(task, cfg, prior if prior is not None else {"name": "none"}, samples, rng, **options)
        if self.prior_cfg.name != "none":
            log.info(f"algo=ilqg uses the true model: prior={self.prior_cfg.name} is ignored")
        self.conds = [_Condition(task, c, self.cfg, spawn(rng, INIT_NOISE, m)) for m, c in enumerate(task.conditions)]

    def iterate(self) -> IterationLog:
        task = self.task
        times = {"time/sample_s": 0.0, "time/fit_s": 0.0, "time/opt_s": 0.0}
        diags = [c.step(times) for c in self.conds]
        t0 = time.perf_counter()
        zeros = np.zeros((1, task.T, task.dU))
        evals = {c.cond.label: sample_controller(task, c.cond, c.controller(), zeros) for c in self.conds}
        times["time/sample_s"] += time.perf_counter() - t0
        name = task.metric_name
        mean = lambda key: float(np.mean([d[key] for d in diags]))  # noqa: E731
        metrics = {**sample_metrics(name, evals, evals),  # no samples: the curves are the evaluation's
                   "diag/J": float(np.mean([c.J for c in self.conds])),
                   "diag/lambda": float(np.mean([c.mu for c in self.conds])),
                   "diag/alpha": mean("alpha"), "diag/predicted_improvement": mean("predicted"),
                   "diag/actual_improvement": mean("actual"), "diag/backward_passes": mean("passes"),
                   "diag/converged": float(np.mean([c.converged or c.failed for c in self.conds])),
                   **times}
        metrics.update(extras_summary(task, evals))  # e.g. fall_fraction
        if len(self.conds) > 1:
            for label, b in evals.items():
                metrics[f"{name}/{label}"] = float(np.mean(b.metric))
        out = IterationLog(self.iteration, 0, metrics, evals)
        self.iteration += 1
        return out

    def controllers(self) -> list[LinearGaussianController]:
        """The output controllers, one per training condition."""
        return [c.controller() for c in self.conds]

    # -- checkpoints ---------------------------------------------------------------------
    def snapshot(self) -> dict:
        """The per-iteration checkpoint artifact: the output controllers and nominal trajectories."""
        return {"ctrl": [c.controller().state_dict() for c in self.conds],
                "nominal": [{"X": c.X, "U": c.U} for c in self.conds]}

    def state_dict(self) -> dict:
        return {"iteration": self.iteration, "conds": [c.state_dict() for c in self.conds]}

    def load_state_dict(self, state: dict) -> None:
        self.iteration = int(state["iteration"])
        for c, d in zip(self.conds, state["conds"]):
            c.load_state_dict(d)
