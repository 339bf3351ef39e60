"""Compiled per-step kernels of the simulation (numba), for many hulls or one.

The nearest-obstacle query calls MuJoCo's own C ``mj_geomDistance`` through
ctypes from inside numba, so no Python runs per hull or per obstacle: the
Python loop cost ~18 µs a hull, this ~1-2 µs. The result is MuJoCo's
distance, exactly (tests compare it against ``mujoco.mj_geomDistance``).
"""

from __future__ import annotations

import ctypes
import glob
import math
import os

import mujoco
import numba
import numpy as np


def _load_geom_distance():
    """ctypes handle to ``mj_geomDistance`` in the libmujoco that the bindings use, or None."""
    folder = os.path.dirname(mujoco.__file__)
    for path in sorted(glob.glob(os.path.join(folder, "libmujoco.so*"))) + sorted(
            glob.glob(os.path.join(folder, "libmujoco*.dylib"))):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        fn = lib.mj_geomDistance
        fn.restype = ctypes.c_double
        fn.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int, ctypes.c_int,
                       ctypes.c_double, ctypes.c_void_p]
        return fn
    return None


_geom_distance = _load_geom_distance()
AVAILABLE = _geom_distance is not None

if AVAILABLE:
    # Not cached: numba cannot cache a function holding a ctypes pointer (compiles in ~1 s).
    @numba.njit(cache=False, nogil=True)
    def nearest_obstacles(model_addr, data_addr, hull_geoms, hull_centres, obstacle_geoms,
                          obstacle_centre, obstacle_radius, hull_radius, sensor_range,
                          out_dist, out_point, fromto):
        """Per hull: d_o = min over obstacles of mj_geomDistance, and the obstacle's nearest point.

        Obstacles are tried nearest bounding circle first; one whose lower bound
        |c_h - c_o| - r_o - r_h is not below the best distance so far is skipped.
        """
        n = hull_geoms.shape[0]
        k = obstacle_geoms.shape[0]
        lower = np.empty(k)
        for i in range(n):
            cx, cy = hull_centres[i, 0], hull_centres[i, 1]
            for j in range(k):
                lower[j] = math.hypot(cx - obstacle_centre[j, 0], cy - obstacle_centre[j, 1]) \
                    - obstacle_radius[j] - hull_radius
            order = np.argsort(lower)
            best = sensor_range
            px, py = np.nan, np.nan
            for jj in range(k):
                j = order[jj]
                if lower[j] >= best:
                    break
                for c in range(6):
                    fromto[c] = 0.0
                dist = _geom_distance(model_addr, data_addr, hull_geoms[i], obstacle_geoms[j], best,
                                      fromto.ctypes.data)
                if dist < best:
                    best = dist
                    px, py = fromto[3], fromto[4]
            out_dist[i] = best
            out_point[i, 0] = px
            out_point[i, 1] = py


@numba.njit(cache=True, nogil=True)
def _wrap(a):
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@numba.njit(cache=True, nogil=True)
def observe(qpos, qvel, qpos_adr, dof_adr, berth_x, berth_y, berth_heading, contact,
            d_o, p_o, obs, pose, nu, berth_distance, speed):
    """Fill obs (n, 9) = [x̃, ỹ, ψ̃, u, v, r, l, d_o, ψ̃_o] and the pose/ν/distance/speed arrays."""
    n = qpos_adr.shape[0]
    for i in range(n):
        x = qpos[qpos_adr[i, 0]]
        y = qpos[qpos_adr[i, 1]]
        psi = qpos[qpos_adr[i, 2]]
        xd = qvel[dof_adr[i, 0]]
        yd = qvel[dof_adr[i, 1]]
        r = qvel[dof_adr[i, 2]]
        c, s = math.cos(psi), math.sin(psi)
        dx, dy = berth_x - x, berth_y - y
        u, v = c * xd + s * yd, -s * xd + c * yd
        obs[i, 0] = c * dx + s * dy
        obs[i, 1] = -s * dx + c * dy
        obs[i, 2] = _wrap(berth_heading - psi)
        obs[i, 3] = u
        obs[i, 4] = v
        obs[i, 5] = r
        obs[i, 6] = 1.0 if contact[i] else 0.0
        obs[i, 7] = d_o[i]
        if math.isnan(p_o[i, 0]):
            obs[i, 8] = 0.0
        else:
            obs[i, 8] = _wrap(math.atan2(p_o[i, 1] - y, p_o[i, 0] - x) - psi)
        pose[i, 0], pose[i, 1], pose[i, 2] = x, y, _wrap(psi)
        nu[i, 0], nu[i, 1], nu[i, 2] = u, v, r
        berth_distance[i] = math.hypot(dx, dy)
        speed[i] = math.hypot(u, v)


@numba.njit(cache=True, nogil=True)
def apply_commands(actions, done, command_high, command_low, ctrl, act, thrust_act, thrust_scale,
                   slew_act, slew_actadr, control_dt, slew_rate, commands):
    """Normalised actions (clipped) → physical commands → actuator controls, for n hulls.

    The command map is ``vessel.action_to_command`` (piecewise linear, 0 ↦ 0;
    tests check they agree); hulls whose episode ended get a zero command.
    Thrust ctrl is the command over gain × gear (kN); the azimuth slew ctrl is the
    rate that reaches the commanded angle in one control step, within ±slew_rate.
    """
    n = actions.shape[0]
    for i in range(n):
        for j in range(5):
            a = actions[i, j]
            c = a * command_high[j] if a >= 0.0 else -a * command_low[j]
            commands[i, j] = 0.0 if done[i] else c
        for j in range(3):
            ctrl[thrust_act[i, j]] = commands[i, j] / thrust_scale[i, j]
        for j in range(2):
            rate = (commands[i, 3 + j] - act[slew_actadr[i, j]]) / control_dt
            ctrl[slew_act[i, j]] = min(max(rate, -slew_rate), slew_rate)


if AVAILABLE:
    @numba.njit(cache=False, nogil=True)
    def sense(model_addr, data_addr, hull_geoms, geom_xpos, obstacle_geoms, obstacle_centre, obstacle_radius,
              hull_radius, sensor_range, fromto, qpos, qvel, act, qpos_adr, dof_adr, az_qpos_adr,
              thrust_actadr, thrust_scale, berth, contact, d_o, p_o, obs, pose, nu, berth_distance, speed,
              thrusters):
        """The whole per-step sensing in one call: nearest obstacle, observation, thruster state."""
        n = hull_geoms.shape[0]
        centres = np.empty((n, 2))
        for i in range(n):
            centres[i, 0] = geom_xpos[hull_geoms[i], 0]
            centres[i, 1] = geom_xpos[hull_geoms[i], 1]
        nearest_obstacles(model_addr, data_addr, hull_geoms, centres, obstacle_geoms, obstacle_centre,
                          obstacle_radius, hull_radius, sensor_range, d_o, p_o, fromto)
        observe(qpos, qvel, qpos_adr, dof_adr, berth[0], berth[1], berth[2], contact, d_o, p_o, obs, pose,
                nu, berth_distance, speed)
        for i in range(n):
            for j in range(3):
                thrusters[i, j] = act[thrust_actadr[i, j]] * thrust_scale[i, j]
            for j in range(2):
                thrusters[i, 3 + j] = qpos[az_qpos_adr[i, j]]
