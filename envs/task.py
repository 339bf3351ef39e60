"""Docking task logic: reward terms and outcomes, as pure functions.

Everything here is vectorised over hulls (leading axis ``n``) so that the
single env and the batched env share one code path and so give identical
trajectories. Nothing here touches MuJoCo.

Reward (per control step, all terms returned separately in ``info``)::

    r = progress + heading + speed + proximity + effort + time + terminal

===========  ======================================================  ==========
term         formula                                                 default
===========  ======================================================  ==========
progress     c_progress · (d_{t-1} - d_t),  d = |p_berth - p_cg| [m]  0.1 / m
heading      -c_heading · (|ψ̃| / π) · exp(-d / ℓ_heading)            0.1, 50 m
speed        -c_speed · max(0, U - U_allowed(d)),                    0.05 / (m/s)
             U_allowed = U_berth + d / t_brake                       0.3 m/s, 25 s
proximity    -c_proximity · exp(-d_o / ℓ_o) · (1 - exp(-d / ℓ_o))    0.05, 10 m
effort       -c_effort · mean(a²)   (normalised action)              0.01
time         -c_time                                                 0.01
terminal     +r_docked, r_crashed or r_left_area on the last step   +50, -50, -50
===========  ======================================================  ==========

``progress`` is potential-based (Ng et al. 1999 with γ = 1): its sum over an
episode is d_0 - d_T, so it points the agent at the berth from 400 m away
without changing which policies are optimal among those that dock. The
heading term only matters close to the berth; the speed term asks for a
braking profile (about 25 s of braking distance budget); proximity warns of
quays except at the berth itself, which lies beside a quay.

Outcomes (``info["outcome"]``): ``docked`` when d ≤ ``position_tolerance``,
|ψ̃| ≤ ``heading_tolerance`` and U ≤ ``speed_tolerance`` at the end of a
control step; ``crashed`` on any contact between the hull and an obstacle
(``l = 1``); ``timeout`` when ``max_episode_steps`` pass or the vessel leaves
the operating area (``d > max_berth_distance`` or outside the harbour's water
bounds), the latter terminating with ``r_left_area``. ``running`` otherwise.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

RUNNING, DOCKED, CRASHED, TIMEOUT = 0, 1, 2, 3
OUTCOME_NAMES = ("running", "docked", "crashed", "timeout")

REWARD_TERMS = ("progress", "heading", "speed", "proximity", "effort", "time", "terminal")


@dataclasses.dataclass(frozen=True)
class DockingTask:
    """Tolerances and reward weights of the docking task (units in names)."""

    position_tolerance: float = 3.0  # m, CG to berth point
    heading_tolerance: float = math.radians(10.0)  # rad
    speed_tolerance: float = 0.5  # m/s, |(u, v)|
    max_berth_distance: float = 700.0  # m, beyond: left the operating area
    c_progress: float = 0.1  # 1/m
    c_heading: float = 0.1
    heading_length: float = 50.0  # m
    c_speed: float = 0.05  # 1/(m/s)
    berth_speed: float = 0.3  # m/s, allowed speed at the berth
    braking_time: float = 25.0  # s, U_allowed grows by d / braking_time
    c_proximity: float = 0.05
    proximity_length: float = 10.0  # m
    c_effort: float = 0.01
    c_time: float = 0.01
    r_docked: float = 50.0
    r_crashed: float = -50.0
    r_left_area: float = -50.0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if not math.isfinite(value):
                raise ValueError(f"DockingTask.{f.name} must be finite, got {value!r}")
        for name in ("position_tolerance", "heading_tolerance", "speed_tolerance",
                     "max_berth_distance", "heading_length", "braking_time", "proximity_length"):
            if getattr(self, name) <= 0:
                raise ValueError(f"DockingTask.{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("c_progress", "c_heading", "c_speed", "berth_speed", "c_proximity",
                     "c_effort", "c_time"):
            if getattr(self, name) < 0:
                raise ValueError(f"DockingTask.{name} must be >= 0, got {getattr(self, name)!r}")


def classify(task: DockingTask, berth_distance, heading_error, speed, contact) -> np.ndarray:
    """Outcome code per hull (RUNNING/DOCKED/CRASHED); timeouts are decided by the caller."""
    crashed = np.asarray(contact, dtype=bool)
    docked = (
        (np.asarray(berth_distance) <= task.position_tolerance)
        & (np.abs(heading_error) <= task.heading_tolerance)
        & (np.asarray(speed) <= task.speed_tolerance)
        & ~crashed
    )
    out = np.full(crashed.shape, RUNNING, dtype=np.int8)
    out[docked] = DOCKED
    out[crashed] = CRASHED
    return out


def reward_terms(task: DockingTask, prev_berth_distance, berth_distance, heading_error, speed,
                 obstacle_distance, action, outcome, left_area) -> dict[str, np.ndarray]:
    """Each reward term per hull, shape (n,). Their sum is the reward."""
    d = np.asarray(berth_distance, dtype=np.float64)
    progress = task.c_progress * (np.asarray(prev_berth_distance) - d)
    heading = -task.c_heading * (np.abs(heading_error) / math.pi) * np.exp(-d / task.heading_length)
    allowed = task.berth_speed + d / task.braking_time
    speed_term = -task.c_speed * np.maximum(0.0, np.asarray(speed) - allowed)
    lo = task.proximity_length
    proximity = -task.c_proximity * np.exp(-np.maximum(obstacle_distance, 0.0) / lo) * (1.0 - np.exp(-d / lo))
    effort = -task.c_effort * np.mean(np.square(action), axis=-1)
    time = np.full(d.shape, -task.c_time)
    terminal = np.zeros(d.shape)
    terminal[outcome == DOCKED] = task.r_docked
    terminal[outcome == CRASHED] = task.r_crashed
    terminal[np.asarray(left_area, dtype=bool) & (outcome == RUNNING)] = task.r_left_area
    return {
        "progress": progress,
        "heading": heading,
        "speed": speed_term,
        "proximity": proximity,
        "effort": effort,
        "time": time,
        "terminal": terminal,
    }


def total_reward(terms: dict[str, np.ndarray]) -> np.ndarray:
    return sum(terms[k] for k in REWARD_TERMS)
