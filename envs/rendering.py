"""Headless MuJoCo rendering (``rgb_array``) with the software OSMesa backend.

``envs/__init__`` picks ``MUJOCO_GL=osmesa`` when no display and no backend is
set, before MuJoCo is imported; ``scripts/install.sh`` installs Debian's
``libosmesa6``. EGL works too where a GPU driver exists (set ``MUJOCO_GL=egl``).
"""

from __future__ import annotations

import mujoco


def make_renderer(model: mujoco.MjModel, height: int, width: int) -> mujoco.Renderer:
    """A ``mujoco.Renderer`` whose offscreen buffer fits ``height`` × ``width``."""
    if height < 1 or width < 1:
        raise ValueError(f"render size must be positive, got {height}x{width}")
    vis = model.vis.global_
    if vis.offheight < height or vis.offwidth < width:
        vis.offheight, vis.offwidth = max(vis.offheight, height), max(vis.offwidth, width)
    return mujoco.Renderer(model, height=height, width=width)


def update_scene(renderer: mujoco.Renderer, model: mujoco.MjModel, data: mujoco.MjData, camera) -> None:
    """Camera and light poses for the current state, then the scene.

    The envs refresh only kinematics and contacts after a step (never
    ``mj_forward``), which leaves cameras and lights where the last
    ``mj_step`` put them; ``mj_comPos`` + ``mj_camlight`` (positions only, no
    dynamics) bring the tracking camera and the lights to the current state.
    """
    mujoco.mj_comPos(model, data)
    mujoco.mj_camlight(model, data)
    renderer.update_scene(data, camera=camera)
