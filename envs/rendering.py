"""Rendering: headless frames (``rgb_array``) and MuJoCo's interactive viewer (``human``).

``rgb_array`` uses the software OSMesa backend: ``envs/__init__`` picks ``MUJOCO_GL=osmesa`` when
no display and no backend is set, before MuJoCo is imported; ``scripts/install.sh`` installs
Debian's ``libosmesa6``. EGL works too where a GPU driver exists (set ``MUJOCO_GL=egl``).
``human`` is ``HumanViewer``, MuJoCo's passive viewer (GLFW, needs a display).
"""

from __future__ import annotations

import atexit
import threading
import time
import warnings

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


class HumanViewer:
    """MuJoCo's passive viewer on ``model`` / ``data``, whose ``close`` waits until it is gone.

    ``mujoco.viewer.launch_passive`` draws on a daemon thread of its own, and its handle's
    ``close`` only asks that thread to stop: ``is_running()`` is False at once, while the thread
    still tears down its window and GL context. If the interpreter exits then, the
    ``glfw.terminate`` that MuJoCo registers with ``atexit`` closes the X display and unloads the
    GL driver under that thread, which segfaults or hangs the exit (Mesa's llvmpipe and softpipe
    alike, in a plain MuJoCo script too). So ``close`` joins the thread, and it runs at exit for a
    viewer nobody closed (registered after MuJoCo's ``glfw.terminate``, so called before it).
    """

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, *, close_timeout: float = 5.0):
        import mujoco.viewer

        # launch_passive does not hand out its thread: the new daemon threads are MuJoCo's (the
        # UI thread, which joins its own helper), preferably those named after its entry point.
        before = set(threading.enumerate())
        self._handle = mujoco.viewer.launch_passive(model, data)
        new = [t for t in threading.enumerate() if t not in before and t.daemon]
        self._threads = [t for t in new if "_launch_internal" in t.name] or new
        self._close_timeout = close_timeout
        self.syncs = 0  # states handed to the viewer (sync calls)
        atexit.register(self.close)

    def lock(self):
        """The viewer's lock on ``data``: hold it while changing the state the viewer reads."""
        return self._handle.lock()

    def is_running(self) -> bool:
        """False once the window is closed (by ``close`` or by hand)."""
        return self._handle.is_running()

    def sync(self) -> None:
        """Show the current state (a no-op once the window is closed)."""
        self._handle.sync()
        self.syncs += 1

    def close(self) -> None:
        """Close the window and wait (``close_timeout`` at most) for the viewer's thread to end."""
        atexit.unregister(self.close)
        self._handle.close()
        deadline = time.monotonic() + self._close_timeout
        for t in self._threads:
            t.join(max(0.0, deadline - time.monotonic()))
        alive = [t.name for t in self._threads if t.is_alive()]
        if alive:
            warnings.warn(f"MuJoCo's viewer thread {alive} did not end within {self._close_timeout} s; "
                          "the interpreter may crash at exit", RuntimeWarning, stacklevel=2)
        self._threads = []
