"""Peg insertion helpers (Appendix B): inverse kinematics and a scripted insertion controller.

The peg tasks themselves are plain ``MujocoTask`` s built from ``assets/peg2d.xml`` /
``assets/peg3d.xml`` and ``conf/task/peg2d.yaml`` / ``peg3d.yaml``. This module only provides a
known-model reference motion, used by ``scripts/peg_feasibility.py`` and the tests to show that the
peg really fits (and that the slot really blocks a misaimed peg):

* ``solve_ik``: damped least squares on two points of the peg (tip and top, i.e. position and
  axis of the peg).
* ``insertion_plan``: a joint-space path (T, nq): minimum-jerk move from the initial pose to a pose
  with the peg vertical above the hole, then a straight vertical descent of the tip to just below
  the slot bottom (IK at every step), then hold.
* ``scripted_insertion``: tracks the plan with a computed-torque PD controller
  u = M(q)(qdd* + kp (q* - q) + kd (qd* - qd)) + c(q, qd) - qfrc_passive, clipped to the motor
  limits, on the task's own simulator (``task.reset`` / ``task.step``). Returns X (T, dX), U (T, dU).

Design choice (2D): the paper lists "6 state dimensions and 2 action dimensions" for 2D
insertion. Three hinge joints give the 6 state dimensions, and a fully actuated arm then needs
3 torques (2 torques would need a passive joint), so peg2d has dU = 3.
"""
from __future__ import annotations

import mujoco
import numpy as np

__all__ = ["solve_ik", "insertion_plan", "scripted_insertion", "min_jerk"]


def _site(model, name: str) -> int:
    i = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, name)
    if i < 0:
        raise ValueError(f"no site named {name!r} in the model")
    return i


def solve_ik(model, q_init: np.ndarray, tip_target: np.ndarray, top_target: np.ndarray,
             tip_site: str = "tip", iters: int = 300, damping: float = 1e-4, tol: float = 1e-9,
             data=None) -> np.ndarray:
    """Joint angles (nq,) putting the peg tip at tip_target and the peg top at top_target.

    Damped least squares (Levenberg-Marquardt) on the stacked 6-vector of point errors, started at
    q_init. The peg length is fixed, so only the direction of top - tip matters for the top.
    Raises ValueError when the residual stays above 1 mm (target out of reach).
    """
    m = model
    d = mujoco.MjData(m) if data is None else data
    s = _site(m, tip_site)
    b = m.site_bodyid[s]
    q = np.array(q_init, dtype=np.float64)
    Jt, Jb = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    tip_target, top_target = np.asarray(tip_target, float), np.asarray(top_target, float)
    for _ in range(iters):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        e = np.concatenate([tip_target - d.site_xpos[s], top_target - d.xpos[b]])
        if e @ e < tol:
            break
        mujoco.mj_jacSite(m, d, Jt, None, s)
        mujoco.mj_jacBody(m, d, Jb, None, b)
        J = np.vstack([Jt, Jb])
        A = J.T @ J + damping * np.eye(m.nv)
        q = q + np.linalg.solve(A, J.T @ e)
    if np.linalg.norm(e) > 1e-3:
        raise ValueError(f"IK did not converge: residual {np.linalg.norm(e):.4f} for tip {tip_target}")
    return q


def min_jerk(s: np.ndarray) -> np.ndarray:
    """Minimum-jerk time scaling 10 s^3 - 15 s^4 + 6 s^5 of s in [0, 1]."""
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10 - 15 * s + 6 * s**2)


def insertion_plan(task, cond, aim_offset=(0.0, 0.0, 0.0), approach_height: float = 0.3,
                   overshoot: float = 0.01, t_move: float = 3.0, t_descend: float = 3.0,
                   peg_length: float = 0.5) -> np.ndarray:
    """Desired joint angles (T, nq) for a scripted insertion into condition ``cond``'s hole.

    The tip goes to target + aim_offset + [0, 0, approach_height] with the peg vertical (min-jerk
    in joint space over t_move seconds), then descends vertically to target + aim_offset -
    [0, 0, overshoot] over t_descend seconds, then holds. aim_offset (3,) misaims the peg.
    """
    m = task.physics(cond).model
    d = mujoco.MjData(m)
    nq, T, dt = task.nq, task.T, task.dt
    q0 = cond.x0[:nq]
    up = np.array([0.0, 0.0, 1.0])
    goal = np.asarray(cond.target, float) + np.asarray(aim_offset, float)
    above = goal + approach_height * up
    q_above = solve_ik(m, q0, above, above + peg_length * up, data=d)
    t = np.arange(T) * dt
    Q = np.empty((T, nq))
    n1 = t <= t_move
    Q[n1] = q0 + min_jerk(t[n1] / t_move)[:, None] * (q_above - q0)
    q = q_above
    for i in np.flatnonzero(~n1):
        s = min_jerk((t[i] - t_move) / t_descend)
        tip = above + s * (goal - above - overshoot * up)
        q = solve_ik(m, q, tip, tip + peg_length * up, iters=50, data=d)
        Q[i] = q
    return Q


def scripted_insertion(task, cond, aim_offset=(0.0, 0.0, 0.0), kp: float = 100.0, kd: float = 20.0,
                       **plan_kwargs):
    """Run the computed-torque tracker of ``insertion_plan`` on the task; returns X (T, dX), U (T, dU).

    X[t] is the state at which U[t] is applied (X[0] = x0), as in the task's sampling convention.
    """
    Q = insertion_plan(task, cond, aim_offset, **plan_kwargs)
    dt = task.dt
    Qd = np.gradient(Q, dt, axis=0)
    Qdd = np.gradient(Qd, dt, axis=0)
    m, nq, T = task.physics(cond).model, task.nq, task.T
    lo, hi = m.actuator_ctrlrange[:, 0], m.actuator_ctrlrange[:, 1]
    act_dof = m.jnt_dofadr[m.actuator_trnid[:, 0]]
    gear = m.actuator_gear[:, 0]
    M = np.zeros((m.nv, m.nv))
    X = np.empty((T, task.dX))
    U = np.empty((T, task.dU))
    x = task.reset(cond)
    d = mujoco.MjData(m)  # model terms at the current state, without touching the simulator's data
    for t in range(T):
        X[t] = x
        q, qd = x[:nq], x[nq:]
        d.qpos[:], d.qvel[:] = q, qd
        mujoco.mj_forward(m, d)
        mujoco.mj_fullM(m, d, M)
        tau = M @ (Qdd[t] + kp * (Q[t] - q) + kd * (Qd[t] - qd)) + d.qfrc_bias - d.qfrc_passive
        U[t] = np.clip(tau[act_dof] / gear, lo, hi)
        x = task.step(U[t])
    return X, U
