"""AsvDocking-v0: dock R/V Gunnerus at a berth in Trondheim's inner harbour.

Environment assembly only: the physics lives in ``simulation`` (MuJoCo model,
hydrodynamics callback, sensors), the task in ``task`` (reward, outcomes).
"""

from __future__ import annotations

import os
import sys

import gymnasium as gym
import numpy as np

from . import task as task_lib
from .episodes import ACTION_NAMES, OBS_NAMES, DockingConfig, check_actions, parse_start

__all__ = ["AsvDockingEnv", "OBS_NAMES", "ACTION_NAMES"]

_REWARD_KEYS = tuple(f"reward_{k}" for k in task_lib.REWARD_TERMS)


def _has_display() -> bool:
    """Whether an interactive window can open (an X or Wayland display, or macOS)."""
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")) or sys.platform == "darwin"


class AsvDockingEnv(gym.Env):
    """Dock R/V Gunnerus (3-DOF MuJoCo hull, two azimuths aft, one bow tunnel) at a berth.

    **Action** (paper eq. 1), ``Box(-1, 1, (5,), float32)``; values outside [-1, 1] are
    clipped, non-finite values or a wrong shape raise ``ValueError``:

    ====  ==========================  ======================================
    idx   name                        physical range (0 ↦ 0, piecewise linear)
    ====  ==========================  ======================================
    0     f1: port azimuth thrust     [-70, 100] kN
    1     f2: starboard azimuth       [-70, 100] kN
    2     f3: bow tunnel thrust       [-50, 50] kN, + pushes the bow to port
    3     α1: port azimuth angle      [-90°, 90°], + turns thrust to port
    4     α2: starboard azimuth angle [-90°, 90°]
    ====  ==========================  ======================================

    Thrust follows the command with a first-order lag and the azimuth angle with a
    slew-rate limit (MJCF actuators, see ``models/xml/vessel.xml``).

    **Observation** (paper eq. 2), ``Box((9,), float32)``; body frame x forward, y to port:

    ====  =====  ==============================================  ====================
    idx   name   meaning                                         unit / bounds
    ====  =====  ==============================================  ====================
    0     x̃      berth point ahead of the CG                     m, ±max_berth_distance
    1     ỹ      berth point to port of the CG                   m, ±max_berth_distance
    2     ψ̃      berth heading minus heading, wrapped            rad, [-π, π]
    3     u      surge velocity                                  m/s, ±10
    4     v      sway velocity                                   m/s, ±10
    5     r      yaw rate                                        rad/s, ±2
    6     l      1 if the hull touches an obstacle (contacts)    {0, 1}
    7     d_o    hull → nearest obstacle (``mj_geomDistance``)   m, [-50, sensor_range]
    8     ψ̃_o    bearing of that point from the CG, rel. heading  rad, [-π, π]
    ====  =====  ==============================================  ====================

    **Keyword arguments**: every field of ``DockingConfig`` (``envs.episodes``: harbour and berth,
    episode length, starts, weather fixed or drawn per episode, gusts, sensor noise and delay,
    actuator faults, the task), refused with a ``ValueError`` naming the allowed values; and
    ``render_mode``, ``width``, ``height``, ``camera``, ``physics``. ``render_mode="rgb_array"``
    returns frames of ``camera`` (headless, OSMesa); ``"human"`` opens MuJoCo's interactive viewer
    (``mujoco.viewer.launch_passive``) and shows every reset and step, where a display exists.

    **Episode**: a control step is ``frame_skip`` physics steps (default 5 × 0.05 s =
    0.25 s, so 800 steps are 200 s: enough to dock from 400 m at a realistic 2 m/s
    average). Starts are drawn with ``self.np_random`` (area-uniform water
    ``min_start_distance``…``max_start_distance`` from the berth, clearance
    ``start_clearance`` from every obstacle, random heading and velocity), or given by
    ``reset(options={"start": [x, y, psi, u, v, r]})`` (or a dict with those keys). A given
    start is checked before anything moves (``HarbourSimulation.start_problem``; random
    starts pass the same test) and refused with a ``ValueError`` naming the problem and the
    allowed range unless it is finite, (x, y) lies in the harbour's water (inside its bounds
    and water outline, on no obstacle), the hull overlaps no obstacle (MuJoCo distance > 0),
    the speed |(u, v)| ≤ 10 m/s and |r| ≤ 1 rad/s (what the contact checks are built for,
    about 1.5 × Gunnerus' top speed; also the observation bound of u, v); ψ may be any finite angle.
    Per-episode weather, sensor noise and faults are drawn from ``self.np_random`` after the start
    (``envs.weather``, ``envs.sensors``, ``envs.faults``); with a sensor model the observation is the
    navigation system's (noisy, possibly delayed), while the reward, the outcome and ``info`` use the
    true state.
    Outcomes and the reward are documented in ``envs.task``; ``info`` carries
    ``outcome``, each reward term as ``reward_<term>``, ``command`` (the physical
    command [N, N, N, rad, rad]) and ``thrusters`` (the actual thruster state).
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 4}

    def __init__(self, *, render_mode: str | None = None, width: int = 480, height: int = 480,
                 camera: str = "map", physics: str = "auto", **config):
        super().__init__()
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        if render_mode == "human" and not _has_display():
            raise ValueError("render_mode='human' opens MuJoCo's interactive viewer and needs a display "
                             "(neither DISPLAY nor WAYLAND_DISPLAY is set); use render_mode='rgb_array' for frames")
        if config.get("task", ...) is None:  # task=None: the default task
            del config["task"]
        self.config = DockingConfig.from_kwargs(**config)
        self.task = self.config.task
        self.max_episode_steps = self.config.max_episode_steps
        self.episodes = self.config.build(1, physics)
        self.sim = self.episodes.sim
        self.observation_space, self.action_space = self.config.spaces()
        self.render_mode = render_mode
        self._render_size = (int(height), int(width))
        self._camera = camera
        self._renderer = None
        self._viewer = None

    @property
    def dt(self) -> float:
        """Control step (s)."""
        return self.sim.control_dt

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = {} if options is None else dict(options)
        unknown = sorted(set(options) - {"start"})
        if unknown:
            raise ValueError(f"unknown reset options {unknown}; allowed: ['start']")
        starts = [parse_start(options["start"])] if "start" in options else None
        if self._viewer is not None:
            with self._viewer.lock():
                sensed = self.episodes.reset(np.array([0]), [self.np_random], starts)
        else:
            sensed = self.episodes.reset(np.array([0]), [self.np_random], starts)
        info = {"outcome": "running", "start": self.episodes.starts[0].copy(),
                "berth_distance": float(sensed["berth_distance"][0])}
        if self.render_mode == "human":
            self.render()
        return sensed["obs"][0].astype(np.float32), info

    def step(self, action):
        if self.episodes.done[0]:
            raise RuntimeError("step() called after the episode ended; call reset()")
        a = check_actions(action, (5,))
        if self._viewer is not None:  # the viewer's thread reads MjData: step under its lock
            with self._viewer.lock():
                res = self.episodes.step_views(a[None])
        else:
            res = self.episodes.step_views(a[None])  # reused arrays: copy what leaves (astype, .copy(), floats)
        info = dict(zip(_REWARD_KEYS, res.terms[0].tolist()))
        info.update(outcome=task_lib.OUTCOME_NAMES[res.outcome[0]], left_area=bool(res.left_area[0]),
                    berth_distance=float(res.berth_distance[0]), command=res.command[0].copy(),
                    thrusters=res.thrusters[0].copy(), pose=res.pose[0].copy(), steps=int(res.steps[0]))
        out = (res.obs[0].astype(np.float32), float(res.reward[0]), bool(res.terminated[0]),
               bool(res.truncated[0]), info)
        if self.render_mode == "human":  # gymnasium: human mode renders itself at every step
            self.render()
        return out

    def render(self):
        if self.render_mode == "human":
            if self._viewer is None:
                from .rendering import HumanViewer
                self._viewer = HumanViewer(self.sim.model, self.sim.data)
            self._viewer.sync()  # MuJoCo's viewer shows the state as it is: the env keeps stepping
            return None
        if self.render_mode != "rgb_array":
            return None
        if self._renderer is None:
            from .rendering import make_renderer
            self._renderer = make_renderer(self.sim.model, *self._render_size)
        from .rendering import update_scene
        update_scene(self._renderer, self.sim.model, self.sim.data, self._camera)
        return self._renderer.render()

    def close(self):
        if getattr(self, "_viewer", None) is not None:
            self._viewer.close()  # waits for the viewer's thread: it reads the model and data freed below
            self._viewer = None
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        if getattr(self, "sim", None) is not None:
            self.sim.close()
