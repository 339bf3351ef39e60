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
import functools
import math

import numba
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


    @functools.cached_property
    def params(self) -> np.ndarray:
        """The fields as one float array, in declaration order (what the kernel reads)."""
        return np.array([getattr(self, f.name) for f in dataclasses.fields(self)], dtype=np.float64)


# Indices into DockingTask.params (declaration order).
_P = {f.name: i for i, f in enumerate(dataclasses.fields(DockingTask))}
(_POS_TOL, _HEAD_TOL, _SPEED_TOL, _MAX_D, _C_PROG, _C_HEAD, _L_HEAD, _C_SPEED, _U_BERTH, _T_BRAKE,
 _C_PROX, _L_PROX, _C_EFF, _C_TIME, _R_DOCK, _R_CRASH, _R_LEFT) = (_P[k] for k in (
    "position_tolerance", "heading_tolerance", "speed_tolerance", "max_berth_distance", "c_progress",
    "c_heading", "heading_length", "c_speed", "berth_speed", "braking_time", "c_proximity",
    "proximity_length", "c_effort", "c_time", "r_docked", "r_crashed", "r_left_area"))


@numba.njit(cache=True, nogil=True, inline="always")
def _hull_terms(p, i, prev_d, d, heading_error, speed, obstacle_distance, action, contact, left_area,
                terms, outcome):
    """Outcome code and the 7 reward terms (REWARD_TERMS order) of hull i.

    The only implementation of the task's formulas (module docstring); every
    public function here is a view of it.
    """
    n_act = action.shape[1]
    if contact[i]:
        code = CRASHED
    elif d[i] <= p[_POS_TOL] and abs(heading_error[i]) <= p[_HEAD_TOL] and speed[i] <= p[_SPEED_TOL]:
        code = DOCKED
    else:
        code = RUNNING
    outcome[i] = code
    terms[i, 0] = p[_C_PROG] * (prev_d[i] - d[i])
    terms[i, 1] = -p[_C_HEAD] * (abs(heading_error[i]) / math.pi) * math.exp(-d[i] / p[_L_HEAD])
    allowed = p[_U_BERTH] + d[i] / p[_T_BRAKE]
    terms[i, 2] = -p[_C_SPEED] * max(0.0, speed[i] - allowed)
    lo = p[_L_PROX]
    terms[i, 3] = -p[_C_PROX] * math.exp(-max(obstacle_distance[i], 0.0) / lo) * (1.0 - math.exp(-d[i] / lo))
    sq = 0.0
    for j in range(n_act):
        sq += action[i, j] * action[i, j]
    terms[i, 4] = -p[_C_EFF] * sq / n_act
    terms[i, 5] = -p[_C_TIME]
    if code == DOCKED:
        terms[i, 6] = p[_R_DOCK]
    elif code == CRASHED:
        terms[i, 6] = p[_R_CRASH]
    elif left_area[i]:
        terms[i, 6] = p[_R_LEFT]
    else:
        terms[i, 6] = 0.0


@numba.njit(cache=True, nogil=True)
def _evaluate(p, prev_d, d, heading_error, speed, obstacle_distance, action, contact, left_area,
              terms, outcome):
    for i in range(d.shape[0]):
        _hull_terms(p, i, prev_d, d, heading_error, speed, obstacle_distance, action, contact,
                    left_area, terms, outcome)


@numba.njit(cache=True, nogil=True)
def step_kernel(p, bounds, max_steps, steps, prev_d, d, heading_error, speed, obstacle_distance, action,
                contact, pose, terms, outcome, left_area, terminated, truncated, reward):
    """One control step's task logic for n hulls, in place: left_area, terms, outcome
    (TIMEOUT included), terminated, truncated and reward (the sum of the terms).

    ``bounds`` = (x_min, y_min, x_max, y_max) of the water (m); leaving them or
    going beyond ``max_berth_distance`` ends the episode as a timeout.
    """
    for i in range(d.shape[0]):
        x, y = pose[i, 0], pose[i, 1]
        left_area[i] = (d[i] > p[_MAX_D] or x < bounds[0] or y < bounds[1] or x > bounds[2]
                        or y > bounds[3])
        _hull_terms(p, i, prev_d, d, heading_error, speed, obstacle_distance, action, contact,
                    left_area, terms, outcome)
        terminated[i] = outcome[i] != RUNNING or left_area[i]
        truncated[i] = (not terminated[i]) and steps[i] >= max_steps
        if outcome[i] == RUNNING and (truncated[i] or left_area[i]):
            outcome[i] = TIMEOUT
        total = 0.0
        for j in range(terms.shape[1]):
            total += terms[i, j]
        reward[i] = total


def evaluate(task: DockingTask, prev_berth_distance, berth_distance, heading_error, speed,
             obstacle_distance, action, contact, left_area) -> tuple[np.ndarray, np.ndarray]:
    """(terms (n, 7) in REWARD_TERMS order, outcome codes (n,)) for n hulls."""
    d = np.ascontiguousarray(berth_distance, dtype=np.float64)
    n = d.shape[0]
    terms = np.empty((n, len(REWARD_TERMS)))
    outcome = np.empty(n, dtype=np.int8)
    _evaluate(task.params, np.ascontiguousarray(prev_berth_distance, dtype=np.float64), d,
              np.ascontiguousarray(heading_error, dtype=np.float64), np.ascontiguousarray(speed, dtype=np.float64),
              np.ascontiguousarray(obstacle_distance, dtype=np.float64),
              np.ascontiguousarray(np.reshape(action, (n, -1)), dtype=np.float64),
              np.ascontiguousarray(contact, dtype=np.bool_), np.ascontiguousarray(left_area, dtype=np.bool_),
              terms, outcome)
    return terms, outcome


def classify(task: DockingTask, berth_distance, heading_error, speed, contact) -> np.ndarray:
    """Outcome code per hull (RUNNING/DOCKED/CRASHED); timeouts are decided by the caller."""
    d = np.atleast_1d(np.asarray(berth_distance, dtype=np.float64))
    zeros = np.zeros_like(d)
    return evaluate(task, d, d, heading_error, speed, zeros, np.zeros((d.size, 1)), contact,
                    np.zeros(d.size, dtype=bool))[1]


def reward_terms(task: DockingTask, prev_berth_distance, berth_distance, heading_error, speed,
                 obstacle_distance, action, contact, left_area) -> dict[str, np.ndarray]:
    """Each reward term per hull, shape (n,), by name. Their sum is the reward."""
    terms, _ = evaluate(task, prev_berth_distance, berth_distance, heading_error, speed,
                        obstacle_distance, action, contact, left_area)
    return {k: terms[:, j] for j, k in enumerate(REWARD_TERMS)}


def total_reward(terms: dict[str, np.ndarray]) -> np.ndarray:
    return sum(terms[k] for k in REWARD_TERMS)
