"""A hand-written docking controller, scored by dockbench like its own policy.

    dockbench evaluate --policy examples/my_controller.py:controller --episodes 20 --out runs/my_controller

``controller`` is a plain NumPy function, obs (B, 9) float32 → actions (B, 5) in [-1, 1]:
the form ``--policy FILE.py:NAME`` takes (``bench/controllers.py`` has the rules; an object
with ``predict(obs)`` or a zero-argument factory work too). It is a proportional
heading / speed controller: far from the berth it turns towards it and holds a speed that
falls with the distance; within ``NEAR`` metres it holds the berth pose (a PD on the
position and heading errors, as a dynamic-positioning controller does). No obstacle
avoidance: it crashes where a pier stands between a start and the berth. The desired
body-frame force [X, Y, N] is allocated exactly to the two azimuths (equal thrust and
angle) and the bow thruster.

``scripted`` is a factory (no arguments): it builds the suite's scripted baseline
(``bench.scripted.ScriptedDockingController``, with waypoint and obstacle avoidance):

    dockbench evaluate --policy examples/my_controller.py:scripted --episodes 20 --out runs/scripted

Both print the docked / crashed / timeout rates with their 95 % intervals and write
``scores.md`` + ``scores.json`` in ``--out``.
"""

from __future__ import annotations

import numpy as np

# Gunnerus (envs.vessel): thruster positions from the centre of gravity, m, and the command limits.
AZIMUTH_X, BOW_X = -13.22, 18.28
THRUST_MAX, THRUST_MIN, BOW_MAX = 100e3, -70e3, 50e3  # N
MASS, INERTIA = 8.2e5, 3.4e7  # kg, kg m^2 with added mass, order of magnitude (for the gains)
NEAR = 40.0  # m: closer than this, hold the berth pose
CRUISE = 3.0  # m/s


def controller(obs: np.ndarray) -> np.ndarray:
    """obs (B, 9) [x̃, ỹ, ψ̃, u, v, r, l, d_o, ψ̃_o] → actions (B, 5) [f1, f2, f3, α1, α2] in [-1, 1]."""
    obs = np.asarray(obs, dtype=np.float64)
    xt, yt, psit, u, v, r = obs[:, :6].T  # berth position and heading in the body frame; velocities
    dist = np.hypot(xt, yt)
    bearing = np.arctan2(yt, xt)
    near = dist < NEAR
    # Far: head for the berth at a speed that falls with the distance (slower while turning).
    u_far = np.minimum(CRUISE, 0.3 + dist / 40.0) * np.clip(np.cos(bearing), 0.0, 1.0)
    X = np.where(near, MASS * (0.09**2 * xt - 2 * 0.09 * u), MASS * 0.3 * (u_far - u))
    Y = np.where(near, MASS * (0.09**2 * yt - 2 * 0.09 * v), -MASS * 0.2 * v)
    N = np.where(near, INERTIA * (0.15**2 * psit - 2 * 0.15 * r), INERTIA * (0.05 * bearing - 0.5 * r))
    # Allocation: the bow thruster and the azimuths' sideways force share Y and make N.
    f3 = np.clip((N - AZIMUTH_X * Y) / (BOW_X - AZIMUTH_X), -BOW_MAX, BOW_MAX)
    side = Y - f3  # both azimuths together
    thrust = np.hypot(X, side) / 2.0
    angle = np.arctan2(side, X)
    back = np.abs(angle) > np.pi / 2  # the pods turn at most ±90°: reverse the thrust instead
    thrust = np.where(back, -thrust, thrust)
    angle = np.where(back, angle - np.sign(angle) * np.pi, angle)
    f = np.where(thrust >= 0.0, np.minimum(thrust, THRUST_MAX) / THRUST_MAX,
                 -np.maximum(thrust, THRUST_MIN) / THRUST_MIN)
    a = angle / (np.pi / 2)
    return np.clip(np.stack([f, f, f3 / BOW_MAX, a, a], axis=1), -1.0, 1.0).astype(np.float32)


def scripted():
    """Factory: the suite's scripted baseline, built on the default env's vessel model."""
    import envs
    from bench.scripted import ScriptedDockingController
    from envs.docking import AsvDockingEnv

    env = AsvDockingEnv(**envs.VARIANTS["AsvDocking-v0"])
    ctl = ScriptedDockingController(env.sim.model)
    env.close()
    return ctl
