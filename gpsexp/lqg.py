"""Linear-quadratic-Gaussian core: backward pass (eq. 1), forward marginals, expected cost, KL.

Conventions (design.md section 2): z = [x; u] (n = dX + dU), dynamics
x_{t+1} ~ N(Fm_t z_t + fv_t, cov_t) for t = 0..T-2 (no dynamics after the last step, so
V_T = 0), cost l_t(z) = 1/2 z^T Cm_t z + z^T cv_t + cc_t in absolute coordinates.

The recursions and the per-step KL run in numba kernels (:mod:`gpsexp._lqg_numba` and :mod:`gpsexp._kl_numba`, loops
over t in compiled code); the expected cost is vectorized over t in numpy. Only numpy, scipy and numba are imported.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from gpsexp._kl_numba import kl_kernel
from gpsexp._lqg_numba import backward_kernel, forward_kernel
from gpsexp.lingauss import LinearGaussianController, LinearGaussianDynamics, QuadraticCost

__all__ = [
    "NotPositiveDefinite",
    "PolicyTerm",
    "Value",
    "backward",
    "backward_with_value",
    "forward",
    "expected_cost",
    "kl_divergence",
]

_EMPTY3 = np.zeros((0, 0, 0))
_EMPTY2 = np.zeros((0, 0))
_EMPTY1 = np.zeros(0)


class NotPositiveDefinite(ValueError):
    """Quu_t of the backward pass is not positive definite; ``.t`` is the (first failing) time step.

    The backward pass runs from t = T-1 down, so ``.t`` is the largest failing step.
    """

    def __init__(self, t: int, detail: str = ""):
        self.t = int(t)
        msg = f"Quu not positive definite at time step {self.t}"
        super().__init__(msg + (f" ({detail})" if detail else ""))


class Value(NamedTuple):
    """Quadratic value function V_t(x) = 1/2 x^T Vxx_t x + x^T Vx_t + const: Vxx (T, dX, dX), Vx (T, dX)."""

    Vxx: np.ndarray
    Vx: np.ndarray


def _check_compatible(dyn: LinearGaussianDynamics, cost: QuadraticCost | None = None,
                      ctrl: LinearGaussianController | None = None) -> None:
    n = dyn.dX + dyn.dU
    if cost is not None:
        if cost.T != dyn.T or cost.Cm.shape[1] != n:
            raise ValueError(
                f"cost: expected T={dyn.T}, dX+dU={n} to match the dynamics, "
                f"got T={cost.T}, dX+dU={cost.Cm.shape[1]}"
            )
    if ctrl is not None:
        if (ctrl.T, ctrl.dX, ctrl.dU) != (dyn.T, dyn.dX, dyn.dU):
            raise ValueError(
                f"controller: expected (T, dX, dU) = {(dyn.T, dyn.dX, dyn.dU)} to match the "
                f"dynamics, got {(ctrl.T, ctrl.dX, ctrl.dU)}"
            )


_FORMS = {"paper": 0, "reference": 1}


@dataclass(frozen=True, eq=False)
class PolicyTerm:
    """The policy term of Appendix A: sum_t lam_t KL(p(x_t) pi(u|x_t) || p(x_t, u_t)).

    lin: the policy's linear-Gaussian approximation N(K_pi x + k_pi, cov_pi) (T, dU, dX), ...;
    lam (T,) >= 0: the multipliers lambda_t (the backward pass weighs the term by
    w_t = lam_t * scale, i.e. lam_t / eta inside the dual search);
    form: "paper" (KL(pi || p) as written in Appendix A: the controller covariance solves
    C Quu C - (1 - w) C - w M = 0, see :func:`gpsexp._lqg_numba.paper_cov`) or "reference"
    (KL(p || pi), the public reference's C-step, which keeps the step quadratic);
    inner_iterations, tol: the per-step fixed point between C and the mean (paper form);
    passes: backward/forward passes per solve, each using the previous pass's state marginals
    p(x_t) in the paper form's M_t (the first uses the marginals given to the solver);
    relative: False (the paper): the term is lam_t KL in cost units, weighed lam_t / eta in the
    backward pass; True: lam_t is relative to the trust region, the term is eta lam_t KL and the
    backward pass weighs it lam_t at every eta (``algo.relative_lambda=true``).
    """

    lin: LinearGaussianController
    lam: np.ndarray
    form: str = "paper"
    inner_iterations: int = 30
    tol: float = 1e-10
    passes: int = 3
    relative: bool = False

    def __post_init__(self):
        lam = np.asarray(self.lam, dtype=np.float64)
        if lam.shape != (self.lin.T,):
            raise ValueError(f"lam: expected shape ({self.lin.T},) like the policy linearization, got {lam.shape}")
        if not np.all(np.isfinite(lam)) or np.any(lam < 0):
            raise ValueError(f"lam: must be finite and >= 0, got min {np.min(lam)!r}")
        if self.form not in _FORMS:
            raise ValueError(f"form: unknown policy KL form {self.form!r}; allowed: {', '.join(_FORMS)}")
        for name in ("inner_iterations", "passes"):
            v = getattr(self, name)
            if isinstance(v, bool) or int(v) != v or v < 1:
                raise ValueError(f"{name}: must be an integer >= 1, got {v!r}")
        if not (np.isfinite(self.tol) and self.tol >= 0):
            raise ValueError(f"tol: must be finite and >= 0, got {self.tol!r}")
        object.__setattr__(self, "lam", lam)

    @property
    def active(self) -> bool:
        return bool(np.any(self.lam > 0))

    def weights(self, eta: float) -> np.ndarray:
        """The term's weights in cost units at the trust region's eta: lam, or eta lam if relative."""
        return self.lam * float(eta) if self.relative else self.lam

    def kl(self, ctrl: LinearGaussianController, mu: np.ndarray, sigma: np.ndarray) -> np.ndarray:
        """Per-step E_{x_t ~ p}[KL(pi(u|x_t) || ctrl(u|x_t))] (T,) under ctrl's marginals (mu, sigma)
        (the paper's direction, whichever form the backward pass uses)."""
        lin = self.lin
        return _kl_steps(lin.K, lin.k, lin.chol, ctrl.K, ctrl.k, ctrl.chol, mu, sigma)


class Workspace:
    """The output arrays of one backward and forward pass for (T, dX, dU), to be written again
    by the next pass: K (T, dU, dX), k (T, dU), cov, chol (T, dU, dU), Vxx (T, dX, dX), Vx (T, dX),
    mu (T, n), sigma (T, n, n); with value=False Vxx and Vx are empty and the backward pass does
    not write them. A dual search runs several passes of one shape, and fresh arrays
    of this size cost a page fault per 4 KiB on their first write (trajopt.kl_step reuses two)."""

    __slots__ = ("K", "k", "cov", "chol", "Vxx", "Vx", "mu", "sigma")

    def __init__(self, T: int, dX: int, dU: int, value: bool = True):
        n = dX + dU
        self.K, self.k = np.empty((T, dU, dX)), np.empty((T, dU))
        self.cov, self.chol = np.empty((T, dU, dU)), np.empty((T, dU, dU))
        Tv = T if value else 0  # value=False: the backward pass does not keep Vxx, Vx (empty)
        self.Vxx, self.Vx = np.empty((Tv, dX, dX)), np.empty((Tv, dX))
        self.mu, self.sigma = np.empty((T, n)), np.empty((T, n, n))


def _backward_arrays(dyn: LinearGaussianDynamics, Cm: np.ndarray, cv: np.ndarray,
                     scale: float = 1.0, Mp: np.ndarray = _EMPTY3, vp: np.ndarray = _EMPTY2,
                     policy: PolicyTerm | None = None, mu: np.ndarray | None = None,
                     sigma: np.ndarray | None = None, warm: tuple | None = None,
                     out: Workspace | None = None):
    """Run the kernel on the cost scale*(Cm, cv) + (Mp, vp) (+ the policy term, weighed by
    scale * lam, with state marginals (mu, sigma) for its paper form).  warm: None, or
    (Cw, Pw, start) for the paper form: (T, dU, dU) arrays that receive each step's C and C^-1,
    and with start=True also hold where its fixed point starts (a previous pass's).
    out: a Workspace to write into (default: new arrays).
    Returns (fail_t, K, k, cov, chol, Vxx, Vx)."""
    T, dX, dU = dyn.T, dyn.dX, dyn.dU
    if out is None:
        out = Workspace(T, dX, dU)  # the kernel fills every entry for t >= the failing step
    K, k, cov, chol, Vxx, Vx = out.K, out.k, out.cov, out.chol, out.Vxx, out.Vx
    c = np.ascontiguousarray  # the kernels are compiled for C-contiguous arrays (no-op if so)
    Cw, Pw, start = (_EMPTY3, _EMPTY3, False) if warm is None else warm
    if policy is None or not policy.active:
        pol = (_EMPTY1, _EMPTY3, _EMPTY2, _EMPTY3, _EMPTY2, _EMPTY3, 0, 1, 0.0)
    else:
        lin = policy.lin
        if policy.form == "paper" and (mu is None or sigma is None):
            raise ValueError("policy term (paper form): the state marginals mu, sigma are required")
        n = dX + dU
        pmu = _EMPTY2 if mu is None else c(mu)
        psig = _EMPTY3 if sigma is None else c(sigma)
        if policy.form == "paper":
            _check_marginals(T, n, pmu, psig)
        lam = policy.lam / float(scale) if policy.relative else policy.lam  # the kernel weighs it by scale
        pol = (c(lam), c(lin.K), c(lin.k), c(lin.cov), pmu, psig, _FORMS[policy.form],
               int(policy.inner_iterations), float(policy.tol))
    fail = backward_kernel(c(dyn.Fm), c(dyn.fv), c(Cm), c(cv), float(scale), c(Mp), c(vp), *pol,
                           Cw, Pw, bool(start), K, k, cov, chol, Vxx, Vx)
    return int(fail), K, k, cov, chol, Vxx, Vx


def _solve(dyn, Cm, cv, scale=1.0, Mp=_EMPTY3, vp=_EMPTY2, policy: PolicyTerm | None = None,
           mu=None, sigma=None, out: Workspace | None = None):
    """Backward then forward pass; with the paper form of a policy term ``policy.passes`` times,
    each backward pass using the state marginals of the previous pass (the first: mu, sigma) in
    M_t, and starting each step's C fixed point from the previous pass's C (the first: Quu^-1).
    out: a Workspace to write into (default: new arrays; mu, sigma are only read).
    Returns (fail_t, K, k, cov, chol, Vxx, Vx, mu_new, sigma_new) (marginals None on failure)."""
    T = dyn.T
    if out is None:
        out = Workspace(T, dyn.dX, dyn.dU)
    paper = policy is not None and policy.active and policy.form == "paper"
    passes = policy.passes if paper else 1
    warm = (np.empty((T, dyn.dU, dyn.dU)), np.empty((T, dyn.dU, dyn.dU))) if passes > 1 else None
    for i in range(passes):
        # pass i > 0 reads out.mu, out.sigma (pass i - 1's) before its forward pass writes them
        fail, K, k, cov, chol, Vxx, Vx = _backward_arrays(dyn, Cm, cv, scale, Mp, vp, policy, mu, sigma,
                                                          None if warm is None else (*warm, i > 0), out)
        if fail >= 0:
            return fail, K, k, cov, chol, Vxx, Vx, None, None
        mu, sigma = out.mu, out.sigma
        _forward_arrays(dyn, K, k, cov, mu, sigma)
    return fail, K, k, cov, chol, Vxx, Vx, mu, sigma


def _check_policy(dyn: LinearGaussianDynamics, policy: PolicyTerm | None) -> None:
    if policy is not None and (policy.lin.T, policy.lin.dX, policy.lin.dU) != (dyn.T, dyn.dX, dyn.dU):
        raise ValueError(
            f"policy: expected (T, dX, dU) = {(dyn.T, dyn.dX, dyn.dU)} to match the dynamics, "
            f"got {(policy.lin.T, policy.lin.dX, policy.lin.dU)}"
        )


def backward_with_value(dyn: LinearGaussianDynamics, cost: QuadraticCost,
                        policy: PolicyTerm | None = None, mu: np.ndarray | None = None,
                        sigma: np.ndarray | None = None
                        ) -> tuple[LinearGaussianController, Value]:
    """Backward pass (eq. 1) returning the controller and the value function (Vxx, Vx).

    Q_t = l_t + Fm_t^T V_{t+1} Fm_t (symmetrized), K_t = -Quu^-1 Qux, k_t = -Quu^-1 qu,
    controller covariance Quu^-1 (Section 2), V_t = Qxx + Qxu K_t, v_t = qx + Qxu k_t.
    With a ``policy`` term (Appendix A, weight lam_t), the paper form needs the state
    marginals (mu (T, n), sigma (T, n, n)) to start its passes from (e.g. a previous forward pass).
    Raises NotPositiveDefinite (with ``.t``) if some Quu_t is not PD.
    """
    _check_compatible(dyn, cost)
    _check_policy(dyn, policy)
    if policy is None or not policy.active:
        fail, K, k, cov, chol, Vxx, Vx = _backward_arrays(dyn, cost.Cm, cost.cv)
    else:
        fail, K, k, cov, chol, Vxx, Vx, _, _ = _solve(dyn, cost.Cm, cost.cv, policy=policy, mu=mu, sigma=sigma)
    if fail >= 0:
        raise NotPositiveDefinite(fail)
    return LinearGaussianController(K, k, cov, _chol=chol), Value(Vxx, Vx)


def backward(dyn: LinearGaussianDynamics, cost: QuadraticCost, policy: PolicyTerm | None = None,
             mu: np.ndarray | None = None, sigma: np.ndarray | None = None) -> LinearGaussianController:
    """Maximum-entropy LQG controller p(u|x) = N(Kx + k, Quu^-1) (eq. 1 and Section 2); with a
    policy term, Appendix A's controller (see :func:`backward_with_value`)."""
    return backward_with_value(dyn, cost, policy, mu, sigma)[0]


def forward(dyn: LinearGaussianDynamics, ctrl: LinearGaussianController
            ) -> tuple[np.ndarray, np.ndarray]:
    """State-action marginals p(z_t) = N(mu_t, sigma_t): mu (T, n), sigma (T, n, n).

    z_0: x ~ N(x0mu, x0cov); u|x ~ N(Kx + k, cov); x_{t+1} = Fm_t z_t + fv_t + noise.
    """
    _check_compatible(dyn, ctrl=ctrl)
    T, n = dyn.T, dyn.dX + dyn.dU
    mu = np.empty((T, n))
    sigma = np.empty((T, n, n))
    _forward_arrays(dyn, ctrl.K, ctrl.k, ctrl.cov, mu, sigma)
    return mu, sigma


def _forward_arrays(dyn, K, k, cov, mu, sigma) -> None:
    """Fill mu (T, n), sigma (T, n, n) with the marginals under dyn and N(Kx + k, cov)."""
    c = np.ascontiguousarray
    forward_kernel(c(dyn.Fm), c(dyn.fv), c(dyn.cov), c(dyn.x0mu), c(dyn.x0cov), c(K), c(k),
                   c(cov), mu, sigma)


def _check_marginals(T: int, n: int, mu: np.ndarray, sigma: np.ndarray) -> None:
    if mu.shape != (T, n):
        raise ValueError(f"mu: expected shape {(T, n)}, got {mu.shape}")
    if sigma.shape != (T, n, n):
        raise ValueError(f"sigma: expected shape {(T, n, n)}, got {sigma.shape}")


def expected_cost(cost: QuadraticCost, mu: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """E[l_t] under N(mu_t, sigma_t), (T,): 1/2 mu^T Cm mu + mu^T cv + cc + 1/2 tr(Cm sigma)."""
    mu = np.asarray(mu, dtype=np.float64)
    sigma = np.asarray(sigma, dtype=np.float64)
    _check_marginals(cost.T, cost.Cm.shape[1], mu, sigma)
    Cmu = np.matmul(cost.Cm, mu[:, :, None])[:, :, 0]
    return (0.5 * np.sum(mu * Cmu, axis=1) + np.sum(mu * cost.cv, axis=1) + cost.cc
            + 0.5 * np.sum(cost.Cm * sigma, axis=(1, 2)))


def _kl_steps(Kn, kn, Ln, Ko, ko, Lo, mu, sigma) -> np.ndarray:
    """Per-step E_{x~N(mu_x, S)}[KL(N(Kn x + kn, Ln Ln^T) || N(Ko x + ko, Lo Lo^T))], (T,).

    1/2 [tr(Po Cn) - dU + log|Co| - log|Cn| + d^T Po d + tr(dK^T Po dK S)], d = dK mu_x + dk,
    evaluated with triangular solves against the lower factors (kernel), clipped at 0.
    """
    c = np.ascontiguousarray
    out = np.empty(Kn.shape[0])
    kl_kernel(c(Kn), c(kn), c(Ln), c(Ko), c(ko), c(Lo), c(mu), c(sigma), out)
    return out


def kl_divergence(new: LinearGaussianController, old: LinearGaussianController,
                  mu: np.ndarray, sigma: np.ndarray, per_step: bool = False):
    """sum_t E_{x_t ~ p_new}[KL(new(u|x_t) || old(u|x_t))] = KL(p_new(tau) || p_old(tau)).

    The equality holds under shared dynamics (Section 3.1). (mu, sigma): the NEW controller's
    marginals from :func:`forward`. Returns a float, or the (T,) per-step terms if per_step
    (each clipped at 0 against round-off).
    """
    if (new.T, new.dX, new.dU) != (old.T, old.dX, old.dU):
        raise ValueError(
            f"old: expected (T, dX, dU) = {(new.T, new.dX, new.dU)} like new, "
            f"got {(old.T, old.dX, old.dU)}"
        )
    mu = np.asarray(mu, dtype=np.float64)
    sigma = np.asarray(sigma, dtype=np.float64)
    _check_marginals(new.T, new.dX + new.dU, mu, sigma)
    kl = _kl_steps(new.K, new.k, new.chol, old.K, old.k, old.chol, mu, sigma)
    return kl if per_step else float(kl.sum())
