"""Rendering shows the end-effector path where it is (peg2d, peg3d, octopus, swimmer).

The headless backend is chosen by probing in fresh interpreters (EGL first, then OSMesa;
``gpsexp.tasks.rendering``). When this process's backend (MUJOCO_GL as mujoco read it) works,
the checks run here; when only another one works, each test re-runs itself in a child pytest
with that backend; when none works, the tests skip with the reasons of the probes.

Truth: the red pixels that the path adds to the image (render with path minus render without)
lie on the pinhole projection of the path through the task camera, and cover it.
"""
from __future__ import annotations

import os
import subprocess
import sys
import warnings
from pathlib import Path

import mujoco
import numpy as np
import pytest
from omegaconf import OmegaConf

from gpsexp.tasks import make_task
from gpsexp.tasks import rendering

CONF = Path(__file__).resolve().parents[1] / "conf" / "task"
NAMES = ["peg2d", "peg3d", "octopus", "swimmer"]
_CHILD = "GPSEXP_RENDER_TEST_CHILD"


@pytest.fixture(scope="module")
def backend():
    """'here' to render in this process, or the name of the backend a child process must use."""
    here = rendering.current_backend()
    if here in rendering.BACKENDS + ("glfw",) and rendering.probe(here)[0]:
        return "here"
    if os.environ.get(_CHILD):
        pytest.fail(f"child test process: backend {here!r} does not render: {rendering.probe(here)[1]}")
    chosen, reasons = rendering.first_working_backend()
    if chosen is None:
        pytest.skip("no headless OpenGL backend renders on this machine (" + "; ".join(reasons)
                    + "); install libegl1 libegl-mesa0 libgl1-mesa-dri (EGL) or libosmesa6 (OSMesa): see .ci/run")
    return chosen


def _in_child(request, backend: str) -> bool:
    """Run this test in a child pytest with MUJOCO_GL=backend unless this process renders."""
    if backend == "here":
        return False
    env = {**os.environ, "MUJOCO_GL": backend, _CHILD: "1"}
    env.pop("PYOPENGL_PLATFORM", None)
    p = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", request.node.nodeid],
                       cwd=str(request.config.rootpath), env=env, capture_output=True, text=True)
    assert p.returncode == 0, f"MUJOCO_GL={backend}: child test failed:\n{p.stdout[-3000:]}\n{p.stderr[-2000:]}"
    return True


def _path_states(task, cond, n: int = 40) -> np.ndarray:
    """States (n, dX) from x0 with one joint turned (or slid) by up to 0.5: the joint that moves
    the end effector most, in the direction that raises it (the path stays above floors)."""
    s = np.linspace(0.0, 1.0, n)
    J = task.kinematics(cond.x0[None, None], cond)["point_jac"][0, 0]
    j = int(np.argmax(np.linalg.norm(J, axis=0)))
    if task.name == "swimmer":
        j = 1  # rooty: sideways (rootx would draw the path inside the body, along its axis)
    best = None
    for sign in (1.0, -1.0):
        X = np.repeat(cond.x0[None], n, axis=0)
        X[:, j] += sign * 0.5 * s
        z = task.kinematics(X[None], cond, jacobian=False)["point"][0, :, 2].min()
        if best is None or z > best[0]:
            best = (z, X)
    return best[1]


def _red(img: np.ndarray) -> np.ndarray:
    """Pixels of the path colour (RGB 1, 0.1, 0.1 under the scene's lights; e.g. (150, 30, 30)
    on the dark peg scenes, (247, 110, 85) on the brightly lit swimmer)."""
    img = img.astype(int)
    return (img[..., 0] > 120) & (img[..., 0] - np.maximum(img[..., 1], img[..., 2]) > 90)


def _dense(P: np.ndarray, k: int = 20) -> np.ndarray:
    """Points every 1/k of each path segment (P, 3) -> (k (P-1) + 1, 3)."""
    s = np.linspace(0, 1, k, endpoint=False)[:, None]
    seg = [a + s * (b - a) for a, b in zip(P[:-1], P[1:])]
    return np.concatenate(seg + [P[-1:]])


@pytest.mark.parametrize("name", NAMES)
def test_render_draws_the_end_effector_path_where_it_is(name, backend, request):
    if _in_child(request, backend):
        return
    task = make_task(OmegaConf.load(CONF / f"{name}.yaml"))
    try:
        cond = task.conditions[0]
        X = _path_states(task, cond)
        P = task.kinematics(X[None], cond, jacobian=False)["point"][0]
        with warnings.catch_warnings():
            warnings.simplefilter("error", RuntimeWarning)  # a working backend must not warn
            img = task.render(X[-1], cond, P)
            plain = task.render(X[-1], cond, None)
        H, W = task.render_cfg["height"], task.render_cfg["width"]
        assert img.shape == (H, W, 3) and img.dtype == np.uint8 and plain.std() > 5
        added = _red(img) & ~_red(plain)
        rows, cols = np.nonzero(added)
        phys = task.physics(cond)
        cam = mujoco.mj_name2id(phys.model, mujoco.mjtObj.mjOBJ_CAMERA, task.render_cfg["camera"])
        assert cam >= 0
        pix = rendering.project(phys.model, phys.scratch, cam, _dense(P), W, H)
        inside = (pix[:, 0] >= 0) & (pix[:, 0] < W) & (pix[:, 1] >= 0) & (pix[:, 1] < H)
        assert inside.mean() > 0.9, "the path should be in view"
        pix = pix[inside]
        length = np.linalg.norm(np.diff(pix, axis=0), axis=1).sum()
        assert length > 20, f"{name}: path only {length:.0f} px long"
        assert len(rows) > 0.5 * length, f"{name}: {len(rows)} red pixels for a {length:.0f} px path"
        # every added red pixel is on the projected path (within 3 px), ...
        d_pix = np.min(np.hypot(cols[:, None] - pix[None, :, 0], rows[:, None] - pix[None, :, 1]), axis=1)
        assert np.quantile(d_pix, 0.98) < 3.0, f"{name}: red pixels off the path"
        # ... and the path is drawn along (almost) all its length (parts may hide behind the body)
        d_path = np.min(np.hypot(pix[:, None, 0] - cols[None], pix[:, None, 1] - rows[None]), axis=1)
        assert np.mean(d_path < 3.0) > 0.8, f"{name}: path drawn over {np.mean(d_path < 3.0):.0%} of its length"
    finally:
        task.close()


def test_projection_of_the_camera_axis_is_the_image_centre():
    """project: a point straight ahead of a camera (along its -z) maps to the image centre,
    one to its right (+x) to the right half, one up (+y) to the upper half."""
    task = make_task(OmegaConf.load(CONF / "peg2d.yaml"))
    cond = task.conditions[0]
    phys = task.physics(cond)
    task.set_state(cond, cond.x0)
    m, d = phys.model, task.data
    cam = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, "side")
    R = d.cam_xmat[cam].reshape(3, 3)
    c = d.cam_xpos[cam]
    pts = np.stack([c - 2 * R[:, 2], c - 2 * R[:, 2] + 0.1 * R[:, 0], c - 2 * R[:, 2] + 0.1 * R[:, 1],
                    c + R[:, 2]])
    pix = rendering.project(m, d, cam, pts, 480, 360)
    np.testing.assert_allclose(pix[0], [240, 180])
    f = 180 / np.tan(np.radians(m.cam_fovy[cam]) / 2)
    np.testing.assert_allclose(pix[1], [240 + f * 0.05, 180])
    np.testing.assert_allclose(pix[2], [240, 180 - f * 0.05])
    assert np.all(np.isnan(pix[3]))  # behind the camera


def test_unknown_camera_warns_and_returns_none():
    cfg = OmegaConf.to_container(OmegaConf.load(CONF / "reach2d.yaml"))
    bad = make_task({**cfg, "render": {"camera": "no_such_camera"}})
    with pytest.warns(RuntimeWarning, match="rendering unavailable"):
        assert bad.render(bad.conditions[0].x0, bad.conditions[0]) is None


def test_probe_rejects_unknown_backends():
    with pytest.raises(ValueError, match="unknown MuJoCo GL backend"):
        rendering.probe("vulkan")
