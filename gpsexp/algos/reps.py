"""``algo=reps`` and ``algo=reps_pseudo``: episodic relative entropy policy search (Section 5.1, [17]).

Per condition and iteration: N rollouts of the controller with returns R_n = -sum_t l_nt. REPS
looks for the reweighting q of the samples that maximizes sum_n q_n R_n subject to
KL(q || p) <= epsilon against the sampling distribution p_n = 1/N. Its solution is
q_n ∝ exp(R_n / eta), with eta the minimizer of the dual (Peters et al. 2010, eq. 7-9)

    g(eta) = eta epsilon + eta log( 1/N sum_n exp(R_n / eta) ),

evaluated in float64 with the max-shift (r_n = R_n - max R, g = eta eps + max R +
eta log mean exp(r/eta)) and with its analytic gradient
dg/deta = epsilon + log S1 - S2 / (eta S1), S1 = mean exp(r/eta), S2 = mean exp(r/eta) r;
note dg/deta = epsilon - KL(q_eta || p), so the optimum meets the bound with equality whenever
eta > eta_min. Minimized by scipy L-BFGS-B with eta in [eta_min, eta_max]. The returns are
divided by their standard deviation first (eta is reported in cost units), so the start eta = 1
and the bounds mean the same on every task. The controller is then refit by weighted maximum
likelihood (``episodic.weighted_controller_fit``).

``REPSPseudo`` ("REPS (20 + 500)", after [16]): additionally fits time-varying linear-Gaussian
dynamics to the real rollouts (``dynamics.fit``, with the configured prior, as algo=lqr) and
draws ``pseudo_samples`` rollouts of the controller through them; REPS weights and the refit
use real and pseudo rollouts together. Pseudo-rollouts are never counted as samples.
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import minimize

from gpsexp.algos.episodic import PSEUDO_NOISE, Episodic, sample_kl
from gpsexp.algos.local import build_prior, spawn
from gpsexp.lingauss import LinearGaussianController, LinearGaussianDynamics
from gpsexp.sampling import smooth_noise
from gpsexp.schema import REPSConfig, REPSPseudoConfig

__all__ = ["reps_dual", "reps_weights", "pseudo_rollouts", "REPS", "REPSPseudo"]
PSEUDO_DYNAMICS, PSEUDO_PRIOR = 12, 13  # random stream keys (local.spawn)


def reps_dual(eta: float, R: np.ndarray, epsilon: float) -> tuple[float, float]:
    """The REPS dual g(eta) and dg/deta (module docstring) for returns R (N,), float64."""
    R = np.asarray(R, dtype=np.float64)
    Rmax = R.max()
    r = R - Rmax  # <= 0: exp(r / eta) in (0, 1], and the max term is 1, so S1 >= 1/N
    e = np.exp(r / eta)
    S1 = e.mean()
    S2 = (e * r).mean()
    g = eta * epsilon + eta * np.log(S1) + Rmax
    grad = epsilon + np.log(S1) - S2 / (eta * S1)
    return float(g), float(grad)


def reps_weights(R: np.ndarray, epsilon: float, eta_min: float = 1e-8, eta_max: float = 1e16,
                 eta0: float = 1.0) -> tuple[np.ndarray, dict]:
    """REPS weights w_n = exp((R_n - max R) / eta) (N,) and {eta, epsilon, kl, dual_iterations}.

    R (N,) returns (higher is better). Solves the dual for the standardized returns R / std(R)
    (L-BFGS-B from eta0, bounds [eta_min, eta_max]); eta is reported in the units of R. Equal
    returns give equal weights (eta = inf is optimal: reported as eta_max * scale, kl 0).
    """
    R = np.asarray(R, dtype=np.float64)
    if R.ndim != 1 or R.size < 1 or not np.isfinite(R).all():
        raise ValueError(f"reps_weights: returns must be a finite 1-d array, got shape {R.shape}")
    scale = float(R.std())
    if not scale > 0:
        return np.ones_like(R), {"eta": float(eta_max), "epsilon": float(epsilon), "kl": 0.0, "dual_iterations": 0}
    Rs = (R - R.max()) / scale
    res = minimize(lambda x: reps_dual(float(x[0]), Rs, epsilon), x0=np.array([eta0]), jac=True,
                   method="L-BFGS-B", bounds=[(eta_min, eta_max)],
                   options={"gtol": 1e-10, "ftol": 1e-15, "maxiter": 1000})
    eta = float(res.x[0])
    w = np.exp(Rs / eta)
    return w, {"eta": eta * scale, "epsilon": float(epsilon), "kl": sample_kl(w), "dual_iterations": int(res.nit)}


def _psd_sqrt(A: np.ndarray) -> np.ndarray:
    """A^{1/2} of symmetric PSD matrices (..., d, d) (negative round-off eigenvalues clipped)."""
    lam, V = np.linalg.eigh(A)
    return (V * np.sqrt(np.clip(lam, 0.0, None))[..., None, :]) @ np.swapaxes(V, -1, -2)


def pseudo_rollouts(dyn: LinearGaussianDynamics, ctrl: LinearGaussianController, noise: np.ndarray,
                    rng: np.random.Generator, applied=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rollouts of ctrl through the linear-Gaussian dynamics dyn: (X (N, T, dX), U_cmd, U).

    noise (N, T, dU) unit action noise (u_cmd = K x + k + chol(C) xi, as ``sample_controller``);
    x_0 ~ N(x0mu, x0cov) and x_{t+1} = Fm_t [x_t; u_t] + fv_t + cov_t^{1/2} w_t, w_t ~ N(0, I)
    from rng; u_t = applied(u_cmd_t) (the action the dynamics were fitted to; identity if None).
    """
    N, T, dU = noise.shape
    dX = dyn.dX
    if ctrl.T != T or dyn.T != T or ctrl.dU != dU:
        raise ValueError(f"pseudo_rollouts: T/dU of noise {noise.shape}, controller {ctrl.K.shape} "
                         f"and dynamics (T={dyn.T}) do not agree")
    X = np.empty((N, T, dX))
    Ucmd = np.empty((N, T, dU))
    U = np.empty((N, T, dU))
    Ldyn = _psd_sqrt(dyn.cov)
    X[:, 0] = dyn.x0mu + rng.standard_normal((N, dX)) @ _psd_sqrt(dyn.x0cov).T
    ff = ctrl.k[None] + np.einsum("tij,ntj->nti", ctrl.chol, noise)
    for t in range(T):
        Ucmd[:, t] = X[:, t] @ ctrl.K[t].T + ff[:, t]
        U[:, t] = Ucmd[:, t] if applied is None else applied(Ucmd[:, t])
        if t < T - 1:
            z = np.concatenate([X[:, t], U[:, t]], axis=1)
            X[:, t + 1] = z @ dyn.Fm[t].T + dyn.fv[t] + rng.standard_normal((N, dX)) @ Ldyn[t].T
    return X, Ucmd, U


class REPS(Episodic):
    """Episodic REPS on the time-varying linear-Gaussian controllers (or, policy=nn, the network).

    Options (``schema.REPSConfig``): epsilon (the KL bound per iteration, nats, > 0), eta_min,
    eta_max (the dual's bounds, in standardized-return units), and the weighted refit's keys.
    """

    Config = REPSConfig

    def weights(self, R, m):
        c = self.cfg
        return reps_weights(R, c.epsilon, c.eta_min, c.eta_max)


class REPSPseudo(REPS):
    """REPS (20 + 500): REPS on the real rollouts plus ``pseudo_samples`` rollouts through
    linear-Gaussian dynamics fitted to them (``dynamics.fit`` with the configured prior and
    ``regularization``, as algo=lqr). Only the real rollouts count as samples."""

    Config = REPSPseudoConfig

    def setup(self, rng):
        M = len(self.task.conditions)
        self.priors = [build_prior(self.prior_cfg, spawn(rng, PSEUDO_PRIOR, m)) for m in range(M)]
        self.pseudo_noise = [spawn(rng, PSEUDO_NOISE, m) for m in range(M)]
        self.pseudo_dyn = [spawn(rng, PSEUDO_DYNAMICS, m) for m in range(M)]

    def fit_dynamics(self, batch, m: int) -> LinearGaussianDynamics:
        """The dynamics fit of algo=lqr (Sec. 3.2) on condition m's real rollouts."""
        prior = self.priors[m]
        prior.update(batch.X, batch.U)
        return prior.fit_dynamics(batch.X, batch.U, self.cfg.regularization)

    def training_data(self, batch, m):
        task, c = self.task, self.cfg
        cond = task.conditions[m]
        X, Ucmd, R = batch.X, batch.U_cmd, -batch.cost.sum(axis=1)
        P = c.pseudo_samples
        if P == 0:
            return X, Ucmd, R, {"pseudo_samples": 0.0}
        dyn = self.fit_dynamics(batch, m)
        noise = smooth_noise(self.pseudo_noise[m], P, task.T, task.dU, c.noise_sigma, c.noise_renormalize)
        applied = task.applied_actions if task.actions == "applied" else None
        Xp, Ucp, Up = pseudo_rollouts(dyn, self.ctrls[m], noise, self.pseudo_dyn[m], applied)
        Rp = -task.cost(Xp, Up, cond).sum(axis=1)
        d = {"pseudo_samples": float(P), "pseudo_cost": float(-Rp.mean())}
        return np.concatenate([X, Xp]), np.concatenate([Ucmd, Ucp]), np.concatenate([R, Rp]), d

    def extra_state(self) -> dict:
        return {"priors": [p.state_dict() for p in self.priors],
                "pseudo_noise": [r.bit_generator.state for r in self.pseudo_noise],
                "pseudo_dyn": [r.bit_generator.state for r in self.pseudo_dyn]}

    def load_extra_state(self, d: dict) -> None:
        for p, s in zip(self.priors, d.get("priors", [])):
            if s:
                p.load_state_dict(s)
        for key in ("pseudo_noise", "pseudo_dyn"):
            for r, s in zip(getattr(self, key), d.get(key, [])):
                r.bit_generator.state = s
