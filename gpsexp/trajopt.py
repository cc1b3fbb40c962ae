"""KL-constrained trajectory update (paper Section 3.1): augmented cost, dual search on eta, step size.

    min_p E_p[l(tau)]  s.t.  KL(p(tau) || p_prev(tau)) <= epsilon        (epsilon: total over T)

For a fixed dual variable eta the Lagrangian is minimized by the max-entropy LQG backward pass
(:func:`gpsexp.lqg.backward`) on the augmented cost l/eta - log p_prev(u|x). KL(eta) decreases
monotonically in eta, so :func:`kl_step` finds eta by a safeguarded root search on
nu = log(eta): a bracket [nu_lo, nu_hi] with KL(nu_lo) > epsilon (or Quu not PD at nu_lo) and
KL(nu_hi) < epsilon, and interpolation of y = log KL as a function of nu (nearly linear:
KL ~ 1/eta^2 for large eta) -- inverse quadratic through three points, secant through two,
an assumed slope from one (the caller's ``slope``, the slope a previous step measured, else
``FIRST_SLOPE``) --
with bisection whenever the interpolant leaves the bracket;
before the root is bracketed, extrapolation along the latest secant. Every pass is solved in the
previous controller's feedback coordinates v = u - K_prev x (``_Problem``): the same solution,
without the cancellation that an unstable closed loop amplifies over a long horizon.
"""
from __future__ import annotations

import threading
from dataclasses import dataclass, replace

import numpy as np

from gpsexp import lqg
from gpsexp._kl_numba import feedback_kernel, neg_log_policy_kernel, original_kernel
from gpsexp.lingauss import LinearGaussianController, LinearGaussianDynamics, QuadraticCost

__all__ = ["StepResult", "augmented_cost", "kl_step", "adapt_step", "laplace_cost"]

_LOG_2PI = np.log(2.0 * np.pi)
# d log KL / d log eta assumed by a step that is given no slope (a condition's first step): the
# small-step limit KL ~ 1 / eta^2 is -2; the first steps of algo=lqr on peg2d, peg3d, the octopus
# and the swimmer measure -1.77 to -1.94 (docs/speed.md, "The KL step").
FIRST_SLOPE = -1.9


def _neg_log_policy(prev: LinearGaussianController):
    """-log prev(u|x) = 1/2 z^T M z + z^T v + c exactly, z = [x; u]; (T, n, n), (T, n), (T,).

    With P = cov^-1: M = [[K^T P K, -K^T P], [-P K, P]], v = [K^T P k; -P k],
    c = 1/2 k^T P k + 1/2 log|cov| + dU/2 log(2 pi); computed from the Cholesky factor.
    """
    T, dU, dX = prev.K.shape
    M = np.empty((T, dX + dU, dX + dU))
    v = np.empty((T, dX + dU))
    c = np.empty(T)
    neg_log_policy_kernel(prev.K, prev.k, np.ascontiguousarray(prev.chol), M, v, c)
    return M, v, c + 0.5 * dU * _LOG_2PI


def _check_eta(name: str, eta) -> float:
    eta = float(eta)
    if not (np.isfinite(eta) and eta > 0):
        raise ValueError(f"{name}: must be a finite positive number, got {eta!r}")
    return eta


def augmented_cost(cost: QuadraticCost, prev: LinearGaussianController, eta: float) -> QuadraticCost:
    """l~(x, u) = l(x, u)/eta - log prev(u|x) (Section 3.1), including the constant.

    The constant (1/2 k^T P k + 1/2 log|cov| + dU/2 log 2 pi) is kept, so the returned
    quadratic equals the augmented cost exactly, not just up to a constant.
    """
    eta = _check_eta("eta", eta)
    if (prev.T, prev.dX + prev.dU) != (cost.T, cost.Cm.shape[1]):
        raise ValueError(
            f"prev: expected T={cost.T} and dX+dU={cost.Cm.shape[1]} like the cost, "
            f"got T={prev.T}, dX+dU={prev.dX + prev.dU}"
        )
    M, v, c = _neg_log_policy(prev)
    return QuadraticCost(cost.Cm / eta + M, cost.cv / eta + v, cost.cc / eta + c)


@dataclass(frozen=True, eq=False)
class StepResult:
    """Result of :func:`kl_step`.

    ctrl: the new controller; eta: its dual variable (carry it to the next call);
    kl: KL(p_new || prev) (total over T); iterations: backward passes used (incl. non-PD ones);
    converged: True if |kl - epsilon| <= rtol*epsilon, or kl < epsilon at eta_min, or kl < epsilon
    at (within nu_tol above) the smallest eta with every Quu_t PD; epsilon: the constraint;
    mu, sigma: ctrl's state-action marginals under dyn (T, n), (T, n, n);
    trace: ((eta, kl), ...) per backward pass, kl = inf where Quu was not PD;
    slope: d log KL / d log eta measured by the search (the secant of the two passes nearest the
    accepted one), else the slope the call was given: carry it with eta to the next call.
    """

    ctrl: LinearGaussianController
    eta: float
    kl: float
    iterations: int
    converged: bool
    epsilon: float
    mu: np.ndarray
    sigma: np.ndarray
    trace: tuple
    slope: float = FIRST_SLOPE


class _Buffers:
    """The work arrays of one kl_step for (T, dX, dU): the problem in feedback coordinates (Fm,
    Cm, cv, M, v), prev's marginals (mu0, sigma0) and two pass workspaces, one holding the best
    solution so far while the other takes the next pass. Reused by the next kl_step of the same
    shape in the same thread: fresh arrays of this size cost a page fault per 4 KiB at their
    first write, which was 40% of a step at (100, 26, 7). Nothing a kl_step returns points here."""

    def __init__(self, T: int, dX: int, dU: int):
        n = dX + dU
        self.Fm = np.empty((T - 1, dX, n))
        self.Cm, self.cv = np.empty((T, n, n)), np.empty((T, n))
        self.M, self.v = np.empty((T, dU, dU)), np.empty((T, dU))  # -log prev's u-block
        self.mu0, self.sigma0 = np.empty((T, n)), np.empty((T, n, n))
        self.Kzero = np.zeros((T, dU, dX))
        self.ws = (lqg.Workspace(T, dX, dU, value=False), lqg.Workspace(T, dX, dU, value=False))


_LOCAL = threading.local()
_KEEP_SHAPES = 4  # the buffers of this many shapes are kept per thread


def _buffers(T: int, dX: int, dU: int) -> _Buffers:
    """This thread's _Buffers for the shape (the last _KEEP_SHAPES shapes kept, most recent last)."""
    cache = getattr(_LOCAL, "buffers", None)
    if cache is None:
        cache = _LOCAL.buffers = {}
    key = (T, dX, dU)
    buf = cache.pop(key, None) or _Buffers(T, dX, dU)
    cache[key] = buf
    while len(cache) > _KEEP_SHAPES:
        del cache[next(iter(cache))]
    return buf


class _Problem:
    """The LQG problem at one eta: backward on the augmented cost, forward, KL (raw arrays).

    Solved in the previous controller's feedback coordinates z' = (x, v), v = u - K_prev x,
    i.e. z = S z' with S_t = [[I, 0], [K_prev_t, I]]: dynamics Fm_t S_t, cost S^T Cm S and
    S^T cv, and -log prev(u|x) = 1/2 (v - k_prev)^T P (v - k_prev) + c, which has no x terms.
    The solution is the same; the difference is numerical. In u-coordinates the x-block of
    -log prev is K^T P K, and the value function's x-block must cancel it exactly (at eta -> inf
    V_xx -> 0); the rounding left over is amplified by the closed-loop dynamics over the horizon
    (the walker: |K| ~ 100, P ~ 5e3, closed-loop products ~ 1e9 over 400 steps), and made
    Quu non-PD at every eta up to eta_max. In v-coordinates there is nothing to cancel.
    """

    def __init__(self, prev, dyn, cost, policy=None):
        self.prev = prev
        Kp = prev.K
        T, dU, dX = Kp.shape
        buf = self.buf = _buffers(T, dX, dU)
        self.cur = 0  # the workspace the next pass writes (the other may hold the best solution)
        # z = S z' with S = [[I, 0], [K_prev, I]]: dynamics, cost and -log prev in one kernel pass
        c = np.ascontiguousarray
        self.Cm, self.cv, self.M, self.v = buf.Cm, buf.cv, buf.M, buf.v
        feedback_kernel(c(dyn.Fm), c(cost.Cm), c(cost.cv), c(Kp), c(prev.k), c(prev.chol), buf.Fm, self.Cm, self.cv,
                        self.M, self.v)
        self.dyn = _Dyn(dyn.T, dX, dU, buf.Fm, dyn.fv, dyn.cov, dyn.x0mu, dyn.x0cov)
        self.Kzero = buf.Kzero
        active = policy is not None and policy.active
        self.policy = None
        self.mu0 = self.sigma0 = None
        if active:
            lin = policy.lin
            self.policy = replace(policy, lin=LinearGaussianController(lin.K - Kp, lin.k, lin.cov, _chol=lin.chol))
            if policy.form == "paper":  # the paper form's passes start from prev's marginals
                self.mu0, self.sigma0 = self._prev_marginals(buf.mu0, buf.sigma0)

    def _prev_marginals(self, mu=None, sigma=None) -> tuple[np.ndarray, np.ndarray]:
        """prev's state-action marginals (mu (T, n), sigma (T, n, n), written into the given
        arrays or new ones) under the dynamics, in feedback coordinates (prev's gains are zero there)."""
        T, n = self.dyn.T, self.dyn.dX + self.dyn.dU
        if mu is None:
            mu, sigma = np.empty((T, n)), np.empty((T, n, n))
        lqg._forward_arrays(self.dyn, self.Kzero, self.prev.k, self.prev.cov, mu, sigma)
        return mu, sigma

    def diagnosis(self, eta: float) -> str:
        """Why the passes fail at ``eta`` when the cause is that prev's state marginals under the
        fitted dynamics diverge, else "" (a detail for lqg.NotPositiveDefinite).

        Under dynamics fitted from too few samples without a prior (the walker's 18 + 6 dimensions
        from 20 samples) the closed loop's state variances grow to 1e56 by T = 500: the value
        function grows with them, and so does the paper form's M_t = Sigma_pi + E_x[(u(x) -
        pi(x))(.)^T], weighed by w = lambda_t / eta, at any eta; the passes fail in floating point
        whatever Quu_t would be in exact arithmetic. Diverged: a state variance above 1e12 (the
        tasks' states are of order 1) or not finite, or, in the paper form, w times it above 1."""
        paper = self.sigma0 is not None  # the paper form: its marginals are at hand
        sigma = self.sigma0 if paper else self._prev_marginals()[1]
        dX = self.dyn.dX
        var = np.diagonal(sigma[:, :dX, :dX], axis1=1, axis2=2).max(axis=1)  # (T,)
        bad = ~np.isfinite(var) | (var > 1e12)
        if paper:
            bad |= self.policy.weights(eta) / eta * var > 1.0
        if not bad.any():
            return ""
        t = int(np.argmax(bad))
        what = ("the paper form's policy term uses the state marginals under the fitted dynamics, which" if paper
                else "the state marginals under the fitted dynamics")
        return (f"; {what} diverge: state variance {var[t]:.3g} at step {t} (largest {np.nanmax(var):.3g}); fit the "
                f"dynamics from more samples or with a prior (prior=gmm)"
                + (", or use algo.policy_kl=reference, which needs no marginals" if paper else ""))

    def solve(self, nu: float):
        """(K', k, cov, chol, mu', sigma', kl) at eta = exp(nu) in feedback coordinates (K' =
        K - K_prev; ``original`` converts), or the int t where Quu_t is not PD. The arrays are
        the current workspace's: the next solve overwrites them unless ``keep`` is called."""
        fail, K, k, cov, chol, _, _, mu, sigma = lqg._solve(
            self.dyn, self.Cm, self.cv, np.exp(-nu), self.M, self.v, self.policy, self.mu0, self.sigma0,
            self.buf.ws[self.cur])
        if fail >= 0:
            return fail
        kl = lqg._kl_steps(K, k, chol, self.Kzero, self.prev.k, self.prev.chol, mu, sigma).sum()
        return (K, k, cov, chol, mu, sigma, float(kl))

    def keep(self) -> None:
        """Keep the last solve's arrays: the next solve writes the other workspace."""
        self.cur = 1 - self.cur

    def original(self, sol):
        """A solution of ``solve`` in the original coordinates, in new arrays: K = K' + K_prev,
        z = S z' (``original_kernel``: u = K_prev x + v, by blocks)."""
        K, k, cov, chol, mu, sigma, kl = sol
        Kp = self.prev.K
        mo, so = np.empty_like(mu), np.empty_like(sigma)
        original_kernel(np.ascontiguousarray(Kp), mu, sigma, mo, so)
        return K + Kp, k.copy(), cov.copy(), chol.copy(), mo, so, kl


@dataclass(frozen=True)
class _Dyn:
    """The arrays of a LinearGaussianDynamics that the kernels read (no validation: built
    from a validated one)."""

    T: int
    dX: int
    dU: int
    Fm: np.ndarray
    fv: np.ndarray
    cov: np.ndarray
    x0mu: np.ndarray
    x0cov: np.ndarray


def _interpolate(points, target: float, slope: float = -1.0):
    """nu where y = log KL reaches target, from the (up to 3) (nu, y) points nearest to it.

    Three points: inverse quadratic interpolation nu(y); two: secant; one (or degenerate
    points): the assumed slope d log KL / d log eta. The caller safeguards the result.
    """
    pts = sorted(points, key=lambda p: abs(p[1] - target))[:3]
    if len(pts) == 3:
        (x0, y0), (x1, y1), (x2, y2) = pts
        if abs(y0 - y1) > 1e-12 and abs(y0 - y2) > 1e-12 and abs(y1 - y2) > 1e-12:
            nu = (x0 * (target - y1) * (target - y2) / ((y0 - y1) * (y0 - y2))
                  + x1 * (target - y0) * (target - y2) / ((y1 - y0) * (y1 - y2))
                  + x2 * (target - y0) * (target - y1) / ((y2 - y0) * (y2 - y1)))
            if np.isfinite(nu):
                return nu
        pts = pts[:2]
    return _line(pts[0], pts[-1], target, slope)


# the assumed slope d log KL / d log eta is kept in this range (KL ~ 1/eta^2 for large eta, and
# flattens towards the unconstrained optimum)
_SLOPE_RANGE = (-2.5, -0.25)


def _line(a, b, target: float, slope: float = -1.0) -> float:
    """nu where y = log KL reaches target along the secant through (nu, y) points a and b,
    anchored at a; with a flat or increasing secant (KL must decrease in eta), or a = b, the
    assumed ``slope`` d log KL / d log eta from a."""
    (x0, y0), (x1, y1) = a, b
    if x0 != x1:
        secant = (y1 - y0) / (x1 - x0)
        if secant < -1e-3:
            return x0 + (target - y0) / secant
    return x0 + (target - y0) / slope


def _measured_slope(points, nu: float, given: float) -> float:
    """The secant slope of log KL in nu between the two distinct (nu, y) points nearest ``nu`` (the
    accepted pass), clipped to _SLOPE_RANGE; ``given`` if fewer than two points or a flat secant."""
    pts = sorted(dict(points).items(), key=lambda p: abs(p[0] - nu))[:2]
    if len(pts) == 2:
        secant = (pts[1][1] - pts[0][1]) / (pts[1][0] - pts[0][0])
        if secant < -1e-3:
            return float(np.clip(secant, *_SLOPE_RANGE))
    return given


def kl_step(prev: LinearGaussianController, dyn: LinearGaussianDynamics, cost: QuadraticCost,
            epsilon: float, eta: float | None = None, *, eta_min: float = 1e-8,
            eta_max: float = 1e16, rtol: float = 0.1, max_iterations: int = 50,
            max_log_step: float = 5.0, nu_tol: float = 0.1,
            policy: lqg.PolicyTerm | None = None, slope: float | None = None) -> StepResult:
    """Solve min E[l] s.t. KL(p || prev) <= epsilon (Section 3.1) by a dual search on nu = log eta.

    With a ``policy`` term (Appendix A) the objective is E[l] + sum_t lambda_t
    KL(p(x_t) pi(u|x_t) || p(x_t, u_t)) under the same constraint: each backward pass weighs the
    policy term by lambda_t / eta (lqg.PolicyTerm); lambda = 0 (or policy=None) is exactly the
    plain Section 3.1 step.

    prev: the previous controller p_prev(u|x); dyn, cost: the shared linear-Gaussian dynamics and
    quadratic cost; epsilon: the KL bound, total over all T steps; eta: starting dual variable
    (carried over between iterations), default 1; slope: d log KL / d log eta assumed for the first
    extrapolation (carry the previous result's ``slope``), default ``FIRST_SLOPE`` (-1.9), kept in [-2.5, -0.25]. Accepts |KL - epsilon| <= rtol*epsilon; or
    KL < epsilon at eta_min (the constraint is inactive); or KL < epsilon within nu_tol (in log eta)
    of an eta where some Quu_t is not PD (eta raised just enough to make every Quu_t PD).
    Steps in nu are capped at max_log_step while the root is not yet bracketed. If the search does
    not converge within max_iterations backward passes, returns the best controller found
    (largest KL <= epsilon, else the smallest KL) with converged=False.
    Raises lqg.NotPositiveDefinite if Quu is not PD even at eta_max.
    """
    epsilon = _check_eta("epsilon", epsilon)
    eta_min = _check_eta("eta_min", eta_min)
    eta_max = _check_eta("eta_max", eta_max)
    if eta_min >= eta_max:
        raise ValueError(f"eta_min: must be < eta_max = {eta_max:g}, got {eta_min:g}")
    if not 0 < rtol < 1:
        raise ValueError(f"rtol: must be in (0, 1), got {rtol!r}")
    if int(max_iterations) < 1:
        raise ValueError(f"max_iterations: must be >= 1, got {max_iterations!r}")
    if slope is None:
        slope = FIRST_SLOPE
    elif not (np.isfinite(slope) and slope < 0):
        raise ValueError(f"slope: must be a finite negative number (d log KL / d log eta), got {slope!r}")
    slope = float(np.clip(slope, *_SLOPE_RANGE))
    lqg._check_compatible(dyn, cost, prev)
    lqg._check_policy(dyn, policy)

    problem = _Problem(prev, dyn, cost, policy)
    nu_min, nu_max = np.log(eta_min), np.log(eta_max)
    nu = float(np.clip(np.log(_check_eta("eta", 1.0 if eta is None else eta)), nu_min, nu_max))
    target = np.log(epsilon)
    lo = hi = None           # bracket: KL(lo) > eps or not PD at lo; KL(hi) < eps
    lo_not_pd = False
    fail_step = np.log(10.0)
    points, trace = [], []
    best = None              # (nu, solution)
    accepted = None
    for _ in range(int(max_iterations)):
        sol = problem.solve(nu)
        if isinstance(sol, int):  # Quu_t not PD: eta too small
            trace.append((float(np.exp(nu)), float("inf")))
            if nu >= nu_max:
                raise lqg.NotPositiveDefinite(sol, f"even at eta_max = {eta_max:g}{problem.diagnosis(eta_max)}")
            if lo is None or nu > lo:
                lo, lo_not_pd = nu, True
            if hi is None:
                nu = min(nu + fail_step, nu_max)
                fail_step *= 1.5
            else:
                nu = 0.5 * (lo + hi)
            continue
        kl = sol[-1]
        trace.append((float(np.exp(nu)), kl))
        if best is None or _better(kl, best[1][-1], epsilon):
            best = (nu, sol)
            problem.keep()  # the next pass must not overwrite it
        if abs(kl - epsilon) <= rtol * epsilon:
            accepted = (nu, sol)
            break
        if kl < epsilon:
            if nu <= nu_min or (lo_not_pd and nu - lo <= nu_tol):
                accepted = (nu, sol)
                break
            hi = nu if hi is None else min(hi, nu)
        else:
            if nu >= nu_max:
                break  # cannot get any closer to prev
            if lo is None or nu > lo:
                lo, lo_not_pd = nu, False
        points.append((nu, np.log(max(kl, 1e-300))))
        if lo is not None and hi is not None and hi - lo < 1e-9:
            break  # bracket collapsed (KL jumps across epsilon)
        nu = _next_nu(points, target, lo, hi, nu, nu_min, nu_max, max_log_step, slope)
    converged = accepted is not None
    nu, sol = accepted if converged else best
    slope = _measured_slope(points + [(nu, np.log(sol[-1]))] if sol[-1] > 0 else points, nu, slope)
    K, k, cov, chol, mu, sigma, kl = problem.original(sol)
    ctrl = LinearGaussianController(K, k, cov, _chol=chol)
    return StepResult(ctrl=ctrl, eta=float(np.exp(nu)), kl=kl, iterations=len(trace),
                      converged=converged, epsilon=epsilon, mu=mu, sigma=sigma,
                      trace=tuple(trace), slope=slope)


def _better(kl: float, kl_best: float, epsilon: float) -> bool:
    """Feasible (KL <= eps) beats infeasible; among feasible larger KL wins, else smaller."""
    if kl <= epsilon:
        return kl_best > epsilon or kl > kl_best
    return kl_best > epsilon and kl < kl_best


def _next_nu(points, target, lo, hi, nu, nu_min, nu_max, max_log_step, slope=-1.0) -> float:
    """Interpolated next nu, safeguarded by the bracket (bisection if it falls outside).

    Not yet bracketed: extrapolated along the secant of the two latest points (``_line``), not
    interpolated: a three-point fit extrapolated beyond its points often turned back, and the
    0.1 floor then crept towards the root in steps of 0.1 (30-50 backward passes)."""
    if lo is not None and hi is not None:
        cand = _interpolate(points, target, slope)
        gap = hi - lo
        if not (lo + 0.01 * gap < cand < hi - 0.01 * gap):
            cand = 0.5 * (lo + hi)
        return cand
    cand = _line(points[-1], points[-2 if len(points) > 1 else -1], target, slope)
    if hi is None:  # need larger eta than lo
        cand = min(max(cand, lo + 0.1), lo + max_log_step)
        return min(cand, nu_max)
    # need smaller eta than hi; if KL has flattened out (constraint nearly inactive), try eta_min
    if len(points) >= 2 and abs(points[-1][1] - points[-2][1]) < 0.05:
        return nu_min
    cand = max(min(cand, hi - 0.1), hi - max_log_step)
    return max(cand, nu_min)


def laplace_cost(ctrl: LinearGaussianController, dyn: LinearGaussianDynamics,
                 cost: QuadraticCost) -> float:
    """Laplace estimate of the total expected cost: sum_t E[l_t] over ctrl's forward marginals."""
    mu, sigma = lqg.forward(dyn, ctrl)
    return float(lqg.expected_cost(cost, mu, sigma).sum())


def adapt_step(J_prev: float, J_pred: float, J_act: float, step_mult: float, *,
               min_mult: float = 0.01, max_mult: float = 10.0,
               min_change: float = 0.1, max_change: float = 5.0) -> float:
    """New step multiplier from predicted vs actual improvement (Section 3.1, last paragraph).

    J_prev: Laplace cost of the previous controller under the previous dynamics and cost;
    J_pred: the new controller under the same (previous) model it was optimized with;
    J_act: the new controller under the newly fitted dynamics and cost; +inf when that forward
    pass diverged (the new fit's closed loop under the controller is unstable): actual
    improvement -inf, the step shrinks by min_change.
    predicted = J_prev - J_pred, actual = J_prev - J_act; modelling the improvement as
    pred*kl - penalty*kl^2 and maximizing gives the change predicted / (2 max(1e-4, predicted
    - actual)), clipped to [min_change, max_change]; the result step_mult * change is clipped to
    [min_mult, max_mult]. epsilon for the next step is base_epsilon * returned multiplier.
    """
    vals = {"J_prev": J_prev, "J_pred": J_pred, "J_act": J_act, "step_mult": step_mult}
    for name, val in vals.items():
        if not np.isfinite(val) and not (name == "J_act" and val == np.inf):
            raise ValueError(f"{name}: must be finite{' or +inf' if name == 'J_act' else ''}, got {val!r}")
    if not 0 < min_mult <= max_mult:
        raise ValueError(f"min_mult, max_mult: need 0 < min_mult <= max_mult, got {min_mult}, {max_mult}")
    if not 0 < min_change <= max_change:
        raise ValueError(
            f"min_change, max_change: need 0 < min_change <= max_change, got {min_change}, {max_change}")
    if step_mult <= 0:
        raise ValueError(f"step_mult: must be positive, got {step_mult!r}")
    predicted = J_prev - J_pred
    actual = J_prev - J_act
    change = predicted / (2.0 * max(1e-4, predicted - actual))
    change = float(np.clip(change, min_change, max_change))
    return float(np.clip(step_mult * change, min_mult, max_mult))
