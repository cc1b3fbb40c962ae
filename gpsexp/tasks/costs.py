"""Cost terms of Appendix B with analytic derivatives.

Every term adds, for a batch of states X (N, T, dX) and actions U (N, T, dU) plus the task's
kinematic quantities, its per-step values and derivatives into one accumulator:

    CostTerms(l (N,T), lx (N,T,dX), lu (N,T,dU), lxx (N,T,dX,dX), luu (N,T,dU,dU), lux (N,T,dU,dX))

(the derivative fields are None when only values are wanted: ``CostTerms.zeros(..., derivatives=False)``).

The task sums the terms and turns the sum into a ``QuadraticCost`` in absolute coordinates with
``QuadraticCost.from_expansion`` (design.md section 2).

Terms (paper Appendix B):
* ``ActionCost``: 1/2 wu |u|^2.
* ``PointL12Cost``: wp * l12(p(x) - p*), l12(z) = 1/2 |z|^2 + sqrt(alpha + |z|^2) (``sqrt_term``
  can be switched off for a pure l2 penalty). p(x) is a point on the robot (a site, or the mean of
  several sites) with Jacobian J = dp/dq. The Hessian is the Gauss-Newton form J^T d2 J: the
  second derivative of the kinematics is dropped (as in the reference implementation), which keeps
  the state block PSD; it is exact wherever p = p*, and exact for points linear in q.
* ``StateTargetCost``: 1/2 w (x_i - target)^2 for one state index i (swimmer/walker velocity and
  height terms).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["CostTerms", "ActionCost", "PointL12Cost", "StateTargetCost", "l12", "build_term"]


@dataclass
class CostTerms:
    """Per-step cost values and derivatives; see the module docstring for shapes.

    ``zeros`` allocates the derivatives as blocks of one gradient (N, T, dX+dU) and one Hessian
    (N, T, dX+dU, dX+dU) array (lx, lu, lxx, luu, lux are views into them), so ``gradient`` and
    ``hessian`` return them without concatenating copies; terms add into the views in place.
    """

    l: np.ndarray
    lx: np.ndarray | None
    lu: np.ndarray | None
    lxx: np.ndarray | None
    luu: np.ndarray | None
    lux: np.ndarray | None
    _lz: np.ndarray | None = field(default=None, repr=False)
    _lzz: np.ndarray | None = field(default=None, repr=False)

    @staticmethod
    def zeros(N: int, T: int, dX: int, dU: int, derivatives: bool = True) -> "CostTerms":
        if not derivatives:
            return CostTerms(np.zeros((N, T)), None, None, None, None, None)
        lz = np.zeros((N, T, dX + dU))
        lzz = np.zeros((N, T, dX + dU, dX + dU))
        return CostTerms(np.zeros((N, T)), lz[..., :dX], lz[..., dX:], lzz[..., :dX, :dX],
                         lzz[..., dX:, dX:], lzz[..., dX:, :dX], lz, lzz)

    @property
    def has_derivatives(self) -> bool:
        return self.lx is not None

    def hessian(self) -> np.ndarray:
        """Full (N, T, dX+dU, dX+dU) Hessian in z = [x; u] (the block lxu = lux^T filled in;
        from ``zeros``: the accumulator's own array, not a copy)."""
        if self._lzz is not None and all(a.base is self._lzz for a in (self.lxx, self.luu, self.lux)):
            dX = self.lxx.shape[-1]
            self._lzz[..., :dX, dX:] = np.swapaxes(self.lux, -1, -2)
            return self._lzz
        top = np.concatenate([self.lxx, np.swapaxes(self.lux, -1, -2)], axis=-1)
        bot = np.concatenate([self.lux, self.luu], axis=-1)
        return np.concatenate([top, bot], axis=-2)

    def gradient(self) -> np.ndarray:
        """Full (N, T, dX+dU) gradient in z = [x; u] (from ``zeros``: the accumulator's array)."""
        if self._lz is not None and self.lx.base is self._lz and self.lu.base is self._lz:
            return self._lz
        return np.concatenate([self.lx, self.lu], axis=-1)


def l12(z: np.ndarray, alpha: float, sqrt_term: bool = True):
    """l12(z) = 1/2 |z|^2 + sqrt(alpha + |z|^2) over the last axis, with gradient and Hessian.

    z (..., D) -> (value (...), grad (..., D), hess (..., D, D)).
    """
    s = np.einsum("...i,...i->...", z, z)
    D = z.shape[-1]
    eye = np.eye(D)
    value = 0.5 * s
    grad = z.copy()
    hess = np.broadcast_to(eye, z.shape + (D,)).copy()
    if sqrt_term:
        r = np.sqrt(alpha + s)
        value = value + r
        grad += z / r[..., None]
        hess += eye / r[..., None, None] - np.einsum("...i,...j->...ij", z, z) / (r**3)[..., None, None]
    return value, grad, hess


class ActionCost:
    """1/2 wu |u|^2 (wu scalar or per action dimension)."""

    needs_kinematics = False

    def __init__(self, wu):
        self.wu = np.atleast_1d(np.asarray(wu, dtype=np.float64))
        if np.any(self.wu < 0):
            raise ValueError(f"action cost: weight wu must be >= 0, got {wu}")

    def __call__(self, X, U, kin, acc: CostTerms) -> None:
        dU = U.shape[-1]
        if self.wu.size not in (1, dU):
            raise ValueError(f"action cost: wu has {self.wu.size} entries, the task has {dU} actions")
        wu = np.broadcast_to(self.wu, (dU,))
        acc.l += 0.5 * np.einsum("ntu,u,ntu->nt", U, wu, U)
        if acc.has_derivatives:
            acc.lu += U * wu
            acc.luu += np.diag(wu)


class PointL12Cost:
    """wp * l12(p(x) - target) for a kinematic point p with Jacobian dp/dq (Appendix B).

    ``kin`` is a dict from the task: kin["point"] (N, T, 3) and kin["point_jac"] (N, T, 3, nq),
    kin["nq"]; the Jacobian acts on the qpos block x[:nq] of the state.
    ``target`` (3,) may be overridden per call (per condition) via kin["target"].
    """

    needs_kinematics = True

    def __init__(self, wp: float, alpha: float = 1e-5, sqrt_term: bool = True, dims=None):
        if wp < 0 or alpha <= 0:
            raise ValueError(f"point cost: need wp >= 0 and alpha > 0, got wp={wp}, alpha={alpha}")
        self.wp = float(wp)
        self.alpha = float(alpha)
        self.sqrt_term = bool(sqrt_term)
        self.dims = None if dims is None else list(dims)  # which of x,y,z enter the distance

    def __call__(self, X, U, kin, acc: CostTerms) -> None:
        p, J, target, nq = kin["point"], kin["point_jac"], kin["target"], kin["nq"]
        if self.dims is not None:
            p, target = p[..., self.dims], np.asarray(target)[self.dims]
            J = None if J is None else J[..., self.dims, :]
        v, g, H = l12(p - target, self.alpha, self.sqrt_term)
        acc.l += self.wp * v
        if acc.has_derivatives:
            acc.lx[..., :nq] += self.wp * np.einsum("ntd,ntdq->ntq", g, J)
            acc.lxx[..., :nq, :nq] += self.wp * np.einsum("ntdq,ntde,nter->ntqr", J, H, J, optimize=True)


class StateTargetCost:
    """1/2 w (x_index - target)^2: a quadratic penalty on one state coordinate."""

    needs_kinematics = False

    def __init__(self, index: int, target: float, weight: float):
        if weight < 0:
            raise ValueError(f"state target cost: weight must be >= 0, got {weight}")
        self.index = int(index)
        self.target = float(target)
        self.weight = float(weight)

    def __call__(self, X, U, kin, acc: CostTerms) -> None:
        dX = X.shape[-1]
        if not -dX <= self.index < dX:
            raise ValueError(f"state target cost: index {self.index} out of range for dX={dX}")
        i = self.index % dX
        e = X[..., i] - self.target
        acc.l += 0.5 * self.weight * e**2
        if acc.has_derivatives:
            acc.lx[..., i] += self.weight * e
            acc.lxx[..., i, i] += self.weight


_TERMS = {"action": ActionCost, "point_l12": PointL12Cost, "state_target": StateTargetCost}


def build_term(spec: dict):
    """Build a cost term from its config: {"type": <action|point_l12|state_target>, **params}."""
    spec = dict(spec)
    kind = spec.pop("type", None)
    if kind not in _TERMS:
        raise ValueError(f"unknown cost term type {kind!r}; allowed: {sorted(_TERMS)}")
    try:
        return _TERMS[kind](**spec)
    except TypeError as exc:
        raise ValueError(f"cost term {kind!r}: bad parameters {sorted(spec)} ({exc})") from None
