"""Reading a policy's learning curve for the console: has it stalled? (pure functions)

``stalled(values, goal, margin, window, success)``: the curve (one value per iteration, newest
last) has stalled when it has at least ``window + 1`` values, its best over the last ``window``
iterations is not better than its value ``window`` iterations ago by ``margin``, and its best so
far has not reached ``success`` (None: no success level). ``lagging(policy, controllers, goal,
margin, window)``: over the last ``window`` iterations the policy stayed short of its
controllers' noise-free rollouts: the median of its shortfall is above ``margin`` and so is its
shortfall now (a policy that touches success once and then sits at the slot's mouth while its
controllers insert; not one that has just caught up).
``stall_message`` and ``lag_message`` word them in one line. The runner checks the policy's
noise-free metric on the training conditions after every iteration (``stall_iterations`` in the
config, the task's ``metric.stall_margin`` and ``metric.success``) and warns once per seed; the
run's summary repeats it.
"""
from __future__ import annotations

import math

__all__ = ["stalled", "lagging", "stall_message", "lag_message", "settings", "check_rows"]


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


def lagging(policy, controllers, goal: str, margin: float, window: int) -> float | None:
    """The median shortfall of the policy against its controllers over the last ``window``
    iterations (policy - controllers for a minimized metric, controllers - policy for a maximized
    one) when it and the newest shortfall are above ``margin``, else None (also with ``window`` pairs
    or fewer: as ``stalled``, it reads a curve once it has window + 1 values)."""
    pairs = [(float(p), float(c)) for p, c in zip(policy, controllers)
             if p is not None and c is not None and math.isfinite(float(p)) and math.isfinite(float(c))]
    if window < 1 or len(pairs) <= window:
        return None
    gaps = [(p - c) if goal == "min" else (c - p) for p, c in pairs[-window:]]
    if gaps[-1] <= margin:  # the policy is where its controllers are now
        return None
    gaps.sort()
    mid = len(gaps) // 2
    median = gaps[mid] if len(gaps) % 2 else 0.5 * (gaps[mid - 1] + gaps[mid])
    return median if median > margin else None


def lag_message(metric: str, gap: float, window: int, policy: float, controllers: float) -> str:
    """One line: the policy has stayed short of its controllers."""
    return (f"policy_{metric} has stayed short of its controllers for {window} iterations: median shortfall "
            f"{gap:.4g} (now policy {policy:.4g}, controllers {controllers:.4g}); the policy does not do what its "
            "controllers do (see diag/policy_fit_r2_q1..q4 and diag/policy_error_on_policy_q1..q4)")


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
    key, ckey = f"policy_{metric}", f"eval_{metric}"
    curve = [r[key] for r in rows if key in r]
    if not curve:
        return None
    if stalled(curve, goal, stall["margin"], stall["window"], stall.get("success")):
        return stall_message(metric, curve, goal, stall["margin"], stall["window"], stall.get("success"),
                             rows[-1].get(ckey))
    pairs = [(r[key], r[ckey]) for r in rows if key in r and ckey in r]
    gap = lagging([p for p, _ in pairs], [c for _, c in pairs], goal, stall["margin"], stall["window"])
    if gap is None:
        return None
    return lag_message(metric, gap, stall["window"], pairs[-1][0], pairs[-1][1])
