"""Supervised policy step of guided policy search (paper Appendix A, Section 4): weighted KL fit.

At every training point i (a sampled state x_i with observation o_i, a time step t of a
condition) the trajectory distribution's conditional is N(mu_i, P_i^-1) (mu_i = K_t x_i + k_t,
P_i = C_t^-1) and the point carries the weight w_i (lambda_t).  The policy
pi(u|o) = N(mu_pi(o), Sigma_pi) (``GaussianMLP``, Sigma_pi diagonal and state-independent) is
fitted by minimising, with W = sum_i w_i,

    L(theta) = 1/W sum_i w_i 1/2 { tr(Sigma_pi P_i) - log|Sigma_pi|
                                    + (mu_i - mu_pi(o_i))^T P_i (mu_i - mu_pi(o_i)) }
             + ent_reg 1/W sum_i w_i H(pi(.|o_i)),      H = 1/2 log|2 pi e Sigma_pi|.

The first line is 1/W sum_i w_i KL(pi(.|o_i) || N(mu_i, P_i^-1)) minus the theta-free constants
1/2 (log|P_i| + dU) of each KL, i.e. KL_i = term_i - 1/2 (dU + log|P_i|); the entropy term is
kept whole (its 2 pi e constant included).  The division by W makes the objective, and so the
LBFGS tolerances, independent of the number of points and of the scale of the weights (not
of the scale of P).

Optimum of Sigma_pi (the objective separates into the mean term and the covariance terms,
because Sigma_pi does not depend on the state): with Pbar = sum_i w_i P_i / W,
sigma_j^2 = (1 - ent_reg) / Pbar_jj.  So ``ent_reg`` must lie in [0, 1): at ent_reg >= 1 the
objective is unbounded below (sigma -> 0).  Note the reference (gps_reference 5.6) calls a
different term its "entropy regularizer": its closed form var_j = 1/(Pbar_jj + 2 ent_reg) is the
optimum of a penalty ent_reg * tr(Sigma_pi), not of the entropy.

``train_policy`` minimises L with ``torch.optim.LBFGS`` (strong Wolfe line search).  Speed:
the weighted precisions (w_i/W) P_i, the weighted mean of their diagonals (all the covariance
terms need) and the normalized observations are computed once per call; the mean term is a
custom autograd function whose forward computes g_i = (w_i/W) P_i d_i for all points in one
compiled loop (numba) and reuses g as its gradient (-g with respect to mu_pi), so each
evaluation costs one pass over the M dU^2 precision entries (torch's batched matmul is slower
on these many tiny matrices and would run twice, forward and backward).
"""
from __future__ import annotations

import copy
import math
import time

import numpy as np
import torch
from numba import njit
from torch.autograd.function import once_differentiable

from gpsexp import checks
from gpsexp.policy.mlp import GaussianMLP
from gpsexp.schema.policy import OPTIMIZERS, TRAIN_DTYPES

__all__ = ["policy_objective", "train_policy", "PolicyTargets", "optimal_variance", "OPTIMIZERS"]

_LOG_2PIE = math.log(2.0 * math.pi * math.e)
_TRAIN_DTYPES = {"float32": torch.float32, "float64": torch.float64}


def _as_array(name: str, value, ndim: int) -> np.ndarray:
    if isinstance(value, torch.Tensor):
        value = value.detach().cpu().numpy()
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: cannot be converted to a float array ({exc})") from None
    if a.ndim != ndim:
        raise ValueError(f"{name}: expected a {ndim}-d array, got shape {a.shape}")
    if not np.isfinite(a).all():
        bad = tuple(int(i) for i in np.argwhere(~np.isfinite(a))[0])
        raise ValueError(f"{name}: non-finite value at index {bad}")
    return a


def check_ent_reg(ent_reg) -> float:
    """ent_reg as a float in [0, 1) (the objective is unbounded below for ent_reg >= 1)."""
    try:
        e = float(ent_reg)
    except (TypeError, ValueError):
        raise ValueError(f"ent_reg: must be a number in [0, 1), got {ent_reg!r}") from None
    if not (0.0 <= e < 1.0):
        raise ValueError(
            f"ent_reg: must be in [0, 1) (at >= 1 the entropy penalty makes the objective "
            f"unbounded below), got {ent_reg!r}"
        )
    return e


class PolicyTargets:
    """Validated, precomputed training data of the objective (module docstring).

    obs (M, dO), mu (M, dU), prec (M, dU, dU) symmetric positive definite, weight (M,) >= 0
    with a positive sum.  Keeps ``obs`` and ``mu`` (numpy and torch), ``prec_w`` (M, dU, dU) =
    (w_i/W) P_i (numpy, C-contiguous), ``pbar_diag`` (dU,) tensor = diag(sum_i w_i P_i / W) and
    ``wsum`` = W.
    """

    def __init__(self, obs, mu, prec, weight, dO: int | None = None, dU: int | None = None):
        obs = _as_array("obs", obs, 2)
        mu = _as_array("mu", mu, 2)
        prec = _as_array("prec", prec, 3)
        weight = _as_array("weight", weight, 1)
        M = obs.shape[0]
        if M < 1:
            raise ValueError(f"obs: need M >= 1 points, got shape {obs.shape}")
        if dO is not None and obs.shape[1] != dO:
            raise ValueError(f"obs: expected shape (M, {dO}) for this policy, got {obs.shape}")
        du = mu.shape[1] if dU is None else dU
        if mu.shape != (M, du):
            raise ValueError(f"mu: expected shape {(M, du)}, got {mu.shape}")
        if prec.shape != (M, du, du):
            raise ValueError(f"prec: expected shape {(M, du, du)}, got {prec.shape}")
        if weight.shape != (M,):
            raise ValueError(f"weight: expected shape {(M,)}, got {weight.shape}")
        if (weight < 0).any():
            raise ValueError(f"weight: must be >= 0, got min {weight.min():.3g}")
        wsum = float(weight.sum())
        if not wsum > 0:
            raise ValueError("weight: the sum of the weights must be > 0")
        asym = np.abs(prec - np.swapaxes(prec, 1, 2)).max()
        if asym > 1e-8 * max(np.abs(prec).max(), 1.0):
            raise ValueError(f"prec: not symmetric (max |P - P^T| = {asym:.3g})")
        prec = 0.5 * (prec + np.swapaxes(prec, 1, 2))
        try:
            np.linalg.cholesky(prec)
        except np.linalg.LinAlgError:
            eig = np.linalg.eigvalsh(prec).min(axis=1)
            i = int(np.argmin(eig))
            raise ValueError(
                f"prec: not positive definite at point {i} (smallest eigenvalue {eig[i]:.3g})"
            ) from None
        wn = weight / wsum
        self.M, self.dO, self.dU, self.wsum = M, obs.shape[1], du, wsum
        self.obs_np, self.mu_np = obs, np.ascontiguousarray(mu)
        self.obs, self.mu = torch.from_numpy(obs), torch.from_numpy(self.mu_np)
        self.prec_w = np.ascontiguousarray(wn[:, None, None] * prec)
        self._wn = wn  # (M,) w_i / W
        self._pdiag = np.ascontiguousarray(np.diagonal(prec, axis1=1, axis2=2))  # (M, dU)
        self.pbar_diag = torch.from_numpy(wn @ self._pdiag)

    def subset(self, idx) -> "PolicyTargets":
        """The points idx (with a positive weight sum), re-normalized to their own weight sum."""
        idx = np.asarray(idx)
        frac = float(self._wn[idx].sum())
        if not frac > 0:
            raise ValueError("subset: the selected points have zero total weight")
        sub = object.__new__(PolicyTargets)
        sub.M, sub.dO, sub.dU, sub.wsum = len(idx), self.dO, self.dU, self.wsum * frac
        sub.obs_np, sub.mu_np = self.obs_np[idx], self.mu_np[idx]
        sub.obs, sub.mu = torch.from_numpy(sub.obs_np), torch.from_numpy(sub.mu_np)
        sub.prec_w = np.ascontiguousarray(self.prec_w[idx] / frac)
        sub._wn = self._wn[idx] / frac
        sub._pdiag = self._pdiag[idx]
        sub.pbar_diag = torch.from_numpy(sub._wn @ sub._pdiag)
        return sub


@njit(cache=True)
def _weighted_residual_kernel(mu, f, prec_w, g):
    """d = mu - f and g_i = prec_w_i d_i (into g, (M, dU)); returns 1/2 sum_i d_i . g_i.
    prec_w_i is symmetric, so g_i = sum_j d_ij prec_w_i[j, :]: the inner loop runs over
    contiguous rows (vectorizable without reordering any sum)."""
    M, n = mu.shape
    d = np.empty(n)
    total = 0.0
    for m in range(M):
        for j in range(n):
            d[j] = mu[m, j] - f[m, j]
            g[m, j] = 0.0
        for j in range(n):
            dj = d[j]
            for i in range(n):
                g[m, i] += prec_w[m, j, i] * dj
        for i in range(n):
            total += d[i] * g[m, i]
    return 0.5 * total


class _WeightedQuadratic(torch.autograd.Function):
    """1/2 sum_i (mu_i - f_i)^T Pw_i (mu_i - f_i) of f (M, dU); gradient -Pw_i (mu_i - f_i)."""

    @staticmethod
    def forward(ctx, f, mu, prec_w):
        # the residuals and the value in float64 whatever f's dtype (float32 training: the
        # network runs in float32, the sum over the points does not)
        fn = np.ascontiguousarray(f.detach().numpy(), dtype=np.float64)
        g = np.empty_like(fn)
        val = _weighted_residual_kernel(mu, fn, prec_w, g)
        ctx.save_for_backward(torch.from_numpy(g).to(f.dtype))
        return torch.tensor(val, dtype=torch.float64)

    @staticmethod
    @once_differentiable
    def backward(ctx, grad_out):
        (g,) = ctx.saved_tensors
        return -grad_out.to(g.dtype) * g, None, None


def _objective(policy: GaussianMLP, tg: PolicyTargets, ent_reg: float,
               obs_normalized: torch.Tensor | None = None) -> torch.Tensor:
    """L(theta) on prepared targets (module docstring); obs_normalized = policy.normalize(tg.obs)
    may be passed to skip recomputing it."""
    h = policy.normalize(tg.obs) if obs_normalized is None else obs_normalized
    mean_term = _WeightedQuadratic.apply(policy.forward_normalized(h), tg.mu_np, tg.prec_w)
    log_std = policy.log_std
    logdet = 2.0 * log_std.sum()  # log|Sigma_pi|
    cov_term = 0.5 * ((torch.exp(2.0 * log_std) * tg.pbar_diag).sum() - logdet)
    loss = mean_term + cov_term
    if ent_reg:
        loss = loss + ent_reg * 0.5 * (policy.dU * _LOG_2PIE + logdet)
    return loss


def policy_objective(policy: GaussianMLP, obs, mu, prec, weight, ent_reg: float = 0.0) -> torch.Tensor:
    """Appendix A policy objective L(theta) plus the entropy penalty (module docstring).

    policy a ``GaussianMLP``; obs (M, dO), mu (M, dU), prec (M, dU, dU) SPD, weight (M,) >= 0
    (numpy arrays or tensors); ent_reg in [0, 1).  Returns a differentiable float64 scalar:
    1/W sum_i w_i [KL(pi(.|o_i) || N(mu_i, prec_i^-1)) + 1/2 (dU + log|prec_i|) + ent_reg H(pi)].
    """
    ent_reg = check_ent_reg(ent_reg)
    tg = PolicyTargets(obs, mu, prec, weight, dO=policy.dO, dU=policy.dU)
    return _objective(policy, tg, ent_reg)


def optimal_variance(prec, weight, ent_reg: float = 0.0) -> np.ndarray:
    """Closed-form minimiser of L over the diagonal Sigma_pi: (1 - ent_reg) / diag(Pbar), (dU,),
    Pbar = sum_i w_i prec_i / sum_i w_i."""
    ent_reg = check_ent_reg(ent_reg)
    prec = _as_array("prec", prec, 3)
    weight = _as_array("weight", weight, 1)
    pbar = np.einsum("m,mjj->j", weight, prec) / weight.sum()
    return (1.0 - ent_reg) / pbar


def _adam(work: GaussianMLP, params: list, tg: "PolicyTargets", h: torch.Tensor, ent_reg: float, steps: int,
          lr: float, batch_size: int, weight_decay: float, seed: int) -> int:
    """``steps`` Adam steps on minibatches of ``batch_size`` points (cycling through shuffled
    permutations) of the objective's mean term, each an unbiased estimate of the full-data term
    (M / B times the batch's share of sum_i (w_i / W) q_i), plus weight_decay |W|^2 / 2 on the
    layers' weights (not biases, not log_std). h: the normalized observations in work's dtype."""
    dtype = h.dtype
    mu = torch.from_numpy(tg.mu_np).to(dtype)
    P = torch.from_numpy(tg.prec_w * (tg.M / batch_size)).to(dtype)
    weights = [l.weight for l in work.layers]
    train_std = any(p is work.log_std for p in params)
    pbar = tg.pbar_diag.to(dtype)
    opt = torch.optim.Adam(params, lr=lr)
    gen = np.random.default_rng(seed)
    perm, pos = gen.permutation(tg.M), 0
    for _ in range(steps):
        if pos + batch_size > tg.M:
            perm, pos = gen.permutation(tg.M), 0
        idx = torch.from_numpy(perm[pos:pos + batch_size])
        pos += batch_size
        d = mu[idx] - work.forward_normalized(h[idx])
        loss = 0.5 * torch.einsum("bi,bij,bj->", d, P[idx], d)
        if train_std:  # the covariance terms of the objective (exact: they do not depend on the batch)
            logdet = 2.0 * work.log_std.sum()
            loss = loss + 0.5 * ((torch.exp(2.0 * work.log_std) * pbar).sum() - logdet)
            if ent_reg:
                loss = loss + ent_reg * 0.5 * logdet
        if weight_decay:
            loss = loss + 0.5 * weight_decay * sum((w * w).sum() for w in weights)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    return steps


def train_policy(
    policy: GaussianMLP,
    obs,
    mu,
    prec,
    weight,
    *,
    ent_reg: float = 0.0,
    iterations: int = 100,
    tolerance: float = 1e-7,
    batch_size: int | None = None,
    history: int = 10,
    seed: int = 0,
    closed_form_std: bool = True,
    train_dtype: str = "float32",
    optimizer: str = "lbfgs",
    lr: float = 1e-3,
    weight_decay: float = 0.0,
    refit_normalization: bool = False,
) -> dict:
    """Minimise ``policy_objective`` over the policy's parameters with LBFGS or Adam (in place).

    obs (M, dO), mu (M, dU), prec (M, dU, dU), weight (M,) as in ``policy_objective``.
    Sets the policy's observation normalization from obs if it was never set, or, with
    ``refit_normalization``, at every call, folding the change into the first layer
    (``GaussianMLP.refit_normalization``: the function is unchanged), before ``loss_before``.
    optimizer "adam": ``iterations`` Adam steps (lr ``lr``) on minibatches of ``batch_size``
    points (default 25), with weight_decay |W|^2 / 2 on the weight matrices (``_adam``), the
    objective otherwise as for LBFGS (log_std in closed form unless closed_form_std=False, in
    which case Adam trains it too).
    iterations: the LBFGS iteration budget (torch ``max_iter``; at most 1.25x as many
    objective evaluations, torch's default ``max_eval``); tolerance: torch's
    ``tolerance_grad`` (max |gradient|) and ``tolerance_change`` (change of the loss or the
    step) stopping thresholds; history: LBFGS memory.  batch_size None (default): one full-batch
    LBFGS run.  Otherwise the points are shuffled (``seed``) into ceil(M / batch_size)
    minibatches, and each minibatch gets a fresh LBFGS run of ceil(iterations / n_batches)
    iterations (curvature pairs from different batches would not be consistent).
    closed_form_std (default True): LBFGS fits the mean's parameters and log_std is set to its
    exact minimiser 1/2 log((1 - ent_reg) / Pbar_jj) (``optimal_variance``), which is the joint
    optimum because the objective separates (Sigma_pi does not depend on the state); False puts
    log_std into the LBFGS run as well (same objective, slower to converge: the quasi-Newton
    model couples the two blocks).
    train_dtype: "float32" (default) runs the network's forward and backward passes and LBFGS
    on a float32 copy of the policy (the public reference trains its network in float32 too),
    with the residuals, the objective and its sum over the points in float64; the trained
    weights are copied back into the float64 policy (exactly: they are float32 values).
    2.4-3.3x faster than "float64" on peg2d_holes (16k-48k points; in float64 the softplus's
    log1p and its derivative cost more than both linear layers) at the same objective to
    3-4 digits (benchmarks/bench_policy.py); "float64" trains the policy itself.
    Returns {"loss_before", "loss_after" (full-data objective values), "iterations",
    "evaluations", "time_s" (wall clock), "cpu_s" (this process's CPU time)}.
    """
    t0, c0 = time.perf_counter(), time.process_time()
    if not isinstance(policy, GaussianMLP):
        raise ValueError(f"policy: expected a GaussianMLP, got {type(policy).__name__}")
    ent_reg = check_ent_reg(ent_reg)
    for key, v, check in (("iterations", iterations, checks.positive_int), ("history", history, checks.positive_int),
                          ("batch_size", batch_size, checks.optional(checks.positive_int)),
                          ("tolerance", tolerance, checks.nonnegative),
                          ("train_dtype", train_dtype, checks.one_of(*TRAIN_DTYPES)),
                          ("optimizer", optimizer, checks.one_of(*OPTIMIZERS)), ("lr", lr, checks.positive),
                          ("weight_decay", weight_decay, checks.nonnegative)):
        checks.require(key, v, check)
    iterations, history, tolerance = int(iterations), int(history), float(tolerance)
    batch_size = None if batch_size is None else int(batch_size)
    tg = PolicyTargets(obs, mu, prec, weight, dO=policy.dO, dU=policy.dU)
    if refit_normalization:
        policy.refit_normalization(tg.obs_np)
    elif not policy.is_normalized:
        policy.set_normalization(tg.obs_np)
    with torch.no_grad():
        loss_before = float(_objective(policy, tg, ent_reg))
    def trained(module):  # the parameters LBFGS fits (log_std in closed form unless told)
        return [p for p in module.parameters() if p.requires_grad
                and not (closed_form_std and p is module.log_std)]

    if closed_form_std:
        with torch.no_grad():
            policy.log_std.copy_(0.5 * torch.log((1.0 - ent_reg) / tg.pbar_diag))

    dtype = _TRAIN_DTYPES[train_dtype]
    if optimizer == "adam" and batch_size is not None and batch_size > tg.M:
        raise ValueError(f"batch_size={batch_size} is above the {tg.M} training points")
    # the module trained: the policy itself, or a float32 copy whose weights go back at the end
    work = policy if dtype == torch.float64 else copy.deepcopy(policy).to(dtype)
    wparams = trained(work)
    n_iter = n_eval = 0
    if optimizer == "adam":
        with torch.no_grad():
            h = policy.normalize(tg.obs).to(dtype)
        n_iter = n_eval = _adam(work, wparams, tg, h, ent_reg, iterations, float(lr), batch_size or min(25, tg.M),
                                float(weight_decay), seed)
        batches = []
    elif batch_size is None or batch_size >= tg.M:
        batches = [tg]
    else:
        perm = np.random.default_rng(seed).permutation(tg.M)
        chunks = [perm[s:s + batch_size] for s in range(0, tg.M, batch_size)]
        batches = [tg.subset(c) for c in chunks if tg._wn[c].sum() > 0]
    per_batch = math.ceil(iterations / len(batches)) if batches else 0
    for b in batches:
        with torch.no_grad():  # the normalization is not trained: normalize once per batch
            h = policy.normalize(b.obs).to(dtype)
        opt = torch.optim.LBFGS(
            wparams, lr=1.0, max_iter=per_batch, history_size=history,
            tolerance_grad=tolerance, tolerance_change=tolerance,
            line_search_fn="strong_wolfe",
        )

        def closure(b=b, h=h):
            opt.zero_grad(set_to_none=False)
            loss = _objective(work, b, ent_reg, h)
            loss.backward()
            return loss

        opt.step(closure)
        state = opt.state[opt._params[0]]
        n_iter += int(state.get("n_iter", 0))
        n_eval += int(state.get("func_evals", 0))
    if work is not policy:
        with torch.no_grad():
            for p, q in zip(trained(policy), wparams):
                p.copy_(q)
    for p in policy.parameters():
        p.grad = None
    with torch.no_grad():
        loss_after = float(_objective(policy, tg, ent_reg))
    return {
        "loss_before": loss_before,
        "loss_after": loss_after,
        "iterations": n_iter,
        "evaluations": n_eval,
        "time_s": time.perf_counter() - t0,
        "cpu_s": time.process_time() - c0,
    }
