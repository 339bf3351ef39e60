"""A scripted docking controller: guidance + PD + least-squares thrust allocation.

Not a learned policy: a transparent baseline that shows the env can be docked
and gives the demo something sensible to drive. Far from the berth it steers
along the line of sight at a speed that falls with distance; close to the
berth it holds the berth pose like a dynamic-positioning controller. The
desired body-frame force τ = [X, Y, N] is allocated to the three thrusters by
the minimum-norm solution of τ = B F with F = [Fx1, Fy1, Fx2, Fy2, F3]
(Fossen 2011, ch. 12.3, unconstrained allocation), then each azimuth's
(Fx, Fy) becomes a thrust and an angle, reversed when the angle would pass ±90°.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from envs import vessel


class ScriptedDockingController:
    """obs (n, 9) or (9,) → normalised action; thruster geometry read from the MuJoCo model."""

    def __init__(self, model: mujoco.MjModel, prefix: str = "", approach_distance: float = 40.0,
                 cruise_speed: float = 3.0, braking_time: float = 40.0, standoff: float = 25.0,
                 water_side: float = 1.0, avoid_distance: float = 80.0):
        site = lambda name: model.site_pos[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, prefix + name)]
        body = lambda name: model.body_pos[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, prefix + name)]
        (x1, y1), (x2, y2) = body("port_azimuth")[:2], body("starboard_azimuth")[:2]
        x3 = site("bow_thruster")[0]
        # τ = B F: X = Fx1 + Fx2, Y = Fy1 + Fy2 + F3, N = x Fy - y Fx for each.
        self.B = np.array([[1.0, 0.0, 1.0, 0.0, 0.0],
                           [0.0, 1.0, 0.0, 1.0, 1.0],
                           [-y1, x1, -y2, x2, x3]])
        self.B_pinv = np.linalg.pinv(self.B)
        self.approach_distance = approach_distance
        self.standoff = standoff  # m: the waypoint lies this far off the berth, on the water side
        self.water_side = water_side  # +1: water to port of the berth heading, -1: to starboard
        self.avoid_distance = avoid_distance
        self.cruise_speed = cruise_speed
        self.braking_time = braking_time
        self.mass = 8.2e5  # kg, m + added mass (order of magnitude, for gains)
        self.inertia = 3.4e7  # kg m^2

    def desired_force(self, obs: np.ndarray) -> np.ndarray:
        xt, yt, psit, u, v, r, _, d_o, psi_o = obs[:9]
        m, iz = self.mass, self.inertia
        # Waypoint off the berth on the water side, in the body frame (the berth frame is
        # rotated by ψ̃ from the body frame).
        off = self.water_side * self.standoff
        wx, wy = xt - off * math.sin(psit), yt + off * math.cos(psit)
        d_wp = math.hypot(wx, wy)
        if d_wp > self.approach_distance:
            # Line of sight to the waypoint, bending away from a near obstacle; speed falls with distance.
            bearing = math.atan2(wy, wx)
            if d_o < self.avoid_distance and abs(psi_o) < math.pi / 2:
                push = (1.0 - d_o / self.avoid_distance) * (math.pi / 2)
                bearing -= math.copysign(push, psi_o)
            u_d = min(self.cruise_speed, 0.3 + d_wp / self.braking_time, 0.5 + max(d_o, 0.0) / 15.0)
            X = m * 0.3 * (u_d - u)
            Y = -m * 0.2 * v
            N = iz * (0.05 * math.atan2(math.sin(bearing), math.cos(bearing)) - 0.5 * r)
        else:
            # Dynamic positioning on the berth pose (body-frame PD); the heading loop is
            # faster than the position loop so the hull is aligned before it closes the quay.
            wn, zeta = 0.09, 1.0
            X = m * (wn**2 * xt - 2 * zeta * wn * u)
            Y = m * (wn**2 * yt - 2 * zeta * wn * v)
            wh = 0.15
            N = iz * (wh**2 * psit - 2 * zeta * wh * r)
        return np.array([X, Y, N])

    def allocate(self, tau: np.ndarray) -> np.ndarray:
        """τ [N, N, N m] → physical command [f1, f2, f3 (N), α1, α2 (rad)]."""
        fx1, fy1, fx2, fy2, f3 = self.B_pinv @ tau
        cmd = np.zeros(5)
        for k, (fx, fy) in enumerate(((fx1, fy1), (fx2, fy2))):
            f, a = math.hypot(fx, fy), math.atan2(fy, fx)
            if a > math.pi / 2:
                f, a = -f, a - math.pi
            elif a < -math.pi / 2:
                f, a = -f, a + math.pi
            cmd[k], cmd[3 + k] = f, a
        cmd[2] = f3
        return cmd

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float64)
        batch = obs.reshape(-1, obs.shape[-1])
        out = np.stack([vessel.command_to_action(self.allocate(self.desired_force(o))) for o in batch])
        return out.reshape(obs.shape[:-1] + (5,)).astype(np.float32)
