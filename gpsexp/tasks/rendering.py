"""Headless OpenGL backends for MuJoCo's offscreen renderer, and camera projection.

MuJoCo picks its OpenGL backend from ``MUJOCO_GL`` once, when ``mujoco`` is first imported
(``egl``: EGL through Mesa or a GPU driver; ``osmesa``: Mesa's software rasterizer; ``glfw``
needs a display). Whether a backend works depends on the system libraries (Debian/Ubuntu:
``libegl1 libegl-mesa0 libgl1 libgl1-mesa-dri`` for EGL, ``libosmesa6`` for OSMesa), so it is
probed in a fresh interpreter: ``probe(backend)`` renders one tiny frame there.

``python -m gpsexp.tasks.rendering`` prints the first working backend of (egl, osmesa) and exits
with status 1 when none works (``.ci/run`` uses it to decide whether GL libraries are missing).

``project(model, data, camera, points, width, height)`` maps world points to pixel coordinates
of a fixed camera (the tests use it to check that a drawn path lies where it should).
"""
from __future__ import annotations

import os
import subprocess
import sys
from functools import lru_cache

import numpy as np

__all__ = ["BACKENDS", "probe", "first_working_backend", "current_backend", "project"]

BACKENDS = ("egl", "osmesa")

_PROBE = """
import mujoco
m = mujoco.MjModel.from_xml_string('<mujoco><worldbody><light pos="0 0 1"/>'
                                   '<geom type="sphere" size="0.1"/></worldbody></mujoco>')
d = mujoco.MjData(m)
mujoco.mj_forward(m, d)
r = mujoco.Renderer(m, 32, 32)
r.update_scene(d)
img = r.render()
r.close()
assert img.shape == (32, 32, 3) and img.std() > 0, "blank frame"
print("ok")
"""


@lru_cache(maxsize=None)
def probe(backend: str, timeout: float = 120.0) -> tuple[bool, str]:
    """(works, reason): render one 32x32 frame with MUJOCO_GL=backend in a fresh interpreter."""
    if backend not in BACKENDS + ("glfw",):
        raise ValueError(f"unknown MuJoCo GL backend {backend!r}; allowed: {', '.join(BACKENDS + ('glfw',))}")
    env = {**os.environ, "MUJOCO_GL": backend}
    env.pop("PYOPENGL_PLATFORM", None)
    try:
        p = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True,
                           timeout=timeout)
    except subprocess.TimeoutExpired:
        return False, f"{backend}: probe timed out after {timeout:.0f}s"
    if p.returncode == 0 and p.stdout.strip().endswith("ok"):
        return True, f"{backend}: works"
    last = (p.stderr.strip().splitlines() or ["no output"])[-1]
    return False, f"{backend}: {last}"


def first_working_backend(candidates=BACKENDS) -> tuple[str | None, list[str]]:
    """(the first backend of ``candidates`` that renders, or None; the probe reasons)."""
    reasons = []
    for b in candidates:
        ok, why = probe(b)
        reasons.append(why)
        if ok:
            return b, reasons
    return None, reasons


def current_backend() -> str:
    """The backend this process's MuJoCo uses (or will use): MUJOCO_GL as read at its import."""
    mod = sys.modules.get("mujoco.rendering.classic.gl_context")
    if mod is not None and hasattr(mod, "_MUJOCO_GL"):
        return mod._MUJOCO_GL
    return os.environ.get("MUJOCO_GL", "").lower().strip()


def project(model, data, camera: int, points: np.ndarray, width: int, height: int) -> np.ndarray:
    """Pixel coordinates (P, 2) as (column, row) of world points (P, 3) seen by fixed camera
    ``camera`` (an id) in an image of width x height; rows grow downwards.

    Pinhole model of MuJoCo's cameras: the camera looks along its -z axis, x to the right and y
    up, with vertical field of view ``cam_fovy`` (degrees); f = (height / 2) / tan(fovy / 2).
    Points behind the camera get NaN.
    """
    R = data.cam_xmat[camera].reshape(3, 3)  # columns: camera x, y, z axes in world frame
    c = (np.asarray(points, dtype=np.float64) - data.cam_xpos[camera]) @ R
    depth = -c[:, 2]
    f = 0.5 * height / np.tan(np.radians(model.cam_fovy[camera]) / 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        col = width / 2 + f * c[:, 0] / depth
        row = height / 2 - f * c[:, 1] / depth
    out = np.stack([col, row], axis=1)
    out[depth <= 0] = np.nan
    return out


if __name__ == "__main__":  # pragma: no cover - used by .ci/run
    backend, why = first_working_backend()
    print(backend if backend else "none: " + "; ".join(why))
    sys.exit(0 if backend else 1)
