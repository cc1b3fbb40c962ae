"""Rollout animations: an animated GIF of one rollout, a frame every few control steps.

``frame_steps(T, stride)`` gives the time steps drawn (0, stride, 2 stride, ..., and T - 1);
``rollout_gif(task, cond, X, stride, width)`` renders them with ``task.render`` (the end-effector
path so far drawn in red, as the PNG renders) and returns the GIF's bytes, or None where nothing can
render (the task's render returns None and has warned). Frames are scaled to ``width`` pixels and
play at the rollout's own speed (frame duration stride * dt), looping.
"""
from __future__ import annotations

import io

import numpy as np

__all__ = ["frame_steps", "default_stride", "rollout_gif", "gif_frames", "point_path"]


def default_stride(T: int, frames: int = 100) -> int:
    """The stride that draws about ``frames`` frames of a T-step rollout."""
    return max(1, int(round(T / frames)))


def frame_steps(T: int, stride: int) -> list[int]:
    """Time steps 0, stride, 2 stride, ... below T, and T - 1 (the last state) once."""
    if stride < 1:
        raise ValueError(f"stride={stride} must be >= 1")
    steps = list(range(0, T, int(stride)))
    if steps[-1] != T - 1:
        steps.append(T - 1)
    return steps


def point_path(task, cond, X: np.ndarray) -> np.ndarray | None:
    """The path (T, 3) of the task's drawn point (its ``point`` site, e.g. the peg tip) along the
    rollout X (T, dX), or None for a task without one: what renders draw in red."""
    if not task.point_sites:
        return None
    return task.kinematics(np.asarray(X, dtype=np.float64)[None], cond, jacobian=False)["point"][0]


def rollout_gif(task, cond, X: np.ndarray, stride: int, width: int = 320) -> bytes | None:
    """GIF bytes of the rollout X (T, dX) under condition ``cond`` (module docstring)."""
    from PIL import Image

    X = np.asarray(X, dtype=np.float64)
    path = point_path(task, cond, X)
    frames = []
    for t in frame_steps(X.shape[0], stride):
        img = task.render(X[t], cond, None if path is None else path[: t + 1])
        if img is None:
            return None
        im = Image.fromarray(np.asarray(img, dtype=np.uint8))
        if im.width != width:
            im = im.resize((int(width), max(1, round(im.height * width / im.width))), Image.BILINEAR)
        frames.append(im.convert("P", palette=Image.ADAPTIVE, colors=128))
    buf = io.BytesIO()
    duration = max(20, int(round(1000 * float(task.dt) * stride)))  # ms per frame (GIF: 10 ms units)
    frames[0].save(buf, format="GIF", save_all=True, append_images=frames[1:], duration=duration, loop=0,
                   optimize=True)
    return buf.getvalue()


def gif_frames(data: bytes) -> list[np.ndarray]:
    """The frames of GIF bytes as RGB arrays (for checks)."""
    from PIL import Image, ImageSequence

    im = Image.open(io.BytesIO(data))
    return [np.asarray(f.convert("RGB")) for f in ImageSequence.Iterator(im)]
