"""A stub task with exactly linear dynamics and a quadratic cost, shared by the algorithm tests.

x_{t+1} = A x_t + B u_t (noise-free), x_0 = 0, cost 1/2 |x - x*|^2 + 1/2 r u^2, metric the closest
approach of x_0 to its target. A fitted linear model is exact here. ``J(ctrl)`` is the exact
expected total cost of a linear-Gaussian controller (lqg.forward on the true model); ``J_star``
the optimum over all controllers (the LQR gains with covariance -> 0).
"""
from __future__ import annotations

import numpy as np

from gpsexp import lqg
from gpsexp.lingauss import LinearGaussianController, LinearGaussianDynamics, QuadraticCost
from gpsexp.tasks.base import Condition, Task


class LinearTask(Task):
    """T time steps, action weight r, initial controller u = -x_0 - 0.5 x_1 + N(0, init_var)."""

    metric_name = "target_distance"
    name = "lq"

    def __init__(self, T=20, r=1e-2, init_var=1.0):
        dt = 0.1
        self.A = np.array([[1.0, dt], [0.0, 0.9]])
        self.B = np.array([[0.0], [dt]])
        self.T, self.dX, self.dU, self.dO, self.r = T, 2, 1, 2, r
        self.init_var = init_var
        self.target = np.array([1.0, 0.0])
        self.conditions = [Condition(0, False, np.zeros(2), None)]
        self.test_conditions = []

    def reset(self, cond):
        self.x = cond.x0.copy()
        return self.x.copy()

    def step(self, u):
        self.x = self.A @ self.x + self.B @ np.atleast_1d(u)
        return self.x.copy()

    def cost(self, X, U, cond):
        return 0.5 * ((X - self.target) ** 2).sum(-1) + 0.5 * self.r * (U**2).sum(-1)

    def cost_expansion(self, X, U, cond):
        N, T = X.shape[:2]
        Z = np.concatenate([X, U], axis=-1)
        lz = np.concatenate([X - self.target, self.r * U], axis=-1)
        H = np.diag([1.0, 1.0, self.r])
        return QuadraticCost.from_expansion(Z, self.cost(X, U, cond), lz, np.broadcast_to(H, (N, T, 3, 3)))

    def metric(self, X, cond):
        return np.abs(X[:, :, 0] - self.target[0]).min(axis=1)

    def observe(self, X):
        return X

    def init_controller(self, cond):
        K = np.repeat(np.array([[-1.0, -0.5]])[None], self.T, 0)
        return LinearGaussianController(K, np.zeros((self.T, 1)), np.full((self.T, 1, 1), self.init_var))

    def true_model(self):
        T = self.T
        Fm = np.repeat(np.hstack([self.A, self.B])[None], T - 1, 0)
        dyn = LinearGaussianDynamics(Fm, np.zeros((T - 1, 2)), np.zeros((T - 1, 2, 2)), np.zeros(2), np.zeros((2, 2)))
        H = np.diag([1.0, 1.0, self.r])
        cv = np.concatenate([-self.target, [0.0]])
        cost = QuadraticCost(np.repeat(H[None], T, 0), np.repeat(cv[None], T, 0),
                             np.full(T, 0.5 * self.target @ self.target))
        return dyn, cost

    def J(self, ctrl) -> float:
        dyn, cost = self.true_model()
        mu, sigma = lqg.forward(dyn, ctrl)
        return float(lqg.expected_cost(cost, mu, sigma).sum())

    def J_star(self) -> float:
        opt = lqg.backward(*self.true_model())
        return self.J(LinearGaussianController(opt.K, opt.k, np.full_like(opt.cov, 1e-12)))
