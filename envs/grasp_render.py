"""Headless pictures of one grasp attempt: placed, closed, lifted (thesis Fig. 6.11).

The attempt is stepped in plain MuJoCo with the controls of ``envs/grasp_model.py`` (the
same attempt as the rollouts) and drawn with MuJoCo's OpenGL renderer into an offscreen
buffer.  The GL context is created explicitly, so rendering works on a machine without a
display whatever ``MUJOCO_GL`` was when ``mujoco`` was first imported: the backend is
``MUJOCO_GL`` when it names a headless one ("egl" or "osmesa"), else EGL (Mesa's EGL renders
on the CPU through llvmpipe where there is no GPU; Debian: ``libegl1 libegl-mesa0``; for
OSMesa ``apt-get install -y libosmesa6`` and ``MUJOCO_GL=osmesa``).
"""

from __future__ import annotations

import os

import mujoco
import numpy as np

from envs import grasp_geometry as gg
from envs import grasp_model as gm

__all__ = ["render_attempt", "attempt_frames", "render_state"]

_HEADLESS = ("egl", "osmesa")


def _gl_context_class(backend: str | None):
    backend = (backend or os.environ.get("MUJOCO_GL", "")).lower().strip()
    if backend not in _HEADLESS:
        backend = "egl"
    if backend == "egl":
        from mujoco.egl import GLContext
    else:
        from mujoco.osmesa import GLContext
    return GLContext


class _Offscreen:
    """A minimal offscreen renderer (MjrContext on an explicit headless GL context)."""

    def __init__(self, model: mujoco.MjModel, width: int, height: int, backend: str | None):
        if width > model.vis.global_.offwidth or height > model.vis.global_.offheight:
            raise ValueError(f"image {width}x{height} exceeds the model's offscreen buffer "
                             f"{model.vis.global_.offwidth}x{model.vis.global_.offheight}")
        self.model, self.width, self.height = model, width, height
        self.ctx = _gl_context_class(backend)(width, height)
        self.ctx.make_current()
        self.con = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self.con)
        self.scene = mujoco.MjvScene(model, maxgeom=500)
        self.opt = mujoco.MjvOption()
        self.opt.geomgroup[:] = 0
        self.opt.geomgroup[1] = 1  # visual geoms only (colliders are group 3)
        self.cam = mujoco.MjvCamera()

    def render(self, data: mujoco.MjData, camera: str) -> np.ndarray:
        self.ctx.make_current()
        self.cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self.cam.fixedcamid = self.model.camera(camera).id
        mujoco.mjv_updateScene(self.model, data, self.opt, None, self.cam,
                               mujoco.mjtCatBit.mjCAT_ALL, self.scene)
        rect = mujoco.MjrRect(0, 0, self.width, self.height)
        mujoco.mjr_render(rect, self.scene, self.con)
        rgb = np.empty((self.height, self.width, 3), np.uint8)
        mujoco.mjr_readPixels(rgb, None, rect, self.con)
        return np.flipud(rgb).copy()

    def close(self):
        self.con.free()
        self.ctx.free()


def attempt_frames(x7, config: gm.GraspConfig = gm.GraspConfig(), brick_pose=None):
    """The states (qpos (3, 15)) of one attempt: placed, closed (at close_time), lifted (end).

    ``brick_pose`` (x, y, yaw) puts the brick there (``grasp_model.brick_start_qpos``, as the
    pose targets' rollouts do; x7 is then in the world frame); default: its settled pose.
    A pose that starts in penetration is not simulated: all three frames show it placed.
    Returns (qpos (3, 15), start_penetration bool).
    """
    models = gm.build_models(config)
    m = models.sim
    brick = models.brick_qpos
    if brick_pose is not None:
        c = np.asarray(brick_pose, np.float64).reshape(1, 3)
        brick = gm.brick_start_qpos(c, models.brick_qpos, dtype=np.float64)[0]
    x = np.asarray(x7, np.float32).astype(np.float64).reshape(1, 7)
    x, _ = gm.sanitize_actions(x, gm.GRASP7_LOW.astype(np.float64),
                               gm.GRASP7_HIGH.astype(np.float64))
    pose, gap = gm.mount_pose(x)
    qpos0 = gm.start_qpos(pose, brick)
    pen = bool(np.any(gg.check_distances(qpos0, gg.scene_geometry(m)) < -config.penetration_tol))
    if pen:
        return np.repeat(qpos0, 3, axis=0), True
    ctrl = gm.control_schedule(pose, gap, config, models.kp, models.kv, models.mount_mass)[0]
    data = mujoco.MjData(m)
    data.qpos[:] = qpos0[0]
    closed_step = int(round(config.close_time / config.timestep))
    frames = [data.qpos.copy()]
    for k in range(config.num_steps):
        data.ctrl[:] = ctrl[k]
        mujoco.mj_step(m, data)
        if k + 1 == closed_step:
            frames.append(data.qpos.copy())
    frames.append(data.qpos.copy())
    return np.stack(frames), False


def render_state(qpos_frames, config: gm.GraspConfig = gm.GraspConfig(), camera: str = "side",
                 width: int = 320, height: int = 240, backend: str | None = None):
    """RGB images (K, height, width, 3) uint8 of the configurations qpos_frames (K, 15)."""
    m = gm.build_models(config).sim
    data = mujoco.MjData(m)
    renderer = _Offscreen(m, width, height, backend)
    try:
        images = []
        for qpos in np.asarray(qpos_frames):
            data.qpos[:] = qpos
            mujoco.mj_forward(m, data)
            images.append(renderer.render(data, camera))
    finally:
        renderer.close()
    return np.stack(images)


def render_attempt(x7, config: gm.GraspConfig = gm.GraspConfig(), path_prefix: str = "grasp",
                   camera: str = "side", width: int = 320, height: int = 240,
                   backend: str | None = None, brick_pose=None) -> list:
    """Render one attempt x7 (7,) to ``{path_prefix}_placed.png``, ``_closed.png``, ``_lifted.png``
    (with the brick at ``brick_pose`` (x, y, yaw) when given: ``attempt_frames``).

    Returns the three paths (placed, closed, lifted).
    """
    from matplotlib import image as mpl_image

    qpos, _ = attempt_frames(x7, config, brick_pose)
    images = render_state(qpos, config, camera, width, height, backend)
    directory = os.path.dirname(os.path.abspath(path_prefix))
    os.makedirs(directory, exist_ok=True)
    paths = []
    for name, img in zip(("placed", "closed", "lifted"), images):
        path = f"{path_prefix}_{name}.png"
        mpl_image.imsave(path, img)
        paths.append(path)
    return paths
