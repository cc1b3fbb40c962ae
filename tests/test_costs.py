"""Cost terms of Appendix B (gpsexp/tasks/costs.py): values, gradients, Hessians vs finite differences.

The point-cost derivatives are checked through the full task cost on peg2d and peg3d, i.e. through
the MuJoCo site Jacobian. The l12 state Hessian is Gauss-Newton (J^T H J): it is compared with the
true FD Hessian where the tip is at the target (GN is exact there) and elsewhere with the FD Hessian
of l12 composed with the linearized kinematics.
"""
from __future__ import annotations

import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402

from gpsexp.lingauss import QuadraticCost  # noqa: E402
from gpsexp.tasks import make_task  # noqa: E402
from gpsexp.tasks.costs import (ActionCost, CostTerms, PointL12Cost, StateTargetCost,  # noqa: E402
                                build_term, l12)
from gpsexp.tasks.peg import solve_ik  # noqa: E402

CONF = Path(__file__).resolve().parents[1] / "conf" / "task"


@pytest.fixture(scope="module", params=["peg2d", "peg3d"])
def task(request):
    cfg = OmegaConf.load(CONF / f"{request.param}.yaml")
    cfg.T = 4
    return make_task(cfg)


def random_XU(task, rng, N=2, T=3):
    X = np.concatenate([rng.uniform(-np.pi, np.pi, (N, T, task.nq)), rng.normal(0, 1, (N, T, task.nq))], -1)
    U = rng.normal(0, 5, (N, T, task.dU))
    return X, U


def at_target(task):
    """A state (dX,) with the tip exactly at the target (peg vertical), zero velocity."""
    cond = task.conditions[0]
    q = solve_ik(task.model, cond.x0[: task.nq], cond.target, cond.target + [0, 0, 0.5], tol=1e-28)
    return np.concatenate([q, np.zeros(task.nq)])


def fd_grad(f, Z, h):
    """Central FD of a per-step function f(Z) -> (N, T) w.r.t. each coordinate of Z (N, T, n)."""
    G = np.empty(Z.shape)
    for i in range(Z.shape[-1]):
        E = np.zeros(Z.shape[-1])
        E[i] = h
        G[..., i] = (f(Z + E) - f(Z - E)) / (2 * h)
    return G


def fd_hess(f, Z, h):
    """Central second differences of f(Z) -> (N, T): (N, T, n, n)."""
    n = Z.shape[-1]
    H = np.empty(Z.shape + (n,))
    I = np.eye(n) * h
    for i in range(n):
        for j in range(n):
            H[..., i, j] = (f(Z + I[i] + I[j]) - f(Z + I[i] - I[j]) - f(Z - I[i] + I[j]) + f(Z - I[i] - I[j])) / (4 * h * h)
    return H


# -- l12 -------------------------------------------------------------------------------------
@pytest.mark.parametrize("alpha", [1e-5, 0.1])
@pytest.mark.parametrize("sqrt_term", [True, False])
def test_l12_value_gradient_hessian(alpha, sqrt_term):
    rng = np.random.default_rng(0)
    z = rng.normal(0, 0.3, (4, 3))
    z[0] = [0.002, -0.001, 0.0005]  # inside the soft-l1 region of alpha 1e-5
    v, g, H = l12(z, alpha, sqrt_term)
    s = np.sum(z**2, -1)
    np.testing.assert_allclose(v, 0.5 * s + (np.sqrt(alpha + s) if sqrt_term else 0.0), rtol=1e-14)
    f = lambda Z: l12(Z, alpha, sqrt_term)[0]
    h = 1e-7
    gfd = np.stack([(f(z + h * e) - f(z - h * e)) / (2 * h) for e in np.eye(3)], -1)
    np.testing.assert_allclose(g, gfd, rtol=1e-6, atol=1e-7)
    Hfd = np.stack([(l12(z + h * e, alpha, sqrt_term)[1] - l12(z - h * e, alpha, sqrt_term)[1]) / (2 * h)
                    for e in np.eye(3)], -1)
    np.testing.assert_allclose(H, Hfd, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(H, np.swapaxes(H, -1, -2))
    assert np.all(np.linalg.eigvalsh(H) > 0)  # l12 is strictly convex


def test_l12_at_zero():
    v, g, H = l12(np.zeros((1, 3)), 1e-4)
    np.testing.assert_allclose(v, [0.01])
    np.testing.assert_allclose(g, 0.0)
    np.testing.assert_allclose(H[0], (1 + 100.0) * np.eye(3))


# -- action and state terms -------------------------------------------------------------------
@pytest.mark.parametrize("wu", [1e-6, [1.0, 2.0, 0.5]])
def test_action_cost_exact(wu):
    rng = np.random.default_rng(1)
    X, U = rng.normal(size=(2, 3, 4)), rng.normal(size=(2, 3, 3))
    acc = CostTerms.zeros(2, 3, 4, 3)
    ActionCost(wu)(X, U, None, acc)
    w = np.broadcast_to(np.asarray(wu, float), (3,))
    np.testing.assert_allclose(acc.l, 0.5 * np.sum(w * U**2, -1), rtol=1e-14)

    def f(V):
        a = CostTerms.zeros(2, 3, 4, 3, False)
        ActionCost(wu)(X, V, None, a)
        return a.l

    np.testing.assert_allclose(acc.lu, fd_grad(f, U, 1e-5), rtol=1e-7, atol=1e-12)
    np.testing.assert_allclose(acc.luu, np.broadcast_to(np.diag(w), (2, 3, 3, 3)))
    np.testing.assert_allclose(acc.luu, fd_hess(f, U, 0.5), atol=1e-8)  # quadratic: FD exact
    assert not acc.lx.any() and not acc.lxx.any() and not acc.lux.any()


@pytest.mark.parametrize("index", [2, -1])
def test_state_target_cost_exact(index):
    rng = np.random.default_rng(2)
    X, U = rng.normal(size=(2, 3, 5)), rng.normal(size=(2, 3, 2))
    term = StateTargetCost(index=index, target=2.0, weight=3.0)
    acc = CostTerms.zeros(2, 3, 5, 2)
    term(X, U, None, acc)
    np.testing.assert_allclose(acc.l, 1.5 * (X[..., index] - 2.0) ** 2, rtol=1e-14)

    def f(Z):
        a = CostTerms.zeros(2, 3, 5, 2, False)
        term(Z, U, None, a)
        return a.l

    np.testing.assert_allclose(acc.lx, fd_grad(f, X, 1e-6), rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(acc.lxx, fd_hess(f, X, 1e-3), atol=1e-6)
    assert not acc.lu.any() and not acc.luu.any()


# -- the full peg cost through the site Jacobian ----------------------------------------------
def test_task_cost_gradient_vs_fd(task):
    rng = np.random.default_rng(3)
    X, U = random_XU(task, rng)
    X[0, 0] = at_target(task)
    X[0, 1] = at_target(task) + np.r_[rng.normal(0, 1e-3, task.nq), np.zeros(task.nq)]  # soft-l1 region
    cond = task.conditions[0]
    terms = task.cost_terms_at(X, U, cond)
    gx = fd_grad(lambda Z: task.cost(Z, U, cond), X, 1e-7)
    gu = fd_grad(lambda V: task.cost(X, V, cond), U, 1e-4)
    np.testing.assert_allclose(terms.lx, gx, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(terms.lu, gu, rtol=1e-6, atol=1e-12)
    assert not terms.lx[..., task.nq:].any()  # the cost does not depend on velocities


def test_task_cost_u_hessian_exact(task):
    rng = np.random.default_rng(4)
    X, U = random_XU(task, rng)
    cond = task.conditions[0]
    terms = task.cost_terms_at(X, U, cond)
    Hu = fd_hess(lambda V: task.cost(X, V, cond), U, 1.0)  # quadratic in u: FD exact up to rounding
    np.testing.assert_allclose(terms.luu, Hu, atol=1e-9)
    np.testing.assert_allclose(terms.luu, np.broadcast_to(1e-6 * np.eye(task.dU), terms.luu.shape))
    assert not terms.lux.any()


def test_task_cost_x_hessian_exact_at_target(task):
    """Where the tip is at the target the gradient of l12 vanishes and Gauss-Newton is exact."""
    cond = task.conditions[0]
    X = at_target(task)[None, None]
    U = np.zeros((1, 1, task.dU))
    terms = task.cost_terms_at(X, U, cond)
    f = lambda Z: task.cost(Z, U, cond)
    Hfd = fd_hess(f, X, 1e-5)
    scale = np.abs(terms.lxx).max()
    assert scale > 100  # the soft-l1 curvature 1/sqrt(alpha) dominates at the target
    np.testing.assert_allclose(terms.lxx, Hfd, atol=1e-4 * scale)


def test_task_cost_x_hessian_is_gauss_newton_elsewhere(task):
    """Away from the target lxx = FD Hessian of q -> l12(p(q0) + J(q0)(q - q0) - p*)."""
    rng = np.random.default_rng(5)
    X, U = random_XU(task, rng, N=1, T=2)
    cond = task.conditions[0]
    terms = task.cost_terms_at(X, U, cond)
    kin = task.kinematics(X, cond)
    P, J = kin["point"], kin["point_jac"]
    nq = task.nq

    def linearized(Z):
        p = P + np.einsum("ntdq,ntq->ntd", J, Z[..., :nq] - X[..., :nq])
        return l12(p - cond.target, 1e-5)[0]

    H_gn = fd_hess(linearized, X, 1e-4)
    np.testing.assert_allclose(terms.lxx, H_gn, atol=1e-5)
    # and this differs from the true Hessian here (second-order kinematics is dropped on purpose)
    H_true = fd_hess(lambda Z: task.cost(Z, U, cond), X, 1e-4)
    assert np.abs(H_true[..., :nq, :nq] - terms.lxx[..., :nq, :nq]).max() > 1e-2
    assert np.all(np.linalg.eigvalsh(terms.lxx) > -1e-10)  # GN keeps the state block PSD


def test_cost_expansion_reproduces_cost_and_gradient(task):
    rng = np.random.default_rng(6)
    X, U = random_XU(task, rng, N=1, T=task.T)
    cond = task.conditions[0]
    qc = task.cost_expansion(X, U, cond)
    assert isinstance(qc, QuadraticCost) and qc.Cm.shape == (task.T, task.dX + task.dU, task.dX + task.dU)
    Z = np.concatenate([X[0], U[0]], -1)
    model = 0.5 * np.einsum("ti,tij,tj->t", Z, qc.Cm, Z) + np.einsum("ti,ti->t", Z, qc.cv) + qc.cc
    np.testing.assert_allclose(model, task.cost(X, U, cond)[0], rtol=1e-9, atol=1e-12)
    grad = np.einsum("tij,tj->ti", qc.Cm, Z) + qc.cv
    terms = task.cost_terms_at(X, U, cond)
    np.testing.assert_allclose(grad, terms.gradient()[0], rtol=1e-9, atol=1e-9)
    # the cost is quadratic in u, so the expansion is exact along u
    dU = rng.normal(0, 3, U.shape)
    Z2 = np.concatenate([X[0], U[0] + dU[0]], -1)
    model2 = 0.5 * np.einsum("ti,tij,tj->t", Z2, qc.Cm, Z2) + np.einsum("ti,ti->t", Z2, qc.cv) + qc.cc
    np.testing.assert_allclose(model2, task.cost(X, U + dU, cond)[0], rtol=1e-9, atol=1e-12)


def test_cost_expansion_averages_samples(task):
    rng = np.random.default_rng(7)
    X, U = random_XU(task, rng, N=2, T=task.T)
    cond = task.conditions[0]
    both = task.cost_expansion(X, U, cond)
    a, b = task.cost_expansion(X[:1], U[:1], cond), task.cost_expansion(X[1:], U[1:], cond)
    np.testing.assert_allclose(both.Cm, 0.5 * (a.Cm + b.Cm))
    np.testing.assert_allclose(both.cv, 0.5 * (a.cv + b.cv))
    np.testing.assert_allclose(both.cc, 0.5 * (a.cc + b.cc))


# -- bad specs ---------------------------------------------------------------------------------
@pytest.mark.parametrize("spec, match", [
    ({"type": "quartic"}, "unknown cost term type 'quartic'"),
    ({"wu": 1.0}, "unknown cost term type None"),
    ({"type": "action", "wu": -1.0}, "wu must be >= 0"),
    ({"type": "action"}, "cost term 'action': bad parameters"),
    ({"type": "action", "wu": 1.0, "wp": 2.0}, r"bad parameters \['wp', 'wu'\]"),
    ({"type": "point_l12", "wp": 1.0, "alpha": 0.0}, "alpha > 0"),
    ({"type": "point_l12", "wp": -1.0}, "wp >= 0"),
    ({"type": "state_target", "index": 0, "target": 1.0, "weight": -2.0}, "weight must be >= 0"),
])
def test_bad_cost_specs_raise(spec, match):
    with pytest.raises(ValueError, match=match):
        build_term(spec)


def test_bad_term_shapes_raise():
    X, U = np.zeros((1, 2, 4)), np.zeros((1, 2, 3))
    with pytest.raises(ValueError, match="wu has 2 entries, the task has 3 actions"):
        ActionCost([1.0, 2.0])(X, U, None, CostTerms.zeros(1, 2, 4, 3))
    with pytest.raises(ValueError, match="index 4 out of range for dX=4"):
        StateTargetCost(4, 0.0, 1.0)(X, U, None, CostTerms.zeros(1, 2, 4, 3))


def test_bad_task_cost_config_raises(task):
    cfg = OmegaConf.to_container(OmegaConf.load(CONF / "peg2d.yaml"))
    cfg["cost"] = [{"type": "point_l12", "wp": 1.0, "alpha": -1e-5}]
    with pytest.raises(ValueError, match="alpha > 0"):
        make_task(cfg)
    X, U = np.zeros((1, 2, task.dX)), np.zeros((1, 2, task.dU + 1))
    with pytest.raises(ValueError, match="expected X"):
        task.cost(X, U, task.conditions[0])
    assert isinstance(build_term({"type": "point_l12", "wp": 1.0}), PointL12Cost)


def test_cost_terms_gradient_and_hessian_are_the_blocks_whether_views_or_not():
    """``CostTerms.zeros`` keeps the blocks as views of one gradient and one Hessian array; the
    full arrays equal the concatenated blocks (with lxu = lux^T), also after a term replaces a
    block by a new array instead of adding in place."""
    rng = np.random.default_rng(3)
    N, T, dX, dU = 2, 3, 4, 2
    acc = CostTerms.zeros(N, T, dX, dU)
    acc.lx += rng.normal(size=acc.lx.shape)
    acc.lu += rng.normal(size=acc.lu.shape)
    acc.lxx += rng.normal(size=acc.lxx.shape)
    acc.luu += rng.normal(size=acc.luu.shape)
    acc.lux += rng.normal(size=acc.lux.shape)

    def expected(a):
        top = np.concatenate([a.lxx, np.swapaxes(a.lux, -1, -2)], axis=-1)
        return (np.concatenate([a.lx, a.lu], -1),
                np.concatenate([top, np.concatenate([a.lux, a.luu], -1)], -2))

    g, H = expected(acc)
    np.testing.assert_array_equal(acc.gradient(), g)
    np.testing.assert_array_equal(acc.hessian(), H)
    np.testing.assert_array_equal(acc.hessian(), H)  # idempotent
    acc.lux = acc.lux + 1.0  # a new array: the views no longer hold the sum
    acc.lx = acc.lx * 2.0
    g, H = expected(acc)
    np.testing.assert_array_equal(acc.gradient(), g)
    np.testing.assert_array_equal(acc.hessian(), H)
