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
