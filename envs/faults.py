"""Actuator faults: one azimuth limited to half thrust, or stuck at an angle, per episode.

A fault rewrites the agent's (clipped, normalised) action before the command map
(``_kernels.apply_commands``), so it reaches both physics paths unchanged:

* ``"half_thrust"``: the faulty azimuth's thrust action is clipped to [-0.5, 0.5], i.e. at
  most 50 kN ahead and 35 kN astern (half of ``vessel.COMMAND_HIGH`` / ``COMMAND_LOW``);
  its angle works.
* ``"stuck"``: the faulty azimuth's angle stays where the episode put it, drawn from
  U[-``STUCK_ANGLE_MAX``, ``STUCK_ANGLE_MAX``]: the pod and its slew reference start there and
  its angle action is replaced by that angle, so the slew command is zero; its thrust works.

Which azimuth (``fault_azimuth``): ``"port"``, ``"starboard"``, or ``"random"`` (drawn per
episode). The task's effort term sees the action the thrusters got, and ``info["command"]`` the
command after the fault. ``STUCK_ANGLE_MAX`` = 30° is a design choice (no source): a jam within
the pod's usual working sector, wide enough that the stuck thrust has a sideways part to fight.
"""

from __future__ import annotations

import math

import numpy as np

from . import vessel

FAULTS = ("none", "half_thrust", "stuck")
AZIMUTHS = ("port", "starboard", "random")
HALF_THRUST = 0.5  # of the normalised thrust range, each way
STUCK_ANGLE_MAX = math.radians(30.0)  # rad


class ActuatorFaults:
    """Per-hull faults of the episodes in one ``HarbourSimulation`` (``fault`` in ``FAULTS``, not "none")."""

    def __init__(self, sim, fault: str, azimuth: str = "random"):
        if fault not in FAULTS[1:]:
            raise ValueError(f"fault must be one of {list(FAULTS[1:])}, got {fault!r}")
        if azimuth not in AZIMUTHS:
            raise ValueError(f"azimuth must be one of {list(AZIMUTHS)}, got {azimuth!r}")
        self.sim, self.fault, self.azimuth = sim, fault, azimuth
        n = sim.n
        self.side = np.zeros(n, dtype=np.int64)  # 0 port, 1 starboard
        self.angle = np.zeros(n)  # rad, the stuck angle
        self._rows = np.arange(n)
        self._scale = float(vessel.COMMAND_HIGH[3])  # normalised angle = angle / 90°

    def draw(self, hull: int, rng: np.random.Generator) -> None:
        """Draw hull ``hull``'s fault from ``rng``: the side (if random), then the stuck angle."""
        self.side[hull] = int(rng.integers(2)) if self.azimuth == "random" else AZIMUTHS.index(self.azimuth)
        if self.fault == "stuck":
            self.angle[hull] = rng.uniform(-STUCK_ANGLE_MAX, STUCK_ANGLE_MAX)

    def place(self, hulls: np.ndarray) -> None:
        """Put the stuck pods of ``hulls`` (just reset to rest) at their angle: joint and slew reference."""
        if self.fault != "stuck":
            return
        sim, d = self.sim, self.sim.data
        for h in np.atleast_1d(hulls):
            j = int(self.side[h])
            d.qpos[sim.az_qpos_adr[h, j]] = self.angle[h]
            d.act[sim.slew_actadr[h, j]] = self.angle[h]

    def kernel_arrays(self) -> dict:
        """The arrays of the compiled control step's fault (``_kernels.hook_arrays``), held by address."""
        return dict(fault_side=self.side, fault_angle=self.angle)

    def kernel_scalars(self) -> dict:
        """The fault's constants for the compiled control step: the thrust limit and the angle scale."""
        return dict(half_thrust=HALF_THRUST, fault_angle_scale=self._scale)

    def apply(self, actions: np.ndarray) -> np.ndarray:
        """The actions (n, 5) the thrusters get: a copy of ``actions`` with each hull's fault applied."""
        out = np.array(actions, dtype=np.float64)
        if self.fault == "half_thrust":
            col = out[self._rows, self.side]
            out[self._rows, self.side] = np.clip(col, -HALF_THRUST, HALF_THRUST)
        else:
            out[self._rows, 3 + self.side] = self.angle / self._scale
        return out
