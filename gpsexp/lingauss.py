"""Linear-Gaussian data types: controllers, dynamics and quadratic costs.

Shapes follow ``design.md`` section 2 (T time steps, dX state dims, dU action dims):

* ``LinearGaussianController(K, k, cov)``: K (T, dU, dX), k (T, dU), cov (T, dU, dU);
  u_t ~ N(K_t x_t + k_t, cov_t)  (paper, Section 2).
* ``LinearGaussianDynamics(Fm, fv, cov, x0mu, x0cov)``: Fm (T-1, dX, dX+dU), fv (T-1, dX),
  cov (T-1, dX, dX); x_{t+1} ~ N(Fm_t [x_t; u_t] + fv_t, cov_t), x_0 ~ N(x0mu, x0cov).
* ``QuadraticCost(Cm, cv, cc)``: Cm (T, dX+dU, dX+dU), cv (T, dX+dU), cc (T,);
  l_t(z) ~= 1/2 z^T Cm_t z + z^T cv_t + cc_t with z = [x; u] in absolute coordinates.

Every constructor validates shape, finiteness, symmetry and (for covariances) positive
definiteness, and raises ``ValueError`` naming the field and, where it applies, the time step.
This module imports only numpy and scipy.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

__all__ = [
    "LinearGaussianController",
    "LinearGaussianDynamics",
    "QuadraticCost",
    "as_finite_array",
    "expansion_sums",
    "batched_cholesky",
    "symmetrize",
]

_SYM_RTOL = 1e-8


def symmetrize(A: np.ndarray) -> np.ndarray:
    """(A + A^T)/2 over the last two axes."""
    return 0.5 * (A + np.swapaxes(A, -1, -2))


def _as_float_array(name: str, value, ndim: int | None) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: cannot be converted to a float array ({exc})") from None
    if ndim is not None and a.ndim != ndim:
        raise ValueError(f"{name}: expected a {ndim}-d array, got shape {a.shape}")
    return a


def as_finite_array(name: str, value, ndim: int | None = None) -> np.ndarray:
    """value as a float64 array (with ndim dimensions if given) of finite entries only;
    ValueError naming ``name`` and the shape or the first non-finite index otherwise."""
    a = _as_float_array(name, value, ndim)
    if not np.isfinite(a).all():
        bad = tuple(int(i) for i in np.argwhere(~np.isfinite(a))[0])
        raise ValueError(f"{name}: non-finite value at index {bad}")
    return a


def _check_shape(name: str, a: np.ndarray, shape: tuple) -> None:
    if a.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {a.shape}")


def _check_finite(name: str, a: np.ndarray, timed: bool = True) -> None:
    if not np.all(np.isfinite(a)):
        bad = np.argwhere(~np.isfinite(a))[0]
        where = f" at time step {bad[0]}" if timed else ""
        raise ValueError(f"{name}: non-finite value{where} (index {tuple(int(i) for i in bad)})")


def _check_symmetric(name: str, a: np.ndarray) -> None:
    """a: (..., n, n). Relative asymmetry tolerance _SYM_RTOL."""
    a3 = a.reshape((-1,) + a.shape[-2:])
    diff = np.abs(a3 - np.swapaxes(a3, -1, -2)).max(axis=(1, 2))
    scale = np.maximum(np.abs(a3).max(axis=(1, 2)), 1.0)
    bad = np.flatnonzero(diff > _SYM_RTOL * scale)
    if bad.size:
        where = f" at time step {bad[0]}" if a.ndim == 3 else ""
        raise ValueError(f"{name}: not symmetric{where} (max |A - A^T| = {diff[bad[0]]:.3g})")


def batched_cholesky(name: str, a: np.ndarray) -> np.ndarray:
    """Lower Cholesky factors of a (..., n, n); ValueError naming the first non-PD time step."""
    try:
        return np.linalg.cholesky(a)
    except np.linalg.LinAlgError:
        a3 = a.reshape((-1,) + a.shape[-2:])
        for t in range(a3.shape[0]):
            try:
                np.linalg.cholesky(a3[t])
            except np.linalg.LinAlgError:
                where = f" at time step {t}" if a.ndim == 3 else ""
                eig = np.linalg.eigvalsh(a3[t]).min()
                raise ValueError(
                    f"{name}: not positive definite{where} (smallest eigenvalue {eig:.3g})"
                ) from None
        raise  # pragma: no cover - cholesky failed on the batch but on no single matrix


def _chol_inverse(L: np.ndarray) -> np.ndarray:
    """Inverse of A = L L^T from its lower factor, batched: A^-1 = L^-T L^-1."""
    n = L.shape[-1]
    eye = np.broadcast_to(np.eye(n), L.shape)
    # L^{-1} by forward substitution on the identity, then A^{-1} = L^{-T} L^{-1}.
    Linv = np.linalg.solve(L, eye)  # batched in C; L is triangular so this is exact
    return symmetrize(np.swapaxes(Linv, -1, -2) @ Linv)


@dataclass(frozen=True, eq=False)
class LinearGaussianController:
    """Time-varying linear-Gaussian controller p(u_t|x_t) = N(K_t x_t + k_t, cov_t).

    K (T, dU, dX), k (T, dU), cov (T, dU, dU), symmetric positive definite.
    Cached: ``chol`` (lower factors, (T, dU, dU)), ``prec`` (cov^-1), ``logdet`` (T,).
    """

    K: np.ndarray
    k: np.ndarray
    cov: np.ndarray
    _chol: np.ndarray | None = field(default=None, repr=False)

    def __post_init__(self):
        K = _as_float_array("K", self.K, 3)
        T, dU, dX = K.shape
        k = _as_float_array("k", self.k, 2)
        cov = _as_float_array("cov", self.cov, 3)
        _check_shape("k", k, (T, dU))
        _check_shape("cov", cov, (T, dU, dU))
        for name, a in (("K", K), ("k", k), ("cov", cov)):
            _check_finite(name, a)
        _check_symmetric("cov", cov)
        cov = symmetrize(cov)
        chol = self._chol if self._chol is not None else batched_cholesky("cov", cov)
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "k", k)
        object.__setattr__(self, "cov", cov)
        object.__setattr__(self, "_chol", np.asarray(chol, dtype=np.float64))

    @property
    def T(self) -> int:
        return self.K.shape[0]

    @property
    def dU(self) -> int:
        return self.K.shape[1]

    @property
    def dX(self) -> int:
        return self.K.shape[2]

    @property
    def chol(self) -> np.ndarray:
        """Lower Cholesky factors of cov, (T, dU, dU)."""
        return self._chol

    @cached_property
    def prec(self) -> np.ndarray:
        """cov^-1, (T, dU, dU), from the Cholesky factors."""
        return _chol_inverse(self._chol)

    @cached_property
    def logdet(self) -> np.ndarray:
        """log|cov_t|, (T,)."""
        return 2.0 * np.log(np.diagonal(self._chol, axis1=1, axis2=2)).sum(axis=1)

    def act(self, t: int, x: np.ndarray, noise: np.ndarray | None = None) -> np.ndarray:
        """u_t = K_t x + k_t + chol_t noise; x (dX,) or (N, dX), noise of matching (.., dU)."""
        u = x @ self.K[t].T + self.k[t]
        if noise is not None:
            u = u + noise @ self.chol[t].T
        return u

    def state_dict(self) -> dict:
        return {"K": self.K, "k": self.k, "cov": self.cov, "chol": self.chol}

    @classmethod
    def from_state_dict(cls, d: dict) -> "LinearGaussianController":
        """Inverse of ``state_dict``; the saved factor is reused, so a resumed run is bit-exact."""
        chol = d.get("chol")
        return cls(np.asarray(d["K"]), np.asarray(d["k"]), np.asarray(d["cov"]),
                   _chol=None if chol is None else np.asarray(chol))


@dataclass(frozen=True, eq=False)
class LinearGaussianDynamics:
    """Time-varying linear-Gaussian dynamics x_{t+1} ~ N(Fm_t [x_t; u_t] + fv_t, cov_t).

    Fm (T-1, dX, dX+dU), fv (T-1, dX), cov (T-1, dX, dX) symmetric positive semi-definite
    (a deterministic system may have zero noise), x0mu (dX,), x0cov (dX, dX) symmetric PSD.
    """

    Fm: np.ndarray
    fv: np.ndarray
    cov: np.ndarray
    x0mu: np.ndarray
    x0cov: np.ndarray

    def __post_init__(self):
        Fm = _as_float_array("Fm", self.Fm, 3)
        Tm1, dX, dXU = Fm.shape
        if dXU <= dX:
            raise ValueError(f"Fm: expected shape (T-1, dX, dX+dU) with dU >= 1, got {Fm.shape}")
        fv = _as_float_array("fv", self.fv, 2)
        cov = _as_float_array("cov", self.cov, 3)
        x0mu = _as_float_array("x0mu", self.x0mu, 1)
        x0cov = _as_float_array("x0cov", self.x0cov, 2)
        _check_shape("fv", fv, (Tm1, dX))
        _check_shape("cov", cov, (Tm1, dX, dX))
        _check_shape("x0mu", x0mu, (dX,))
        _check_shape("x0cov", x0cov, (dX, dX))
        for name, a in (("Fm", Fm), ("fv", fv), ("cov", cov), ("x0mu", x0mu), ("x0cov", x0cov)):
            _check_finite(name, a, timed=name not in ("x0mu", "x0cov"))
        _check_symmetric("cov", cov)
        _check_symmetric("x0cov", x0cov)
        cov = symmetrize(cov)
        x0cov = symmetrize(x0cov)
        _check_psd("cov", cov)
        _check_psd("x0cov", x0cov[None], timed=False)
        for name, a in (("Fm", Fm), ("fv", fv), ("cov", cov), ("x0mu", x0mu), ("x0cov", x0cov)):
            object.__setattr__(self, name, a)

    @property
    def T(self) -> int:
        return self.Fm.shape[0] + 1

    @property
    def dX(self) -> int:
        return self.Fm.shape[1]

    @property
    def dU(self) -> int:
        return self.Fm.shape[2] - self.Fm.shape[1]

    def state_dict(self) -> dict:
        return {n: getattr(self, n) for n in ("Fm", "fv", "cov", "x0mu", "x0cov")}

    @classmethod
    def from_state_dict(cls, d: dict) -> "LinearGaussianDynamics":
        return cls(**{n: np.asarray(d[n]) for n in ("Fm", "fv", "cov", "x0mu", "x0cov")})


def _check_psd(name: str, a: np.ndarray, timed: bool = True) -> None:
    """Positive semi-definite up to a relative tolerance; a (..., n, n) symmetric.

    A batch whose Cholesky factorization succeeds is positive definite (its smallest eigenvalue
    is above -c n eps |a|, far inside the tolerance) and passes without the eigenvalues, at a
    tenth of their cost (0.7 against 6.9 ms for 799 12 x 12 matrices); only a batch with a
    singular or indefinite matrix pays for ``eigvalsh``."""
    try:
        np.linalg.cholesky(a)
        return
    except np.linalg.LinAlgError:
        pass
    eig = np.linalg.eigvalsh(a)
    scale = np.maximum(np.abs(eig).max(axis=-1), 1e-300)
    bad = np.flatnonzero(eig.min(axis=-1) < -1e-9 * scale)
    if bad.size:
        where = f" at time step {bad[0]}" if timed else ""
        raise ValueError(
            f"{name}: not positive semi-definite{where} "
            f"(smallest eigenvalue {eig[bad[0]].min():.3g})"
        )


@dataclass(frozen=True, eq=False)
class QuadraticCost:
    """Quadratic cost l_t(z) = 1/2 z^T Cm_t z + z^T cv_t + cc_t, z = [x; u] (absolute coords).

    Cm (T, dX+dU, dX+dU) symmetric (not necessarily PD), cv (T, dX+dU), cc (T,).
    """

    Cm: np.ndarray
    cv: np.ndarray
    cc: np.ndarray

    def __post_init__(self):
        Cm = _as_float_array("Cm", self.Cm, 3)
        T, n, n2 = Cm.shape
        if n != n2:
            raise ValueError(f"Cm: expected shape (T, dX+dU, dX+dU), got {Cm.shape}")
        cv = _as_float_array("cv", self.cv, 2)
        cc = _as_float_array("cc", self.cc, 1)
        _check_shape("cv", cv, (T, n))
        _check_shape("cc", cc, (T,))
        for name, a in (("Cm", Cm), ("cv", cv), ("cc", cc)):
            _check_finite(name, a)
        _check_symmetric("Cm", Cm)
        object.__setattr__(self, "Cm", symmetrize(Cm))
        object.__setattr__(self, "cv", cv)
        object.__setattr__(self, "cc", cc)

    @property
    def T(self) -> int:
        return self.Cm.shape[0]

    def evaluate(self, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        """l_t at states X (N, T, dX) and actions U (N, T, dU): (N, T)."""
        Z = np.concatenate([X, U], axis=-1)
        return (
            0.5 * np.einsum("nti,tij,ntj->nt", Z, self.Cm, Z)
            + np.einsum("nti,ti->nt", Z, self.cv)
            + self.cc
        )

    @staticmethod
    def from_expansion(
        Z: np.ndarray, l: np.ndarray, lz: np.ndarray, lzz: np.ndarray
    ) -> "QuadraticCost":
        """Average per-sample expansions around points Z (N, T, n) into absolute coordinates.

        l (N, T) cost values, lz (N, T, n) gradients, lzz (N, T, n, n) Hessians at Z.
        l(z) ~= l + lz^T (z - Z) + 1/2 (z - Z)^T lzz (z - Z), re-centred at 0 and averaged.
        """
        Cm, cv, cc = expansion_sums(Z, l, lz, lzz)
        N = Z.shape[0]
        return QuadraticCost(Cm / N, cv / N, cc / N)


def expansion_sums(Z: np.ndarray, l: np.ndarray, lz: np.ndarray, lzz: np.ndarray):
    """Sums over the N samples of the re-centred expansions (see ``QuadraticCost.from_expansion``):
    (Cm (T, n, n), cv (T, n), cc (T,)); summing per chunk of samples bounds the memory."""
    lzzZ = np.einsum("ntij,ntj->nti", lzz, Z)
    cv = lz - lzzZ
    cc = l - np.einsum("nti,nti->nt", lz, Z) + 0.5 * np.einsum("nti,nti->nt", Z, lzzZ)
    return lzz.sum(axis=0), cv.sum(axis=0), cc.sum(axis=0)
