"""Physics accessors: n Gunnerus hulls in one MuJoCo harbour model.

The gymnasium env (``docking.py``) is this with one hull, the batched env
(``batched.py``) with many; both call the same methods, so their trajectories
agree. The model comes from ``compose.build_scene`` (hulls never collide with
each other, only with the harbour), the hydrodynamics from the engine plugin
(``physics="plugin"``, the default where it is built: ``envs.plugin``) or from
``hydrodynamics``'s compiled kernel (``physics="kernel"``); the two give the
same bits. ``physics="batch"`` is the plugin's model with a contact sensor per hull,
for the batched env, which then runs the substeps through ``mujoco.batch``.

Stepping uses raw ``mj_step1``/``mj_step2`` (with the kernel's forces between
them; no global ``mjcb_passive``), with indices resolved once by name
(dm_control's named access costs ~5x plain indexing). After the
substeps of a control step, ``mj_kinematics`` + ``mj_collision`` refresh geom
poses and contacts so that the observation describes the state the agent
sees. ``mj_forward`` is never called mid-episode: it would rewrite derived
quantities of every hull, and a reset of one hull must not touch the others.

Two code paths run this control step, with the same calls in the same order
(bit-identical trajectories, tests/envs/test_kernels.py):

* compiled (used when ``_kernels.STEP_AVAILABLE``): ``DockingEpisodes.step``
  makes one numba call, ``_kernels.control_step``, that does the commands,
  the substeps (MuJoCo's C ``mj_step1``, ``mj_fwdActuation``, the
  hydrodynamic forces of ``hydrodynamics._hull_forces``, ``mj_step2``, contact
  marks), the refresh, the sensing and the task's reward/outcome;
  ``HarbourSimulation.step`` alone is ``_kernels.physics_step``. Per-substep
  Python dispatch (~5 µs) was most of the step's cost.
* Python (the reference; the fallback when MuJoCo's struct layout cannot be
  verified): ``step_python`` / ``DockingEpisodes.step_python``, through the
  bindings and ``HullHydrodynamics.callback``.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from . import _kernels, compose, geometry, hydrodynamics, plugin, vessel
from . import harbour as harbour_lib

# Order of the hull's actuators, matching the action A = [f1, f2, f3, α1, α2] (paper eq. 1).
THRUST_ACTUATORS = ("port_thrust", "starboard_thrust", "bow_thrust")
SLEW_ACTUATORS = ("port_slew", "starboard_slew")
AZIMUTH_JOINTS = ("port_azimuth", "starboard_azimuth")
HULL_JOINTS = ("x", "y", "yaw")



_DSBL_CONTACT = int(mujoco.mjtDisableBit.mjDSBL_CONTACT)


def _id(model: mujoco.MjModel, objtype: mujoco.mjtObj, name: str) -> int:
    i = mujoco.mj_name2id(model, objtype, name)
    if i < 0:
        raise KeyError(f"model has no {objtype.name[6:].lower()} named {name!r}")
    return i


def wrap_angle(a):
    """Wrap to [-π, π)."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


class HarbourSimulation:
    """n hulls in one harbour; state, actuation, sensing by index arrays."""

    PHYSICS = ("auto", "plugin", "kernel", "batch")

    def __init__(self, n_hulls: int = 1, *, harbour: str = "trondheim", frame_skip: int = 5,
                 timestep: float | None = None, current_speed: float = 0.0,
                 current_direction: float = 0.0, wind_speed: float = 0.0,
                 wind_direction: float = 0.0, sensor_range: float = 1000.0, physics: str = "auto"):
        if int(n_hulls) != n_hulls or n_hulls < 1:
            raise ValueError(f"n_hulls must be an integer >= 1, got {n_hulls!r}")
        if int(frame_skip) != frame_skip or frame_skip < 1:
            raise ValueError(f"frame_skip must be an integer >= 1, got {frame_skip!r}")
        if not (math.isfinite(sensor_range) and sensor_range > 0):
            raise ValueError(f"sensor_range must be finite and > 0 m, got {sensor_range!r}")
        if physics not in self.PHYSICS:
            raise ValueError(f"physics must be one of {list(self.PHYSICS)}, got {physics!r}")
        if physics in ("plugin", "batch"):
            plugin.require()
        self.n = n = int(n_hulls)
        self.frame_skip = int(frame_skip)
        self.sensor_range = float(sensor_range)
        self.harbour = compose.get_harbour(harbour)
        # "plugin": the model's engine plugin applies the water forces inside every mj_step;
        # "kernel": the compiled step adds them between mj_step1 and mj_step2. Same bits.
        # "batch": the plugin's model with a contact sensor per hull, which the batched env steps
        # through mujoco.batch (``episodes.CompiledModels``); stepped alone, it steps as "plugin".
        self.uses_plugin = physics in ("plugin", "batch") or (physics == "auto" and plugin.AVAILABLE)
        self.physics = "batch" if physics == "batch" else ("plugin" if self.uses_plugin else "kernel")
        disturbance = dict(current_speed=current_speed, current_direction=current_direction,
                           wind_speed=wind_speed, wind_direction=wind_direction)
        self.model = m = compose.build_scene(self.harbour, n_hulls=n, timestep=timestep,
                                             current=(current_speed, current_direction),
                                             wind=(wind_speed, wind_direction),
                                             hydrodynamics_plugin=self.uses_plugin,
                                             contact_sensors=self.physics == "batch")
        self.data = d = mujoco.MjData(m)
        self.control_dt = m.opt.timestep * self.frame_skip
        # Farthest any hull point can move in one control step, with a factor 2 of margin:
        # speed ≤ 10 m/s and yaw rate ≤ 1 rad/s at ≤ 20 m from the CG give ≤ 30 m/s · control_dt.
        self.contact_margin = 1.0 + 2.0 * 30.0 * self.control_dt
        self.prefixes = [compose.hull_prefix(i, n) for i in range(n)]

        J, A, G, S = (mujoco.mjtObj.mjOBJ_JOINT, mujoco.mjtObj.mjOBJ_ACTUATOR,
                      mujoco.mjtObj.mjOBJ_GEOM, mujoco.mjtObj.mjOBJ_SITE)
        hull_joints = [[_id(m, J, p + j) for j in HULL_JOINTS] for p in self.prefixes]
        az_joints = [[_id(m, J, p + j) for j in AZIMUTH_JOINTS] for p in self.prefixes]
        self.qpos_adr = np.array([[m.jnt_qposadr[j] for j in row] for row in hull_joints])
        self.dof_adr = np.array([[m.jnt_dofadr[j] for j in row] for row in hull_joints])
        self.az_qpos_adr = np.array([[m.jnt_qposadr[j] for j in row] for row in az_joints])
        self.az_dof_adr = np.array([[m.jnt_dofadr[j] for j in row] for row in az_joints])
        self.thrust_act = np.array([[_id(m, A, p + a) for a in THRUST_ACTUATORS] for p in self.prefixes])
        self.slew_act = np.array([[_id(m, A, p + a) for a in SLEW_ACTUATORS] for p in self.prefixes])
        all_act = np.concatenate([self.thrust_act, self.slew_act], axis=1)
        if np.any(m.actuator_actnum[all_act] != 1):
            raise ValueError("every thruster actuator must carry exactly one activation state")
        self.thrust_actadr = m.actuator_actadr[self.thrust_act]
        self.slew_actadr = m.actuator_actadr[self.slew_act]
        self.slew_rate = m.actuator_ctrlrange[self.slew_act[0, 0], 1]  # rad/s
        self.hull_geom = np.array([_id(m, G, p + "hull") for p in self.prefixes])
        # Bounding-sphere radius about geom_xpos: any hull point lies within it, so
        # |c_hull - c_obstacle| - r_obstacle - r_hull is a true lower bound of d_o.
        self.hull_radius = float(m.geom_rbound[self.hull_geom[0]])
        self.geom_hull = np.full(m.ngeom, -1, dtype=np.int64)
        self.geom_hull[self.hull_geom] = np.arange(n)

        self.obstacle_geoms = compose.obstacle_geom_ids(m)
        if self.obstacle_geoms.size == 0:
            raise ValueError("the harbour has no obstacle geoms")
        self.obstacle_centre, self.obstacle_radius = compose.obstacle_bounding_circles(m, self.obstacle_geoms)
        self.geom_is_obstacle = np.zeros(m.ngeom, dtype=bool)
        self.geom_is_obstacle[self.obstacle_geoms] = True
        #: sensordata index of each hull's contact sensor (physics "batch"), else -1
        self.hull_contact_sensor = np.full(n, -1, dtype=np.int64)
        if self.physics == "batch":
            self.hull_contact_sensor[:] = [m.sensor_adr[_id(m, mujoco.mjtObj.mjOBJ_SENSOR, p + "contact")]
                                           for p in self.prefixes]
            # The sensors count every contact of a hull geom; the env counts those with obstacles.
            ct, ca = m.geom_contype, m.geom_conaffinity
            h = self.hull_geom[0]
            partners = np.flatnonzero(((ct[h] & ca) | (ct & ca[h])) != 0)
            if not np.all(self.geom_is_obstacle[partners]):
                raise ValueError(f"physics 'batch' needs hull geoms that collide with obstacles only; geoms "
                                 f"{sorted(set(partners) - set(self.obstacle_geoms))} collide with them too")

        berth = _id(m, S, "berth")
        self.berth_xy = m.site_pos[berth, :2].copy()
        quat = m.site_quat[berth]
        self.berth_heading = math.atan2(2 * (quat[0] * quat[3] + quat[1] * quat[2]),
                                        1 - 2 * (quat[2] ** 2 + quat[3] ** 2))

        # The explicit path (mj_step1, forces, mj_step2) keeps no process-global state: envs
        # in one process cannot disturb each other, whatever else sets mjcb_passive.
        # With the plugin it is the oracle (``generalized_force``) and keeps the same weather.
        self.hydro = hydrodynamics.HullHydrodynamics(m, self.prefixes, **disturbance)
        if self.uses_plugin:
            self.hydro.drive_plugin(d)  # hydro.set_disturbance then changes the plugin's weather too
        self._water = np.ascontiguousarray(self.harbour.water_polygon, dtype=np.float64)
        self._fromto = np.zeros(6)
        self.contact = np.zeros(n, dtype=bool)
        # Views and constants resolved once: MjData attribute access costs 0.2-2 µs each.
        self._qpos, self._qvel, self._act, self._ctrl = d.qpos, d.qvel, d.act, d.ctrl
        self._geom_xpos = d.geom_xpos
        # Newton of thrust per unit of ctrl/act: force = gain · gear · act (vessel.xml: ctrl in kN).
        self._thrust_scale = m.actuator_gainprm[self.thrust_act, 0] * m.actuator_gear[self.thrust_act, 0]
        self._thrust_actadr_flat = self.thrust_actadr.ravel()
        self._obstacle_geoms32 = self.obstacle_geoms.astype(np.int32)
        self._hull_geoms32 = self.hull_geom.astype(np.int32)
        self._sensed = {"obs": np.zeros((n, 9)), "pose": np.zeros((n, 3)), "nu": np.zeros((n, 3)),
                        "berth_distance": np.zeros(n), "speed": np.zeros(n),
                        "obstacle_point": np.zeros((n, 2)), "obstacle_distance": np.zeros(n),
                        "thrusters": np.zeros((n, 5))}
        o = self._sensed
        self._berth = np.array([self.berth_xy[0], self.berth_xy[1], self.berth_heading])
        # Every argument of the compiled sensing pass, resolved once (views of MjModel/MjData buffers,
        # which MuJoCo never reallocates).
        self._sense_args = (
            m._address, d._address, self._hull_geoms32, d.geom_xpos, self._obstacle_geoms32, self.obstacle_centre,
            self.obstacle_radius, self.hull_radius, self.sensor_range, self._fromto, d.qpos, d.qvel, d.act,
            self.qpos_adr, self.dof_adr, self.az_qpos_adr, self.thrust_actadr, self._thrust_scale,
            self._berth, self.contact, o["obstacle_distance"], o["obstacle_point"], o["obs"], o["pose"], o["nu"],
            o["berth_distance"], o["speed"], o["thrusters"])
        # ... of the compiled substeps (``step``), and the arrays of the whole control step
        # (``_kernels.control_step``, called by ``episodes``; passed by address, so updated in place only).
        h = self.hydro
        self._physics_args = (
            m._address, d._address, _kernels.LAYOUT, self.frame_skip, self.contact_margin, not self.uses_plugin,
            d.qpos, d.qvel,
            d.qfrc_actuator, d.qfrc_applied, d.qfrc_passive, h.psi_adr, h.dof_adr, h._cur, h._wind, h._wind_on,
            h._coef, h.K, h.K_minus_I, self.geom_hull, self.geom_is_obstacle, o["obstacle_distance"], self.contact)
        self.control_arrays = dict(
            qpos=d.qpos, qvel=d.qvel, act=d.act, ctrl=d.ctrl, qfrc_actuator=d.qfrc_actuator,
            qfrc_applied=d.qfrc_applied, qfrc_passive=d.qfrc_passive, geom_xpos=d.geom_xpos, layout=_kernels.LAYOUT,
            command_high=vessel.COMMAND_HIGH, command_low=vessel.COMMAND_LOW, thrust_act=self.thrust_act,
            thrust_scale=self._thrust_scale, slew_act=self.slew_act, slew_actadr=self.slew_actadr,
            psi_adr=h.psi_adr, hydro_dof_adr=h.dof_adr, cur=h._cur, wind=h._wind, wind_on=h._wind_on, coef=h._coef,
            K=h.K, L=h.K_minus_I, geom_hull=self.geom_hull, geom_is_obstacle=self.geom_is_obstacle,
            hull_geoms=self._hull_geoms32, obstacle_geoms=self._obstacle_geoms32,
            obstacle_centre=self.obstacle_centre, obstacle_radius=self.obstacle_radius, fromto=self._fromto,
            qpos_adr=self.qpos_adr, dof_adr=self.dof_adr, az_qpos_adr=self.az_qpos_adr,
            thrust_actadr=self.thrust_actadr, berth=self._berth, contact=self.contact,
            contact_sensor=self.hull_contact_sensor, **o)
        self.control_dims = dict(model_addr=m._address, data_addr=d._address, frame_skip=self.frame_skip, n=n,
                                 nq=m.nq, nv=m.nv, na=m.na, nu=m.nu, ngeom=m.ngeom,
                                 nobst=len(self._obstacle_geoms32), hydro_forces=int(not self.uses_plugin),
                                 nsensordata=m.nsensordata)
        self.control_scalars = dict(contact_margin=self.contact_margin, control_dt=self.control_dt,
                                    slew_rate=float(self.slew_rate), hull_radius=self.hull_radius,
                                    sensor_range=self.sensor_range)
        self.set_state(np.arange(n), np.zeros((n, 6)))
        self.refresh()

    # ----------------------------------------------------------------- state
    def set_state(self, hulls, states) -> None:
        """Put hulls at rest states ``[x, y, ψ, u, v, r]`` (m, rad, body-frame m/s, rad/s).

        Thrust lags, azimuth angles and their references restart at zero. Only the
        given hulls' entries of qpos/qvel/act/ctrl (and the hydrodynamic memory) change.
        """
        hulls = np.atleast_1d(np.asarray(hulls, dtype=np.int64))
        states = np.ascontiguousarray(states, dtype=np.float64).reshape(len(hulls), 6)
        if hulls.size and not (hulls.min() >= -self.n and hulls.max() < self.n):  # numpy's rule; the kernel has no bounds check
            raise IndexError(f"hull indices must lie in [-{self.n}, {self.n - 1}], got {hulls.tolist()}")
        hulls = np.where(hulls < 0, hulls + self.n, hulls)
        d = self.data
        _kernels.set_states(hulls, states, d.qpos, d.qvel, d.qacc, d.qacc_warmstart, d.act, d.ctrl, self.qpos_adr,
                            self.dof_adr, self.az_qpos_adr, self.az_dof_adr, self.thrust_actadr, self.slew_actadr,
                            self.thrust_act, self.slew_act, self.contact)
        self.hydro.reset(hulls)

    def pose(self) -> np.ndarray:
        """(n, 3) world pose [x, y, ψ] (m, m, rad, ψ wrapped)."""
        p = self.data.qpos[self.qpos_adr].copy()
        p[:, 2] = wrap_angle(p[:, 2])
        return p

    def body_velocity(self) -> np.ndarray:
        """(n, 3) ν = [u, v, r] in the body frame (m/s, m/s, rad/s)."""
        d = self.data
        psi = d.qpos[self.qpos_adr[:, 2]]
        qv = d.qvel[self.dof_adr]
        c = np.array([math.cos(p) for p in psi])  # the C library's, as in set_state
        s = np.array([math.sin(p) for p in psi])
        return np.stack([c * qv[:, 0] + s * qv[:, 1], -s * qv[:, 0] + c * qv[:, 1], qv[:, 2]], axis=1)

    def thruster_state(self) -> np.ndarray:
        """(n, 5) actual [f1, f2, f3 (N), α1, α2 (rad)] after lag and slew."""
        out = np.empty((self.n, 5))
        out[:, :3] = self._act[self.thrust_actadr] * self._thrust_scale
        out[:, 3:] = self._qpos[self.az_qpos_adr]
        return out

    # ------------------------------------------------------------- actuation
    def command_actions(self, actions: np.ndarray, done: np.ndarray) -> np.ndarray:
        """Actuator controls for all hulls from clipped normalised actions (n, 5); ended hulls get zero.

        Thrust goes to the lagged thrust actuators (ctrl in kN). The azimuth angle
        becomes a rate command for the slew-limited reference: the rate that reaches
        the commanded angle at the end of the control step, clipped to ±slew rate.

        Returns the physical commands (n, 5). One compiled pass (``_kernels.apply_commands``).
        """
        commands = np.empty((self.n, 5))
        _kernels.apply_commands(actions, done, vessel.COMMAND_HIGH, vessel.COMMAND_LOW, self._ctrl, self._act,
                                self.thrust_act, self._thrust_scale, self.slew_act, self.slew_actadr,
                                self.control_dt, float(self.slew_rate), commands)
        return commands

    # -------------------------------------------------------------- stepping
    def step(self) -> None:
        """One control step: ``frame_skip`` physics substeps, then fresh kinematics/contacts.

        ``self.contact[i]`` is True if hull i touched an obstacle at any substep. Compiled
        (``_kernels.physics_step``) where available, else ``step_python``; the same calls in
        the same order, so the same trajectory to the bit (tests/envs/test_kernels.py).
        """
        if _kernels.STEP_AVAILABLE:
            _kernels.physics_step(*self._physics_args)
        else:
            self.step_python()

    def step_python(self) -> None:
        """Reference for ``step``: the substeps through the Python bindings and the hydrodynamics callback."""
        m, d = self.model, self.data
        step1, step2 = mujoco.mj_step1, mujoco.mj_step2
        # with the plugin, mj_step1 has added the forces already
        hydro = (lambda m, d: None) if self.uses_plugin else self.hydro.callback
        self.contact[:] = False
        # Hulls all farther than contact_margin from every obstacle (at the last observation)
        # cannot touch one within this control step: skip collision detection in its
        # substeps. With no contact possible the result is the same, only cheaper.
        far = bool(self._sensed["obstacle_distance"].min() > self.contact_margin)
        if far:
            m.opt.disableflags |= _DSBL_CONTACT
        try:
            for _ in range(self.frame_skip):
                step1(m, d)
                hydro(m, d)  # adds the callback-owned forces to qfrc_passive (Fossen terms, see hydrodynamics)
                step2(m, d)
                if d.ncon:
                    self._mark_contacts()
        finally:
            if far:
                m.opt.disableflags &= ~_DSBL_CONTACT
        self.refresh()

    def refresh(self) -> None:
        """Geom poses and contacts of the current state (no dynamics touched)."""
        m, d = self.model, self.data
        mujoco.mj_kinematics(m, d)
        mujoco.mj_collision(m, d)
        if d.ncon:
            self._mark_contacts()

    def _mark_contacts(self) -> None:
        g = self.data.contact.geom[: self.data.ncon]
        h1, h2 = self.geom_hull[g[:, 0]], self.geom_hull[g[:, 1]]
        o1, o2 = self.geom_is_obstacle[g[:, 0]], self.geom_is_obstacle[g[:, 1]]
        hit = np.concatenate([h1[o2 & (h1 >= 0)], h2[o1 & (h2 >= 0)]])
        self.contact[hit] = True

    # --------------------------------------------------------------- sensing
    def nearest_obstacle(self, hulls=None) -> tuple[np.ndarray, np.ndarray]:
        """Signed hull→obstacle distance d_o (m) and its nearest world point (n, 2).

        MuJoCo's ``mj_geomDistance`` on each obstacle that could be nearest
        (bounding-circle lower bound below the best found so far), nearest first.
        Beyond ``sensor_range`` the distance saturates and the point is NaN.
        """
        m, d = self.model, self.data
        if _kernels.AVAILABLE:
            hg = self._hull_geoms32 if hulls is None else self._hull_geoms32[np.atleast_1d(hulls)]
            dist = np.empty(len(hg))
            point = np.empty((len(hg), 2))
            _kernels.nearest_obstacles(m._address, d._address, hg, self._geom_xpos[hg, :2],
                                       self._obstacle_geoms32, self.obstacle_centre, self.obstacle_radius,
                                       self.hull_radius, self.sensor_range, dist, point, self._fromto)
            return dist, point
        return self.nearest_obstacle_python(hulls)

    def nearest_obstacle_python(self, hulls=None) -> tuple[np.ndarray, np.ndarray]:
        """Reference implementation of ``nearest_obstacle`` through the Python bindings."""
        m, d = self.model, self.data
        hulls = np.arange(self.n) if hulls is None else np.atleast_1d(hulls)
        centres = d.geom_xpos[self.hull_geom[hulls], :2]
        gap = np.linalg.norm(centres[:, None, :] - self.obstacle_centre[None], axis=2)
        lower = gap - self.obstacle_radius[None] - self.hull_radius
        order = np.argsort(lower, axis=1)
        dist = np.full(len(hulls), self.sensor_range)
        point = np.full((len(hulls), 2), np.nan)
        fromto = self._fromto
        obstacles = self.obstacle_geoms
        for row, h in enumerate(hulls):
            best = self.sensor_range
            lw = lower[row]
            hg = int(self.hull_geom[h])
            for k in order[row]:
                if lw[k] >= best:
                    break
                fromto[:] = 0.0
                dk = mujoco.mj_geomDistance(m, d, hg, int(obstacles[k]), best, fromto)
                if dk < best:
                    best = dk
                    point[row] = fromto[3:5]
            dist[row] = best
        return dist, point

    def observe(self) -> dict[str, np.ndarray]:
        """Everything the task and the observation need, per hull (arrays reused between calls)."""
        out = self._sensed
        if _kernels.AVAILABLE:
            _kernels.sense(*self._sense_args)
            return out
        d_o, p_o = self.nearest_obstacle_python()
        out["obstacle_distance"][:] = d_o
        out["obstacle_point"][:] = p_o
        out["thrusters"][:] = self.thruster_state()
        _kernels.observe(self._qpos, self._qvel, self.qpos_adr, self.dof_adr, self.berth_xy[0],
                         self.berth_xy[1], self.berth_heading, self.contact, d_o, p_o, out["obs"],
                         out["pose"], out["nu"], out["berth_distance"], out["speed"])
        return out

    # ------------------------------------------------------------- starting
    # The fastest start the simulation is built for: ``contact_margin`` (the contact skip in
    # ``step``) assumes speed |(u, v)| <= 10 m/s and |r| <= 1 rad/s, so a faster hull could pass
    # into an obstacle within one control step unseen. 10 m/s is also the observation bound of
    # u and v, and about 1.5 x Gunnerus' top speed (vessel.TOP_SPEED, 6.4 m/s).
    START_SPEED_LIMIT = 10.0  # m/s, |(u, v)|
    START_YAW_RATE_LIMIT = 1.0  # rad/s, |r|

    def sample_start(self, rng: np.random.Generator, hull: int, *, max_distance: float,
                     min_distance: float, clearance: float, max_surge: float,
                     max_sway: float, max_yaw_rate: float, max_tries: int = 10_000) -> np.ndarray:
        """A random start [x, y, ψ, u, v, r] for one hull, drawn only from ``rng``.

        Position area-uniform in the navigable water with ``min_distance`` ≤ d ≤
        ``max_distance`` from the berth, heading uniform, velocities uniform in the
        given ranges; accepted by the same test as a given start (``start_problem``),
        with MuJoCo's hull-to-obstacle distance at least ``clearance`` (and > 0).
        Leaves the hull placed at the start.
        """
        if not (math.hypot(max_surge, max_sway) <= self.START_SPEED_LIMIT
                and abs(max_yaw_rate) <= self.START_YAW_RATE_LIMIT):
            raise ValueError(f"start velocity ranges (max_surge {max_surge}, max_sway {max_sway} m/s, "
                             f"max_yaw_rate {max_yaw_rate} rad/s) exceed the start limits: |(u, v)| <= "
                             f"{self.START_SPEED_LIMIT} m/s, |r| <= {self.START_YAW_RATE_LIMIT} rad/s")
        for _ in range(max_tries):
            radius = math.sqrt(rng.uniform(min_distance**2, max_distance**2))
            angle = rng.uniform(-math.pi, math.pi)
            psi = rng.uniform(-math.pi, math.pi)
            u = rng.uniform(0.0, max_surge)
            v = rng.uniform(-max_sway, max_sway)
            r = rng.uniform(-max_yaw_rate, max_yaw_rate)
            x = self.berth_xy[0] + radius * math.cos(angle)
            y = self.berth_xy[1] + radius * math.sin(angle)
            start = np.array([x, y, psi, u, v, r])
            if self._start_fault(hull, start, clearance) is None:
                return start
        raise RuntimeError(f"no start found in {max_tries} draws: the harbour's water has no "
                           f"point {min_distance}-{max_distance} m from the berth with "
                           f"{clearance} m clearance")

    def _start_fault(self, hull: int, start, clearance: float) -> tuple[str, float] | None:
        """The first test ``start`` fails as (test, value), or None: cheap tests first, so the
        sampler's rejections cost little; places ``hull`` at the start if it gets to MuJoCo."""
        x, y, psi, u, v, r = (float(s) for s in start)
        if not all(map(math.isfinite, (x, y, psi, u, v, r))):
            return "finite", math.nan
        speed = math.hypot(u, v)
        if speed > self.START_SPEED_LIMIT:
            return "speed", speed
        if abs(r) > self.START_YAW_RATE_LIMIT:
            return "yaw_rate", r
        xmin, ymin, xmax, ymax = self.harbour.bounds
        if not (xmin <= x <= xmax and ymin <= y <= ymax):
            return "bounds", math.nan
        # Inside the water's outline; obstacles are MuJoCo's to judge (below).
        if not _kernels.inside_polygon(x, y, self._water):
            return "water", math.nan
        distance = self.start_clearance(hull, start)
        if not (distance >= clearance and distance > 0.0):
            return "clearance", distance
        return None

    def start_problem(self, hull: int, start, clearance: float = 0.0) -> str | None:
        """Why ``start`` [x, y, ψ, u, v, r] cannot begin an episode, or None if it can.

        A start is valid when it is finite; its speed |(u, v)| ≤ ``START_SPEED_LIMIT`` and
        |r| ≤ ``START_YAW_RATE_LIMIT``; (x, y) lies within the harbour's bounds and inside
        its water outline; and MuJoCo's distance from the hull to every obstacle is > 0 and
        ≥ ``clearance`` (m). ψ may be any finite angle. The same test accepts random starts
        (``sample_start``). Places ``hull`` at the start if the position tests pass.
        """
        fault = self._start_fault(hull, start, clearance)
        if fault is None:
            return None
        test, value = fault
        x, y, psi, u, v, r = (float(s) for s in start)
        h = self.harbour
        xmin, ymin, xmax, ymax = h.bounds
        where = (f"allowed: (x, y) in the water of harbour {h.name!r}, within x in [{xmin:g}, {xmax:g}] m, "
                 f"y in [{ymin:g}, {ymax:g}] m, outside every obstacle")
        if test == "finite":
            return f"must be finite, got {[x, y, psi, u, v, r]}"
        if test == "speed":
            return (f"has speed |(u, v)| = {value:.4g} m/s; allowed: at most {self.START_SPEED_LIMIT:g} m/s "
                    f"(the speed the simulation's contact checks are built for)")
        if test == "yaw_rate":
            return f"has yaw rate r = {value:.4g} rad/s; allowed: |r| <= {self.START_YAW_RATE_LIMIT:g} rad/s"
        if test == "bounds":
            return f"has (x, y) = ({x:.6g}, {y:.6g}) m outside the harbour's bounds; {where}"
        # Name the obstacle the position lies in (land, quay, pier...), if any.
        xy = np.array([[x, y]])
        on = [o for o, poly in zip(h.obstacles, h.obstacle_polygons)
              if geometry.point_in_polygon(xy, poly)[0]]
        if on:
            return f"is on land: (x, y) = ({x:.6g}, {y:.6g}) m lies inside {on[0].kind} {on[0].name!r}; {where}"
        if test == "water":
            return f"has (x, y) = ({x:.6g}, {y:.6g}) m outside the harbour's water outline; {where}"
        # The hull stands at the start (the MuJoCo test ran): name the obstacle nearest its nearest point.
        _, point = self.nearest_obstacle([hull])
        gaps = [float(geometry.boundary_distance(point, poly)[0]) for poly in h.obstacle_polygons]
        # No point beyond sensor_range (a clearance that large): no obstacle to name.
        name = "the nearest obstacle" if not np.all(np.isfinite(point)) else \
            "{0.kind} {0.name!r}".format(h.obstacles[int(np.argmin(gaps))])
        need = "> 0 m" if clearance <= 0.0 else f">= {clearance:g} m"
        if value <= 0.0:
            return (f"overlaps {name}: the hull at (x, y, psi) = ({x:.6g}, {y:.6g}, {psi:.4g}) "
                    f"reaches {-value:.2f} m into it (MuJoCo hull-to-obstacle distance {value:.2f} m); "
                    f"allowed: the hull clear of every obstacle, distance {need}")
        return (f"puts the hull {value:.2f} m from {name}; allowed: hull-to-obstacle "
                f"distance {need}")

    def start_clearance(self, hull: int, start) -> float:
        """Place ``hull`` at ``start`` and return its distance to the nearest obstacle (m)."""
        self.set_state([hull], np.asarray(start, dtype=np.float64)[None])
        mujoco.mj_kinematics(self.model, self.data)
        dist, _ = self.nearest_obstacle([hull])
        return float(dist[0])

    def __reduce_ex__(self, protocol):
        # The compiled kernels hold raw MjModel/MjData and array addresses: a copy would step the original.
        raise TypeError("a HarbourSimulation cannot be copied or pickled (its kernels hold raw MuJoCo and array "
                        "addresses); build a new one with the same arguments")

    def close(self) -> None:
        hydro, self.hydro = getattr(self, "hydro", None), None
        if hydro is not None:
            hydro.uninstall()
