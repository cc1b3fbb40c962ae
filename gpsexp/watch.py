"""Reading a policy's learning curve for the console: has it stalled? (pure functions)

``stalled(values, goal, margin, window, success)``: the curve (one value per iteration, newest
last) has stalled when it has at least ``window + 1`` values, its best over the last ``window``
iterations is not better than its value ``window`` iterations ago by ``margin``, and its best so
far has not reached ``success`` (None: no success level). ``stall_message`` words it in one line.
The runner checks the policy's noise-free metric on the training conditions after every
iteration (``stall_iterations`` in conf/config.yaml, the task's ``metric.stall_margin`` and
``metric.success``) and warns once per seed; the run's summary repeats it.
"""
from __future__ import annotations

import math

__all__ = ["stalled", "stall_message", "settings", "check_rows"]


def _better(a: float, b: float, goal: str) -> bool:
    return a < b if goal == "min" else a > b


def stalled(values, goal: str, margin: float, window: int, success: float | None = None) -> bool:
    """True if the curve ``values`` has stalled (module docstring); goal "min" or "max"."""
    v = [float(x) for x in values if x is not None and math.isfinite(float(x))]
    if window < 1 or len(v) < window + 1:
        return False
    best_all = min(v) if goal == "min" else max(v)
    if success is not None and not _better(success, best_all, goal):
        return False  # reached the success level at some point
    old, recent = v[-window - 1], v[-window:]
    best = min(recent) if goal == "min" else max(recent)
    gain = (old - best) if goal == "min" else (best - old)
    return gain < margin


def stall_message(metric: str, values, goal: str, margin: float, window: int, success: float | None = None,
                  controllers: float | None = None) -> str:
    """One line: what stalled, by how much it moved, and where to look."""
    v = [float(x) for x in values]
    best = min(v) if goal == "min" else max(v)
    goal_txt = "" if success is None else f", short of {success:g}"
    ctrl = "" if controllers is None or not math.isfinite(controllers) else f" (its controllers: {controllers:.4g})"
    return (f"policy_{metric} has not improved by {margin:g} in {window} iterations: {v[0]:.4g} at the start, "
            f"best {best:.4g}, now {v[-1]:.4g}{goal_txt}{ctrl}; the policy is not learning what its "
            "controllers do (see diag/policy_fit_r2 and diag/policy_error_on_policy)")


def settings(task, resolved: dict) -> dict:
    """{"margin", "success", "window"} of a task (its metric's stall_margin and success) and a
    resolved config (stall_iterations)."""
    return {"margin": task.metric_stall_margin, "success": task.metric_success,
            "window": int(resolved.get("stall_iterations") or 0)}


def check_rows(rows: list[dict], metric: str, goal: str, stall: dict | None) -> str | None:
    """The stall message of a run's rows (one dict of metrics per iteration) if its policy's curve
    ``policy_<metric>`` has stalled at the last row, else None (also without a policy, or when
    ``stall`` has no margin or window)."""
    if not stall or not stall.get("margin") or not stall.get("window"):
        return None
    key = f"policy_{metric}"
    curve = [r[key] for r in rows if key in r]
    if not curve or not stalled(curve, goal, stall["margin"], stall["window"], stall.get("success")):
        return None
    return stall_message(metric, curve, goal, stall["margin"], stall["window"], stall.get("success"),
                         rows[-1].get(f"eval_{metric}"))
