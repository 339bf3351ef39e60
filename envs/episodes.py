"""Episode bookkeeping for n hulls: starts, steps, rewards, outcomes.

Shared by the single env (n = 1) and the batched env (n = N), so that both
produce the same trajectory from the same start and actions.
"""

from __future__ import annotations

import dataclasses
import math
import os
from typing import Any, NamedTuple

import mujoco
import numba

import numpy as np

from . import _kernels, faults, sensors, weather
from . import harbour as harbour_lib
from . import task as task_lib
from .simulation import HarbourSimulation

OBS_NAMES = ("x_tilde", "y_tilde", "psi_tilde", "u", "v", "r", "l", "d_o", "psi_tilde_o")
ACTION_NAMES = ("f1", "f2", "f3", "alpha1", "alpha2")
START_KEYS = ("x", "y", "psi", "u", "v", "r")


def observation_bounds(max_berth_distance: float, sensor_range: float) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of the 9 observations; velocities are physical limits of the vessel, with margin."""
    low = np.array([-max_berth_distance, -max_berth_distance, -math.pi, -10.0, -10.0, -2.0,
                    0.0, -50.0, -math.pi], dtype=np.float32)
    high = np.array([max_berth_distance, max_berth_distance, math.pi, 10.0, 10.0, 2.0,
                     1.0, sensor_range, math.pi], dtype=np.float32)
    return low, high


def parse_start(start: Any, where: str = "options['start']") -> np.ndarray:
    """A start as [x, y, psi, u, v, r] (m, m, rad, m/s, m/s, rad/s) from a sequence or dict."""
    if isinstance(start, dict):
        missing = [k for k in ("x", "y", "psi") if k not in start]
        unknown = sorted(set(start) - set(START_KEYS))
        if missing or unknown:
            raise ValueError(f"{where} needs keys x, y, psi and optional u, v, r; "
                             f"missing {missing}, unknown {unknown}")
        start = [start["x"], start["y"], start["psi"], start.get("u", 0.0),
                 start.get("v", 0.0), start.get("r", 0.0)]
    arr = np.asarray(start, dtype=np.float64)
    if arr.shape != (6,):
        raise ValueError(f"{where} must be [x, y, psi, u, v, r] (shape (6,)), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{where} must be finite, got {arr.tolist()}")
    return arr


@numba.njit(cache=True, nogil=True)
def _clip_finite(a, out) -> bool:
    """out = clip(a, -1, 1); False if any entry is not finite."""
    flat_in, flat_out = a.ravel(), out.ravel()
    for i in range(flat_in.shape[0]):
        x = flat_in[i]
        if not math.isfinite(x):
            return False
        flat_out[i] = min(max(x, -1.0), 1.0)
    return True


def check_actions(actions: Any, shape: tuple[int, ...]) -> np.ndarray:
    """Validate normalised actions of ``shape`` and clip them to [-1, 1] (documented clipping)."""
    a = np.ascontiguousarray(actions, dtype=np.float64)
    if a.shape != shape:
        raise ValueError(f"action must have shape {shape} ([f1, f2, f3, alpha1, alpha2] in [-1, 1]), "
                         f"got shape {a.shape}")
    out = np.empty(shape)
    if not _clip_finite(a, out):
        bad = np.argwhere(~np.isfinite(a)).tolist()
        raise ValueError(f"action must be finite (allowed range [-1, 1]); non-finite entries at {bad}")
    return out


class StepResult(NamedTuple):
    """One control step of n hulls (arrays of length n; rows for 2-D ones)."""

    obs: np.ndarray  # (n, 9), float64
    reward: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    terms: np.ndarray  # (n, 7) in task.REWARD_TERMS order
    outcome: np.ndarray  # task outcome codes
    left_area: np.ndarray
    berth_distance: np.ndarray
    command: np.ndarray  # (n, 5) physical command [N, N, N, rad, rad]
    thrusters: np.ndarray  # (n, 5) actual thruster state after lag and slew
    pose: np.ndarray  # (n, 3) world [x, y, psi]
    steps: np.ndarray


@dataclasses.dataclass(frozen=True)
class DockingConfig:
    """Everything that defines an AsvDocking variant (the env kwargs, less rendering)."""

    harbour: str = "trondheim"
    frame_skip: int = 5  # physics steps per control step (5 x 0.05 s = 0.25 s)
    max_episode_steps: int = 1500  # control steps (375 s)
    max_start_distance: float = 400.0  # m from the berth
    min_start_distance: float = 30.0  # m
    start_clearance: float = 15.0  # m, hull to nearest obstacle at the start
    max_start_surge: float = 2.0  # m/s, u ~ U[0, max]
    max_start_sway: float = 0.3  # m/s, v ~ U[-max, max]
    max_start_yaw_rate: float = 0.01  # rad/s, r ~ U[-max, max]
    current_speed: float = 0.0  # m/s
    current_direction: float = 0.0  # rad, direction the current sets towards (world, ccw from east)
    wind_speed: float = 0.0  # m/s
    wind_direction: float = 0.0  # rad, direction the wind blows towards (world, ccw from east)
    sensor_range: float = 1000.0  # m, d_o saturates here
    berth: str | None = None  # a berth of the harbour (envs.harbour, by name); None: the harbour's own
    # Weather drawn per episode from the episode's generator (envs.weather): U[low, high] each;
    # a speed range needs its direction range and replaces the fixed speed and direction above.
    current_speed_range: tuple[float, float] | None = None  # m/s
    current_direction_range: tuple[float, float] | None = None  # rad, direction the current sets towards
    wind_speed_range: tuple[float, float] | None = None  # m/s, one-hour mean at 10 m
    wind_direction_range: tuple[float, float] | None = None  # rad, direction the wind blows towards
    wind_gusts: bool = False  # NORSOK gusts on the (fixed or drawn) mean wind
    # The navigation system (envs.sensors): noise standard deviations, per-episode heading bias
    # bound, delay. Only the observation sees them; the task uses the true state.
    position_noise: float = 0.0  # m, each axis
    heading_noise: float = 0.0  # rad
    heading_bias: float = 0.0  # rad, bias ~ U[-heading_bias, heading_bias] per episode
    velocity_noise: float = 0.0  # m/s, each of u, v
    yaw_rate_noise: float = 0.0  # rad/s
    observation_delay: int = 0  # control steps
    actuator_fault: str = "none"  # envs.faults.FAULTS
    fault_azimuth: str = "random"  # envs.faults.AZIMUTHS: which azimuth fails
    task: task_lib.DockingTask = dataclasses.field(default_factory=task_lib.DockingTask)

    def __post_init__(self) -> None:
        if int(self.max_episode_steps) != self.max_episode_steps or self.max_episode_steps < 1:
            raise ValueError(f"max_episode_steps must be an integer >= 1, got {self.max_episode_steps!r}")
        if not 0 <= self.min_start_distance < self.max_start_distance:
            raise ValueError(f"need 0 <= min_start_distance < max_start_distance, got "
                             f"{self.min_start_distance!r}, {self.max_start_distance!r}")
        for name in ("start_clearance", "max_start_surge", "max_start_sway", "max_start_yaw_rate",
                     "current_speed", "wind_speed"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
        # Random starts must pass the test given starts pass (HarbourSimulation.start_problem).
        if math.hypot(self.max_start_surge, self.max_start_sway) > HarbourSimulation.START_SPEED_LIMIT:
            raise ValueError(f"max_start_surge and max_start_sway ({self.max_start_surge}, {self.max_start_sway} m/s) "
                             f"allow start speeds above {HarbourSimulation.START_SPEED_LIMIT} m/s")
        if self.max_start_yaw_rate > HarbourSimulation.START_YAW_RATE_LIMIT:
            raise ValueError(f"max_start_yaw_rate must be <= {HarbourSimulation.START_YAW_RATE_LIMIT} rad/s, "
                             f"got {self.max_start_yaw_rate!r}")
        for name in ("current_direction", "wind_direction"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name} must be finite (rad), got {getattr(self, name)!r}")
        for name, limit in (("current_speed", weather.CURRENT_SPEED_LIMIT), ("wind_speed", weather.WIND_SPEED_LIMIT)):
            if getattr(self, name) > limit:
                raise ValueError(f"{name} must be <= {limit:g} m/s (the suite's weather envelope, envs.weather), "
                                 f"got {getattr(self, name)!r}")
        self._check_weather()
        self._check_sensors()
        if self.actuator_fault not in faults.FAULTS:
            raise ValueError(f"actuator_fault must be one of {list(faults.FAULTS)}, got {self.actuator_fault!r}")
        if self.fault_azimuth not in faults.AZIMUTHS:
            raise ValueError(f"fault_azimuth must be one of {list(faults.AZIMUTHS)}, got {self.fault_azimuth!r}")
        if self.berth is not None:
            h = harbour_lib.get_harbour(self.harbour)
            names = [b.name for b in h.berths]
            if self.berth not in names:
                raise ValueError(f"berth must be None (the harbour's own) or one of {names} (harbour "
                                 f"{h.name!r}), got {self.berth!r}")
        if not isinstance(self.task, task_lib.DockingTask):
            raise ValueError(f"task must be a DockingTask, got {type(self.task).__name__}")
        if self.max_start_distance >= self.task.max_berth_distance:
            raise ValueError(f"max_start_distance ({self.max_start_distance}) must be below the task's "
                             f"max_berth_distance ({self.task.max_berth_distance})")

    def _check_weather(self) -> None:
        two_pi = 2.0 * math.pi
        for kind, limit in (("current", weather.CURRENT_SPEED_LIMIT), ("wind", weather.WIND_SPEED_LIMIT)):
            speed = weather.check_range(f"{kind}_speed_range", getattr(self, f"{kind}_speed_range"), 0.0, limit, "m/s")
            direction = weather.check_range(f"{kind}_direction_range", getattr(self, f"{kind}_direction_range"),
                                            -two_pi, two_pi, "rad")
            if (speed is None) != (direction is None):
                raise ValueError(f"{kind}_speed_range and {kind}_direction_range go together (both None, or both "
                                 f"(low, high)); got {getattr(self, f'{kind}_speed_range')!r} and "
                                 f"{getattr(self, f'{kind}_direction_range')!r}")
            if direction is not None and direction[1] - direction[0] > two_pi:
                raise ValueError(f"{kind}_direction_range spans at most 2 pi rad (every direction), got {direction!r}")
            if speed is not None and (getattr(self, f"{kind}_speed") != 0.0 or getattr(self, f"{kind}_direction") != 0.0):
                raise ValueError(f"give {kind}_speed/{kind}_direction (fixed) or {kind}_speed_range/"
                                 f"{kind}_direction_range (drawn per episode), not both")
            # frozen: store the validated tuples (JSON gives lists back)
            object.__setattr__(self, f"{kind}_speed_range", speed)
            object.__setattr__(self, f"{kind}_direction_range", direction)
        if not isinstance(self.wind_gusts, (bool, np.bool_)):
            raise ValueError(f"wind_gusts must be True or False, got {self.wind_gusts!r}")
        object.__setattr__(self, "wind_gusts", bool(self.wind_gusts))

    def _check_sensors(self) -> None:
        for name, (limit, unit) in sensors.NOISE_LIMITS.items():
            value = getattr(self, name)
            if not (isinstance(value, (int, float, np.floating)) and not isinstance(value, bool)
                    and math.isfinite(value) and 0 <= value <= limit):
                raise ValueError(f"{name} must be a number in [0, {limit:g}] {unit}, got {value!r}")
        d = self.observation_delay
        if not (isinstance(d, (int, np.integer)) and not isinstance(d, bool) and 0 <= d <= sensors.MAX_DELAY):
            raise ValueError(f"observation_delay must be an integer in [0, {sensors.MAX_DELAY}] control steps, "
                             f"got {d!r}")

    def per_episode_features(self) -> list[str]:
        """Names of the fields set away from their defaults that make episodes differ beyond the start
        (berth, drawn weather, gusts, sensors, faults): what only ``DockingEpisodes`` implements."""
        names = ["berth", "current_speed_range", "current_direction_range", "wind_speed_range",
                 "wind_direction_range", "wind_gusts", *sensors.NOISE_LIMITS, "observation_delay", "actuator_fault"]
        defaults = {f.name: f.default for f in dataclasses.fields(self)}
        return [k for k in names if getattr(self, k) != defaults[k]]

    @classmethod
    def from_kwargs(cls, **kwargs) -> "DockingConfig":
        """Like the constructor, but an unknown keyword is a ValueError naming the allowed ones."""
        allowed = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(kwargs) - set(allowed))
        if unknown:
            raise ValueError(f"unknown AsvDocking kwargs {unknown}; allowed: {allowed}")
        return cls(**kwargs)

    def build(self, n_hulls: int, physics: str = "auto") -> "DockingEpisodes":
        """Episodes of ``n_hulls`` in one model; ``physics``: how the water forces are applied
        (``HarbourSimulation``: "auto", "plugin", "kernel" or "batch"; the same trajectories)."""
        sim = HarbourSimulation(n_hulls, harbour=self.harbour_data(), frame_skip=self.frame_skip,
                                current_speed=self.current_speed, current_direction=self.current_direction,
                                wind_speed=self.wind_speed, wind_direction=self.wind_direction,
                                sensor_range=self.sensor_range, physics=physics)
        start_kwargs = dict(max_distance=float(self.max_start_distance),
                            min_distance=float(self.min_start_distance),
                            clearance=float(self.start_clearance), max_surge=float(self.max_start_surge),
                            max_sway=float(self.max_start_sway), max_yaw_rate=float(self.max_start_yaw_rate))
        current = None if self.current_speed_range is None else (self.current_speed_range,
                                                                 self.current_direction_range)
        wind = None if self.wind_speed_range is None else (self.wind_speed_range, self.wind_direction_range)
        episode_weather = None
        if current is not None or wind is not None or self.wind_gusts:
            episode_weather = weather.EpisodeWeather(sim, self.max_episode_steps, current=current, wind=wind,
                                                     gusts=self.wind_gusts,
                                                     base_wind=(self.wind_speed, self.wind_direction))
        noise = {k: float(getattr(self, k)) for k in sensors.NOISE_LIMITS}
        observation = None
        if any(noise.values()) or self.observation_delay:
            observation = sensors.ObservationModel(sim, **noise, delay=self.observation_delay)
        fault = None if self.actuator_fault == "none" else faults.ActuatorFaults(sim, self.actuator_fault,
                                                                                  self.fault_azimuth)
        return DockingEpisodes(sim, self.task, self.max_episode_steps, start_kwargs, weather=episode_weather,
                               sensors=observation, faults=fault)

    def harbour_data(self) -> harbour_lib.Harbour:
        """The harbour with this config's berth active."""
        h = harbour_lib.get_harbour(self.harbour)
        return h if self.berth is None else h.with_berth([b.name for b in h.berths].index(self.berth))

    def spaces(self):
        """(observation_space, action_space) of one vessel."""
        import gymnasium as gym

        low, high = observation_bounds(self.task.max_berth_distance, self.sensor_range)
        return (gym.spaces.Box(low, high, dtype=np.float32),
                gym.spaces.Box(-1.0, 1.0, shape=(5,), dtype=np.float32))


class DockingEpisodes:
    """Episodes of n hulls in one ``HarbourSimulation``."""

    def __init__(self, sim: HarbourSimulation, task: task_lib.DockingTask, max_episode_steps: int,
                 start_kwargs: dict, *, weather: "weather.EpisodeWeather | None" = None,
                 sensors: "sensors.ObservationModel | None" = None, faults: "faults.ActuatorFaults | None" = None):
        self.sim, self.task = sim, task
        # Per-episode draws (each from the episode's generator, after its start, in this order);
        # None where the variant has none, so the plain variants step exactly as before.
        self.weather, self.sensors, self.faults = weather, sensors, faults
        self.max_episode_steps = int(max_episode_steps)
        self.start_kwargs = start_kwargs
        self.bounds = np.array(sim.harbour.bounds, dtype=np.float64)  # (x_min, y_min, x_max, y_max) m
        n = sim.n
        self.steps = np.zeros(n, dtype=np.int64)
        self.prev_distance = np.zeros(n)
        self.done = np.ones(n, dtype=bool)
        self.starts = np.zeros((n, 6))
        # The compiled step's outputs, copied into each StepResult (the kernel holds their addresses).
        self._out = dict(commands=np.zeros((n, 5)), terms=np.zeros((n, len(task_lib.REWARD_TERMS))),
                         outcome=np.zeros(n, dtype=np.int8), left_area=np.zeros(n, dtype=bool),
                         terminated=np.zeros(n, dtype=bool), truncated=np.zeros(n, dtype=bool), reward=np.zeros(n))
        #: (refs, dims, scalars) of ``_kernels.control_step`` for this model; None without the kernels
        self.control = None
        if _kernels.STEP_AVAILABLE:
            # The variant's gusts, faults and sensor model run inside the compiled step too: no
            # Python around the kernel but the noise pools' refills (one step in 64).
            # The kernel holds them by address: kept alive here (the parts' own arrays live in the parts).
            self._hooks, dims, scalars = _kernels.hook_arrays(n, sim._sensed["obs"], weather, faults, sensors)
            self.control = _kernels.control_refs(
                dict(sim.control_arrays, task_params=task.params, bounds=self.bounds, steps=self.steps,
                     prev_distance=self.prev_distance, done=self.done, **self._out, **self._hooks),
                dict(sim.control_dims, max_steps=self.max_episode_steps, nparam=len(task.params), **dims),
                dict(sim.control_scalars, **scalars))

    def reset(self, hulls: np.ndarray, rngs: list[np.random.Generator], starts=None, *,
              checked: bool = False) -> dict:
        """Start episodes of ``hulls``: at ``starts[k]`` where given, else drawn from ``rngs[k]``.

        Given starts are all checked first (``check_starts``; ``checked=True``: the caller has
        just done so): if one is refused, nothing has changed. Drawn starts pass the same check
        by construction.
        """
        if starts is not None and not checked:
            self.check_starts([(int(h), s) for h, s in zip(hulls, starts) if s is not None])
        for k, h in enumerate(hulls):
            start = None if starts is None else starts[k]
            if start is None:
                start = self.sim.sample_start(rngs[k], int(h), **self.start_kwargs)
            self.starts[h] = start
            for part in (self.weather, self.faults, self.sensors):
                if part is not None:
                    part.draw(int(h), rngs[k])
        self.sim.set_state(hulls, self.starts[hulls])
        if self.faults is not None:
            self.faults.place(hulls)
        self.sim.refresh()
        sensed = self.sim.observe()
        self.steps[hulls] = 0
        self.done[hulls] = False
        self.prev_distance[hulls] = sensed["berth_distance"][hulls]
        if self.sensors is not None:
            return {**sensed, "obs": self.sensors.reset(hulls, sensed)}
        return sensed

    def observation(self) -> np.ndarray:
        """(n, 9) what the agent sees now: the last reset's or step's observation of every hull (the
        true one, sensed afresh, where the variant has no sensor model)."""
        if self.sensors is None:
            return self.sim.observe()["obs"]
        return self.sensors.obs

    def check_starts(self, given: list[tuple[int, np.ndarray]]) -> None:
        """ValueError naming the first of ``given`` (hull, start) pairs that cannot begin an episode.

        The test is ``HarbourSimulation.start_problem``: position in the harbour's water
        and bounds, hull clear of every obstacle (MuJoCo's distance > 0), speed and yaw
        rate within the simulation's limits. It places hulls to ask MuJoCo, so the state
        is always put back: a check changes nothing, and after a refusal the other hulls'
        episodes (and this one's) go on as before, also when the caller checks several
        models before resetting any.
        """
        if not given:
            return
        sim, d = self.sim, self.sim.data
        state = (d.qpos, d.qvel, d.qacc, d.qacc_warmstart, d.act, d.ctrl, sim.contact)
        saved = [a.copy() for a in state]
        try:
            for h, start in given:
                problem = sim.start_problem(h, start)
                if problem is not None:
                    raise ValueError(f"start {np.round(np.asarray(start, dtype=float), 3).tolist()} {problem}")
        finally:
            for dst, src in zip(state, saved):
                dst[:] = src
            mujoco.mj_kinematics(sim.model, d)  # geom poses of the restored state

    def step(self, actions: np.ndarray) -> StepResult:
        """Advance all hulls one control step with clipped normalised ``actions`` (n, 5).

        Hulls whose episode has ended are held at rest in place (zero command)
        until they are reset; their results must be ignored by the caller.
        One compiled call where available (``_kernels.control_step``), else ``step_python``:
        the same operations in the same order, the same results to the bit (tests/envs/test_kernels.py).
        """
        return StepResult(*(a.copy() for a in self.step_views(actions)))

    def step_views(self, actions: np.ndarray) -> StepResult:
        """``step`` without the copies: the result's arrays are reused, valid until the next step."""
        if not _kernels.STEP_AVAILABLE:
            return self.step_python(actions)
        _kernels.control_step(*self.control, np.ascontiguousarray(actions, dtype=np.float64))
        self.after_control()
        sensed, out = self.sim._sensed, self._out
        return StepResult(self.observation_now, out["reward"], out["terminated"], out["truncated"], out["terms"],
                          out["outcome"], out["left_area"], sensed["berth_distance"], out["commands"],
                          sensed["thrusters"], sensed["pose"], self.steps)

    @property
    def observation_now(self) -> np.ndarray:
        """(n, 9) the array that holds what the agent sees after a step: the sensor model's
        reading, or the sensed state where the variant has none (``agent_obs`` of ``control``)."""
        return self.sim._sensed["obs"] if self.sensors is None else self.sensors.obs

    def after_control(self) -> None:
        """Python's share of a step of ``_kernels.control_step`` (of ``control``), right after it:
        fresh noise for the hulls whose pool the step used up."""
        if self.sensors is not None and self.sensors.pools_empty[0]:
            self.sensors.refill()

    def step_python(self, actions: np.ndarray):
        """Reference for ``step``: one call per stage through the Python methods of the simulation,
        and the variant's parts (gusts, faults, sensor model) through theirs."""
        sim, task = self.sim, self.task
        n = sim.n
        if self.weather is not None:
            self.weather.before_step(self.steps)
        if self.faults is not None:
            actions = self.faults.apply(actions)
        commands = sim.command_actions(np.ascontiguousarray(actions, dtype=np.float64), self.done)
        sim.step_python()
        self.steps += 1
        sensed = sim.observe()
        d = sensed["berth_distance"]
        obs = sensed["obs"]
        terms = np.empty((n, len(task_lib.REWARD_TERMS)))
        outcome = np.empty(n, dtype=np.int8)
        left_area = np.empty(n, dtype=bool)
        terminated = np.empty(n, dtype=bool)
        truncated = np.empty(n, dtype=bool)
        reward = np.empty(n)
        task_lib.step_kernel(task.params, self.bounds, self.max_episode_steps, self.steps, self.prev_distance,
                             d, obs[:, 2], sensed["speed"], sensed["obstacle_distance"], actions, sim.contact,
                             sensed["pose"], terms, outcome, left_area, terminated, truncated, reward)
        self.prev_distance[:] = d
        self.done |= terminated | truncated
        if self.sensors is not None:
            obs = self.sensors.step(sensed, self.steps)
        return StepResult(obs.copy(), reward, terminated, truncated, terms, outcome, left_area, d.copy(),
                          commands, sensed["thrusters"].copy(), sensed["pose"].copy(), self.steps.copy())


# The compiled step's array (``_kernels.CONTROL_ARRAYS`` name) that holds each StepResult field
# after ``DockingEpisodes.step_views`` (obs: what the agent sees, ``observation_now``).
_RESULT_ARRAYS = StepResult(obs="agent_obs", reward="reward", terminated="terminated", truncated="truncated",
                            terms="terms", outcome="outcome", left_area="left_area",
                            berth_distance="berth_distance", command="commands", thrusters="thrusters",
                            pose="pose", steps="steps")


class CompiledModels:
    """Several models' ``DockingEpisodes`` stepped by the compiled kernel, many models a call.

    Each model's hulls are the rows ``slices[k]`` of the batched arrays. ``step`` runs
    ``_kernels.control_steps`` over a share of the models and copies each model's results into
    those rows from inside the kernel: a thread of the batched env makes one call a step, and
    no Python (which holds the GIL, so runs on one core at a time) comes between one model's
    physics and the next: each model's gusts, faults and sensor model run inside its step, so
    every model steps as its own ``step_views`` does, to the bit.
    """

    def __init__(self, episodes: list[DockingEpisodes], slices: list[slice]):
        if not _kernels.STEP_AVAILABLE:
            raise RuntimeError("the compiled step is not available (envs._kernels.STEP_AVAILABLE is False)")
        self.episodes, self.slices = episodes, slices
        # One row per model; the models' own (refs, dims, scalars) are frozen, so these copies stay theirs.
        for ep in episodes:
            for a in ep.control:
                a.flags.writeable = False
        self.refs, self.dims, self.scalars = (np.ascontiguousarray(np.stack(x)) for x in zip(*(ep.control
                                                                                              for ep in episodes)))
        self.first_row = np.array([sl.start for sl in slices], dtype=np.int64)
        self.sensed = [ep for ep in episodes if ep.sensors is not None]  # those with Python after a step
        names = [name for name, _, _ in _kernels.CONTROL_ARRAYS]
        self._sources = np.array([names.index(source) for source in _RESULT_ARRAYS], dtype=np.int64)
        # Bytes per hull of each source: the destinations must match them (checked in ``copies``).
        self._row_bytes = np.array([np.dtype(dtype).itemsize * math.prod(shape[1:])
                                    for _, dtype, shape in (_kernels.CONTROL_ARRAYS[i] for i in self._sources)],
                                   dtype=np.int64)

    def copies(self, res: StepResult, base: int = 0) -> np.ndarray:
        """The kernel's copy list into ``res`` (C-contiguous, one row per hull, the models' dtypes),
        its destinations as byte offsets from address ``base``."""
        rows = np.empty((len(res), 3), dtype=np.int64)
        rows[:, 0] = self._sources
        for i, a in enumerate(res):
            rows[i, 1] = a.ctypes.data - base
            rows[i, 2] = a.itemsize * (a.size // a.shape[0]) if a.flags.c_contiguous else -1
        if not np.array_equal(rows[:, 2], self._row_bytes):
            bad = [f for f, b, w in zip(StepResult._fields, rows[:, 2], self._row_bytes) if b != w]
            raise ValueError(f"StepResult fields {bad} do not match the compiled step's arrays "
                             "(C-contiguous, the same dtype and row shape)")
        return rows

    def step(self, actions: np.ndarray, models: np.ndarray, copies: np.ndarray) -> None:
        """Step ``models`` (indices, in this order) with the rows of ``actions`` ((N, 5) float64, C order)."""
        _kernels.control_steps(self.refs, self.dims, self.scalars, actions, self.first_row, models, copies)

    def use_batch(self, shares: list[np.ndarray]) -> None:
        """Run every model's substeps through ``mujoco.batch`` (``step_batched``), ``shares[i]``
        the models that thread i of the env steps.

        Each thread has its own batches, one thread each, over the models of its share that give
        MjData the same sizes (``set_models``: every simulation on its own model, with the
        model's own parameters and contact switch), so a step hands work to the threads once,
        as the other paths do. The substeps are ``Batch.rollout``'s ``mj_step`` calls, which give
        the bits of the MjData's own ``mj_step1``/``mj_step2``; the kernel does the rest of the
        step on the model's MjData before and after, with the state copied across
        (``_kernels.batch_begin``/``batch_end``). Each model needs its contact sensors
        (``HarbourSimulation(physics="batch")``): the substeps' contacts exist only inside the
        batch's call, and the sensors report them.
        """
        import mujoco.batch

        if not all(ep.sim.physics == "batch" for ep in self.episodes):
            raise ValueError("stepping through mujoco.batch needs every model built with physics='batch'")
        spec = int(mujoco.mjtState.mjSTATE_INTEGRATION)
        self.spec, self._shares, self._batch_pid = spec, [np.asarray(sh, dtype=np.int64) for sh in shares], os.getpid()
        self.rows = np.zeros(len(self.episodes), dtype=np.int64)
        self.recorded = np.zeros(len(self.episodes), dtype=np.int64)
        self.batches: list[list[tuple]] = []  # per share: (Batch, its record arrays)
        frame_skip = int(self.dims[0, 2])
        for share in self._shares:
            # Models that give MjData the same sizes share a batch (``set_models`` checks the rest):
            # the models of one variant and hull count, whatever their weather.
            groups: dict[tuple, list[int]] = {}
            for k in share:
                m = self.episodes[k].sim.model
                key = (m.nq, m.nv, m.na, m.nu, m.nbody, m.njnt, m.ngeom, m.nsite, m.nmesh, m.nsensordata,
                       m.npluginstate, m.narena)
                groups.setdefault(key, []).append(int(k))
            mine = []
            for ks in groups.values():
                models = [self.episodes[k].sim.model for k in ks]
                b = mujoco.batch.Batch(models[0], len(ks), nthread=1)
                b.set_models(models)
                if b.state.shape != (len(ks), mujoco.mj_stateSize(models[0], spec)) or not b.state.flags.c_contiguous:
                    raise RuntimeError(f"mujoco.batch's state rows are not the mjSTATE_INTEGRATION rows expected: "
                                       f"{b.state.shape}")
                rec = np.zeros((len(ks), frame_skip, models[0].nsensordata))
                for i, k in enumerate(ks):
                    self.rows[k] = b.state.ctypes.data + i * b.state.strides[0]
                    self.recorded[k] = rec.ctypes.data + i * rec.strides[0]
                mine.append((b, {"sensordata": rec}))
            self.batches.append(mine)

    def step_batched(self, actions: np.ndarray, copies: np.ndarray, run) -> None:
        """``step`` of every model, its substeps through ``mujoco.batch`` (``use_batch`` first);
        ``run(fn)`` calls ``fn(i)`` for every share ``i``, each on its own thread."""
        if self._batch_pid != os.getpid():  # a forked child has the batches but not their threads
            self.use_batch(self._shares)
        frame_skip = int(self.dims[0, 2])

        def share(i: int) -> None:
            models = self._shares[i]
            _kernels.batch_begin(self.refs, self.dims, self.scalars, actions, self.first_row, models, self.rows,
                                 self.spec)
            for b, out in self.batches[i]:
                b.rollout(frame_skip, record=("sensordata",), out=out)
                if b.warning.any():  # the counters only grow, and the first warning stops the env
                    raise RuntimeError("MuJoCo warned in a substep (mujoco.batch stops such a simulation, the "
                                       f"env's other paths go on): warnings {b.warning.tolist()}")
            _kernels.batch_end(self.refs, self.dims, self.scalars, self.first_row, models, self.rows, self.spec,
                               self.recorded, copies)

        run(share)

    def after_step(self) -> None:
        """Once all models have stepped: each one's Python share of the step (``after_control``)."""
        for ep in self.sensed:
            ep.after_control()
