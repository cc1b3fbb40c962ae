"""The Task protocol (design.md section 4): every attribute the algorithms, samplers, runner and
report rely on, the optional ones with their defaults.

A task subclasses ``Task`` and sets or overrides:

required (no default)
    ``name``, ``dX``, ``dU``, ``dO``, ``T``, ``metric_name``, ``conditions``, ``test_conditions``;
    ``reset(cond) -> x0``, ``step(u) -> x`` (the condition of the last reset), ``cost(X, U, cond)
    -> (N, T)``, ``cost_expansion(X, U, cond, kin=None) -> QuadraticCost``, ``metric(X, cond) ->
    (N,)``, ``observe(X) -> obs`` (what a policy sees), ``init_controller(cond)``;
optional (the default in brackets)
    ``dt`` [1.0], ``metric_goal`` ["min"; "max" for distances travelled], ``metric_success``
    [None: the metric value that counts as solved], ``metric_stall_margin`` [None: the least
    improvement that counts as learning], ``actions`` ["commanded": the actions the dynamics fit
    and the cost see; "applied": clamped by ``applied_actions``], ``point_sites`` [[]: the sites
    whose mean is drawn as the path], ``cost_terms`` [[]];
    ``applied_actions(U)`` [U], ``set_state(cond, x)``, ``linearize(cond, x, u)`` and
    ``kinematics(X, cond, jacobian)`` [not supported: an error naming the task],
    ``batch_kinematics(X, cond)`` [None: no kinematics to share], ``evaluate(X, U, cond, kin)``
    [``cost`` and ``metric``], ``metric_extras(X, cond)`` [{}], ``rollout(cond, act)`` [reset,
    then step T - 1 times], ``rollout_linear(cond, K, ff)`` [``rollout`` with u = K_t x + ff_t],
    ``render(x, cond, path)`` [None: nothing to draw], ``close()`` [nothing],
    ``conditions_by_label()`` [{label: condition} of the training and test conditions].

Cost, expansion and metric take the condition, because the target (a hole's position) differs
between conditions.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["Task", "Condition", "SimulationError"]


class SimulationError(RuntimeError):
    """The physics became unstable (MuJoCo reset the data after a bad acceleration)."""


@dataclass(frozen=True, eq=False)
class Condition:
    """One training or test condition: an initial state and model edits (e.g. a hole position).

    x0 (dX,) initial state; target (3,) world position of the target site under this condition
    (None when the task has no target); edits: {"body_pos"|"site_pos"|"geom_pos": {name: xyz}}.
    Conditions compare by identity (each one owns its simulator in the task).
    """

    index: int
    test: bool
    x0: np.ndarray
    target: np.ndarray | None
    edits: dict = field(default_factory=dict)

    @property
    def label(self) -> str:
        return f"{'test' if self.test else 'train'}{self.index}"


class Task:
    """What algorithms, samplers and the runner use of a task (module docstring)."""

    name: str
    dX: int
    dU: int
    dO: int
    T: int
    metric_name: str
    conditions: list
    test_conditions: list
    dt: float = 1.0
    metric_goal: str = "min"
    metric_success: float | None = None
    metric_stall_margin: float | None = None
    actions: str = "commanded"
    point_sites: list = []
    cost_terms: list = []

    # -- required -----------------------------------------------------------------------
    def reset(self, cond: Condition) -> np.ndarray:
        raise NotImplementedError

    def step(self, u: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def cost(self, X: np.ndarray, U: np.ndarray, cond: Condition) -> np.ndarray:
        raise NotImplementedError

    def cost_expansion(self, X, U, cond, kin=None):
        raise NotImplementedError

    def metric(self, X: np.ndarray, cond: Condition) -> np.ndarray:
        raise NotImplementedError

    def observe(self, X: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def init_controller(self, cond: Condition):
        raise NotImplementedError

    # -- optional -----------------------------------------------------------------------
    def _unsupported(self, what: str):
        raise NotImplementedError(f"task {getattr(self, 'name', type(self).__name__)} has no {what}")

    def set_state(self, cond: Condition, x: np.ndarray) -> np.ndarray:
        self._unsupported("set_state")

    def linearize(self, cond: Condition, x: np.ndarray, u: np.ndarray):
        self._unsupported("known model (linearize)")

    def kinematics(self, X: np.ndarray, cond: Condition, jacobian: bool = True) -> dict:
        self._unsupported("kinematics")

    def applied_actions(self, U: np.ndarray) -> np.ndarray:
        return U

    def batch_kinematics(self, X: np.ndarray, cond: Condition) -> dict | None:
        return None

    def evaluate(self, X: np.ndarray, U: np.ndarray, cond: Condition, kin: dict | None = None):
        """(cost (N, T), metric (N,)) of rollouts X, U."""
        return self.cost(X, U, cond), self.metric(X, cond)

    def metric_extras(self, X: np.ndarray, cond: Condition) -> dict:
        return {}

    def rollout(self, cond: Condition, act) -> tuple[np.ndarray, np.ndarray]:
        """One rollout with act(t, x) -> u: X (T, dX), U (T, dU) (commanded); the last action is
        recorded but not simulated (no state follows it)."""
        X = np.empty((self.T, self.dX))
        U = np.empty((self.T, self.dU))
        x = self.reset(cond)
        for t in range(self.T):
            X[t] = x
            U[t] = act(t, x)
            if t < self.T - 1:
                x = self.step(U[t])
        return X, U

    def rollout_linear(self, cond: Condition, K: np.ndarray, ff: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``rollout`` with u_t = K_t x_t + ff_t (K (T, dU, dX), ff (T, dU))."""
        return self.rollout(cond, lambda t, x: K[t] @ x + ff[t])

    def render(self, x: np.ndarray, cond: Condition, path: np.ndarray | None = None) -> np.ndarray | None:
        return None

    def close(self) -> None:
        pass

    def conditions_by_label(self) -> dict:
        """{label: Condition} of the training and test conditions."""
        return {c.label: c for c in list(self.conditions) + list(self.test_conditions)}
