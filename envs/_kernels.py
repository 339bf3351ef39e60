"""Compiled per-step kernels of the simulation (numba), for many hulls or one.

The nearest-obstacle query calls MuJoCo's own C ``mj_geomDistance`` through
ctypes from inside numba, so no Python runs per hull or per obstacle: the
Python loop cost ~18 µs a hull, this ~1-2 µs. The result is MuJoCo's
distance, exactly (tests compare it against ``mujoco.mj_geomDistance``).

``control_step`` does a whole control step the same way (the variant's gusts
and actuator faults, commands, the physics substeps with the hydrodynamic
forces between MuJoCo's C ``mj_step1``/``mj_step2``, sensing, task, the
sensor model), the same calls in the same order as the Python path, so the
same trajectory to the bit (tests/envs/test_kernels.py).
Functions that hold ctypes pointers are not cached by numba (compiled once per
process, ~1-2 s; caching would also miss edits to the task and hydrodynamics
kernels they inline, which live in other files).
"""

from __future__ import annotations

import ctypes
import glob
import math
import os

import mujoco
import numba
import numpy as np


def _load_mj(name, restype=None, argtypes=(ctypes.c_void_p, ctypes.c_void_p)):
    """ctypes handle to MuJoCo's C function ``name`` in the libmujoco that the bindings use, or None."""
    folder = os.path.dirname(mujoco.__file__)
    for path in sorted(glob.glob(os.path.join(folder, "libmujoco.so*"))) + sorted(
            glob.glob(os.path.join(folder, "libmujoco*.dylib"))):
        try:
            fn = getattr(ctypes.CDLL(path), name)
        except (OSError, AttributeError):
            continue
        fn.restype = restype
        fn.argtypes = list(argtypes)
        return fn
    return None


def _load_geom_distance():
    """``mj_geomDistance(m, d, geom1, geom2, distmax, fromto)``, or None."""
    return _load_mj("mj_geomDistance", ctypes.c_double, [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int,
                                                         ctypes.c_int, ctypes.c_double, ctypes.c_void_p])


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
def inside_polygon(x, y, poly):
    """``geometry.point_in_polygon`` for one point (x, y) and a (n, 2) C-contiguous polygon: the
    same even-odd test with the same arithmetic, so the same answer, without ~10 NumPy calls
    (the start sampler asks it once a draw)."""
    n = poly.shape[0]
    inside = False
    for k in range(n):
        x0, y0 = poly[k, 0], poly[k, 1]
        x1, y1 = poly[(k + 1) % n, 0], poly[(k + 1) % n, 1]
        if (y0 > y) != (y1 > y) and x < x0 + (y - y0) * (x1 - x0) / (y1 - y0):
            inside = not inside
    return inside


@numba.njit(cache=True, nogil=True)
def set_states(hulls, states, qpos, qvel, qacc, qacc_warmstart, act, ctrl, qpos_adr, dof_adr, az_qpos_adr,
               az_dof_adr, thrust_actadr, slew_actadr, thrust_act, slew_act, contact):
    """``HarbourSimulation.set_state`` for hulls (k,) at rest states (k, 6) [x, y, ψ, u, v, r]: the
    pose, the world-frame velocity (c u - s v, s u + c v, r with the C library's cos and sin), and
    zeros for the accelerations, the azimuth joints, thrust lags, references and controls."""
    for k in range(hulls.shape[0]):
        h = hulls[k]
        x, y, psi, u, v, r = states[k, 0], states[k, 1], states[k, 2], states[k, 3], states[k, 4], states[k, 5]
        c, s = math.cos(psi), math.sin(psi)
        qpos[qpos_adr[h, 0]], qpos[qpos_adr[h, 1]], qpos[qpos_adr[h, 2]] = x, y, psi
        qvel[dof_adr[h, 0]], qvel[dof_adr[h, 1]], qvel[dof_adr[h, 2]] = c * u - s * v, s * u + c * v, r
        for j in range(dof_adr.shape[1]):
            qacc[dof_adr[h, j]] = 0.0
            qacc_warmstart[dof_adr[h, j]] = 0.0
        for j in range(az_qpos_adr.shape[1]):
            qpos[az_qpos_adr[h, j]] = 0.0
        for j in range(az_dof_adr.shape[1]):
            qvel[az_dof_adr[h, j]] = 0.0
            qacc[az_dof_adr[h, j]] = 0.0
            qacc_warmstart[az_dof_adr[h, j]] = 0.0
        for j in range(thrust_actadr.shape[1]):
            act[thrust_actadr[h, j]] = 0.0
            ctrl[thrust_act[h, j]] = 0.0
        for j in range(slew_actadr.shape[1]):
            act[slew_actadr[h, j]] = 0.0
            ctrl[slew_act[h, j]] = 0.0
        contact[h] = False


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


# ------------------------------------------------------------ the whole control step, compiled
# Per substep, the Python path (``HarbourSimulation.step_python``) pays ~5 µs of binding and
# callback dispatch around ~5 µs of MuJoCo: mj_step1, mj_fwdActuation and the hydrodynamic
# forces, mj_step2, a look at ncon. ``control_step`` below runs the same calls in the same
# order from numba, calling MuJoCo's C functions with the raw mjModel*/mjData* pointers, and
# reads the few mjData/mjModel fields it needs (ncon, the contact array, opt.disableflags) at
# offsets taken from ``mujoco.introspect`` and checked against the bindings on a live model.
# Outside the bindings, a fatal MuJoCo error (mju_error) is not turned into a Python exception.
# MuJoCo only warns (d.warning) on a full arena (contacts, constraints; checked here) and bad
# accelerations, the failures these small models could meet; both paths then agree.

_SCALAR_CTYPES = {"int": ctypes.c_int, "mjtNum": ctypes.c_double, "mjtBool": ctypes.c_bool,
                  "mjtByte": ctypes.c_ubyte, "mjtSize": ctypes.c_int64, "size_t": ctypes.c_size_t,
                  "uintptr_t": ctypes.c_size_t, "uint64_t": ctypes.c_uint64, "float": ctypes.c_float,
                  "char": ctypes.c_char}


def _ctype(t, structs):
    """ctypes type of an introspect type (pointers opaque); KeyError for anything unknown."""
    kind = type(t).__name__
    if kind == "PointerType":
        return ctypes.c_void_p
    if kind == "ArrayType":
        count = 1
        for e in t.extents:
            count *= int(e)
        return _ctype(t.inner_type, structs) * count
    if kind == "AnonymousStructDecl":
        return _cstruct("anonymous", t.fields, structs)
    if kind == "ValueType":
        if t.name in _SCALAR_CTYPES:
            return _SCALAR_CTYPES[t.name]
        if t.name in structs:
            return _cstruct(t.name, structs[t.name].fields, structs)
    raise KeyError(f"no ctypes equivalent for {t!r}")


def _cstruct(name, fields, structs):
    for f in fields:
        if type(f).__name__ != "StructFieldDecl":
            raise KeyError(f"{name}: unsupported member {f!r}")
    return type(name, (ctypes.Structure,), {"_fields_": [(f.name, _ctype(f.type, structs)) for f in fields]})


def _struct_layout():
    """Byte offsets [ncon, contact, sizeof(mjContact), mjContact.geom, opt.disableflags] (int64), or None.

    Built from ``mujoco.introspect`` (the headers of the installed MuJoCo) and accepted only
    if it reads the same values as the bindings on a live model with contacts.
    """
    try:
        from mujoco.introspect import structs as _intro

        S = _intro.STRUCTS
        Data, Model, Contact = (_cstruct(k, S[k].fields, S) for k in ("mjData", "mjModel", "mjContact"))
        Option = _cstruct("mjOption", S["mjOption"].fields, S)
        off = np.array([Data.ncon.offset, Data.contact.offset, ctypes.sizeof(Contact), Contact.geom.offset,
                        Model.opt.offset + Option.disableflags.offset], dtype=np.int64)
        m = mujoco.MjModel.from_xml_string(
            '<mujoco><option timestep="0.0123"/><worldbody><geom type="box" size="1 1 1"/>'
            '<body><freejoint/><geom type="box" size="1 1 1" pos="0 0 1.5"/></body></worldbody></mujoco>')
        m.opt.disableflags = 1 << 9
        d = mujoco.MjData(m)
        d.time = 1.25
        mujoco.mj_forward(m, d)
        at = lambda ct, addr: ct.from_address(int(addr)).value  # noqa: E731
        ok = (d.ncon > 0 and at(ctypes.c_int, d._address + off[0]) == d.ncon
              and at(ctypes.c_double, d._address + Data.time.offset) == d.time
              and at(ctypes.c_void_p, d._address + Data.qpos.offset) == d.qpos.ctypes.data
              and at(ctypes.c_void_p, d._address + off[1]) + off[3] == d.contact.geom.ctypes.data
              and d.contact.geom.strides == (int(off[2]), 4)
              and at(ctypes.c_int, m._address + off[4]) == m.opt.disableflags
              and at(ctypes.c_double, m._address + Model.opt.offset + Option.timestep.offset) == m.opt.timestep
              and at(ctypes.c_int64, m._address + Model.nq.offset) == m.nq)
        return off if ok else None
    except Exception:  # any mismatch: the Python path stays in use
        return None


LAYOUT = _struct_layout() if AVAILABLE else None
_mj = {k: _load_mj(k) for k in ("mj_step1", "mj_step2", "mj_fwdActuation", "mj_kinematics", "mj_collision")}
_mj.update({k: _load_mj(k, None, [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int])
            for k in ("mj_getState", "mj_setState")})
STEP_AVAILABLE = LAYOUT is not None and all(fn is not None for fn in _mj.values())

if STEP_AVAILABLE:
    from numba import types as _nbtypes
    from numba.extending import intrinsic as _intrinsic

    from . import sensors as _sensors
    from . import task as _task
    from . import weather as _weather
    from .hydrodynamics import _hull_forces, wind_speeds_to_state

    @_intrinsic
    def _load_i32(typingctx, addr):
        """The int32 at byte address ``addr``."""
        def codegen(context, builder, sig, args):
            return builder.load(builder.inttoptr(args[0], context.get_value_type(_nbtypes.int32).as_pointer()))
        return _nbtypes.int32(addr), codegen

    @_intrinsic
    def _load_i64(typingctx, addr):
        """The int64 at byte address ``addr`` (a pointer field)."""
        def codegen(context, builder, sig, args):
            return builder.load(builder.inttoptr(args[0], context.get_value_type(_nbtypes.int64).as_pointer()))
        return _nbtypes.int64(addr), codegen

    @_intrinsic
    def _store_i32(typingctx, addr, value):
        """Write int32 ``value`` at byte address ``addr``."""
        def codegen(context, builder, sig, args):
            v = context.cast(builder, args[1], sig.args[1], _nbtypes.int32)
            builder.store(v, builder.inttoptr(args[0], context.get_value_type(_nbtypes.int32).as_pointer()))
            return context.get_dummy_value()
        return _nbtypes.void(addr, value), codegen

    _step1, _step2, _fwd_actuation, _kinematics, _collision, _get_state, _set_state = (
        _mj[k] for k in ("mj_step1", "mj_step2", "mj_fwdActuation", "mj_kinematics", "mj_collision", "mj_getState",
                         "mj_setState"))
    _DSBL_CONTACT = int(mujoco.mjtDisableBit.mjDSBL_CONTACT)

    @numba.njit(cache=False, nogil=True)
    def _mark_contacts(data_addr, layout, geom_hull, geom_is_obstacle, contact):
        """contact[h] = True for every hull h touching an obstacle in d->contact (``HarbourSimulation._mark_contacts``)."""
        ncon = _load_i32(data_addr + layout[0])
        if ncon == 0:
            return
        base = _load_i64(data_addr + layout[1]) + layout[3]
        for c in range(ncon):
            g1 = _load_i32(base + c * layout[2])
            g2 = _load_i32(base + c * layout[2] + 4)
            h1, h2 = geom_hull[g1], geom_hull[g2]
            if geom_is_obstacle[g2] and h1 >= 0:
                contact[h1] = True
            if geom_is_obstacle[g1] and h2 >= 0:
                contact[h2] = True

    @numba.njit(cache=False, nogil=True)
    def _far(obstacle_distance, contact_margin):
        """Every hull farther than ``contact_margin`` from the obstacles at the last observation:
        none can touch one within the control step, so its substeps may skip contacts."""
        for i in range(obstacle_distance.shape[0]):
            if not obstacle_distance[i] > contact_margin:
                return False
        return True

    @numba.njit(cache=False, nogil=True)
    def _switch_contacts(model_addr, layout, on):
        """Contacts on or off in the model (opt.disableflags' mjDSBL_CONTACT)."""
        flags = model_addr + layout[4]
        _store_i32(flags, (_load_i32(flags) & ~_DSBL_CONTACT) if on else (_load_i32(flags) | _DSBL_CONTACT))

    @numba.njit(cache=False, nogil=True)
    def physics_step(model_addr, data_addr, layout, frame_skip, contact_margin, forces, qpos, qvel, qfrc_actuator,
                     qfrc_applied, qfrc_passive, psi_adr, dof_adr, cur, wind, wind_on, coef, K, L, geom_hull,
                     geom_is_obstacle, obstacle_distance, contact):
        """``frame_skip`` substeps (mj_step1, mj_fwdActuation, hydrodynamic forces, mj_step2), then
        mj_kinematics + mj_collision: ``HarbourSimulation.step_python``, call for call.

        ``forces`` False: the model's ``dockbench.hydrodynamics`` plugin instances add the forces
        inside mj_step1 (the same operations, ``envs.plugin``), so the substep is mj_step1, mj_step2.
        Contacts are skipped in the substeps (opt.disableflags) when every hull was farther than
        ``contact_margin`` from all obstacles at the last observation; ``contact`` marks hulls that
        touched an obstacle in any substep or the refreshed state.
        """
        contact[:] = False
        far = _far(obstacle_distance, contact_margin)
        if far:
            _switch_contacts(model_addr, layout, False)
        for _ in range(frame_skip):
            _step1(model_addr, data_addr)
            if forces:
                _fwd_actuation(model_addr, data_addr)  # qfrc_actuator of the current state (as the callback)
                _hull_forces(qpos, qvel, qfrc_actuator, qfrc_applied, qfrc_passive, psi_adr, dof_adr, cur, wind,
                             wind_on, coef, K, L)
            _step2(model_addr, data_addr)
            _mark_contacts(data_addr, layout, geom_hull, geom_is_obstacle, contact)
        if far:
            _switch_contacts(model_addr, layout, True)
        _kinematics(model_addr, data_addr)
        _collision(model_addr, data_addr)
        _mark_contacts(data_addr, layout, geom_hull, geom_is_obstacle, contact)

    @_intrinsic
    def _pointer(typingctx, addr, dtype):
        """Byte address ``addr`` as a typed pointer to ``dtype`` (a numpy scalar class), for numba.carray."""
        ptr = _nbtypes.CPointer(dtype.instance_type)

        def codegen(context, builder, sig, args):
            return builder.inttoptr(args[0], context.get_value_type(ptr))
        return ptr(addr, dtype), codegen

    @numba.njit(cache=False, nogil=True)
    def control_step(refs, dims, scalars, actions):
        """One control step of n hulls, call for call the Python path of ``DockingEpisodes.step``:
        commands, ``physics_step``, sensing, step counters, task (reward, outcome), episode ends.

        The arrays come by data address (``refs``, in ``CONTROL_ARRAYS`` order, checked by
        ``control_refs``): numba's dispatch costs ~0.1 µs per array argument and there are ~50.
        """
        _control(refs, dims, scalars, actions, 0, np.empty((0, 0)))

    @numba.njit(cache=False, nogil=True)
    def _control(refs, dims, scalars, actions, phase, substeps):
        """``control_step`` whole (``phase`` 0), or split around its substeps for a caller that
        steps the physics itself (``batch_begin``, ``batch_end``): phase 1 runs what comes
        before the substeps, phase 2 what comes after, from ``substeps``: the sensordata after
        each substep (frame_skip, nsensordata), whose contact sensors mark the hulls that touched."""
        model_addr, data_addr, frame_skip, max_steps = dims[0], dims[1], dims[2], dims[3]
        n, nq, nv, na, nu, ngeom, nobst, nparam = dims[4], dims[5], dims[6], dims[7], dims[8], dims[9], dims[10], \
            dims[11]
        forces = dims[12] != 0
        contact_margin, control_dt, slew_rate, hull_radius, sensor_range = (scalars[0], scalars[1], scalars[2],
                                                                            scalars[3], scalars[4])
        f8, i8, i4, b1, i1 = np.float64, np.int64, np.int32, np.bool_, np.int8
        C = numba.carray
        qpos, qvel = C(_pointer(refs[0], f8), nq), C(_pointer(refs[1], f8), nv)
        act, ctrl = C(_pointer(refs[2], f8), na), C(_pointer(refs[3], f8), nu)
        qfrc_actuator, qfrc_applied = C(_pointer(refs[4], f8), nv), C(_pointer(refs[5], f8), nv)
        qfrc_passive, geom_xpos = C(_pointer(refs[6], f8), nv), C(_pointer(refs[7], f8), (ngeom, 3))
        layout = C(_pointer(refs[8], i8), 5)
        command_high, command_low = C(_pointer(refs[9], f8), 5), C(_pointer(refs[10], f8), 5)
        thrust_act, thrust_scale = C(_pointer(refs[11], i8), (n, 3)), C(_pointer(refs[12], f8), (n, 3))
        slew_act, slew_actadr = C(_pointer(refs[13], i8), (n, 2)), C(_pointer(refs[14], i4), (n, 2))
        psi_adr, hydro_dof_adr = C(_pointer(refs[15], i8), n), C(_pointer(refs[16], i8), (n, 3))
        cur, wind = C(_pointer(refs[17], f8), (n, 2)), C(_pointer(refs[18], f8), (n, 2))
        wind_on, coef = C(_pointer(refs[19], b1), n), C(_pointer(refs[20], f8), 15)
        K, L = C(_pointer(refs[21], f8), (3, 3)), C(_pointer(refs[22], f8), (3, 3))
        geom_hull, geom_is_obstacle = C(_pointer(refs[23], i8), ngeom), C(_pointer(refs[24], b1), ngeom)
        hull_geoms, obstacle_geoms = C(_pointer(refs[25], i4), n), C(_pointer(refs[26], i4), nobst)
        obstacle_centre, obstacle_radius = C(_pointer(refs[27], f8), (nobst, 2)), C(_pointer(refs[28], f8), nobst)
        fromto, qpos_adr = C(_pointer(refs[29], f8), 6), C(_pointer(refs[30], i4), (n, 3))
        dof_adr, az_qpos_adr = C(_pointer(refs[31], i4), (n, 3)), C(_pointer(refs[32], i4), (n, 2))
        thrust_actadr, berth = C(_pointer(refs[33], i4), (n, 3)), C(_pointer(refs[34], f8), 3)
        contact, d_o = C(_pointer(refs[35], b1), n), C(_pointer(refs[36], f8), n)
        p_o, obs = C(_pointer(refs[37], f8), (n, 2)), C(_pointer(refs[38], f8), (n, 9))
        pose, nu_ = C(_pointer(refs[39], f8), (n, 3)), C(_pointer(refs[40], f8), (n, 3))
        berth_distance, speed = C(_pointer(refs[41], f8), n), C(_pointer(refs[42], f8), n)
        thrusters = C(_pointer(refs[43], f8), (n, 5))
        task_params, bounds = C(_pointer(refs[44], f8), nparam), C(_pointer(refs[45], f8), 4)
        steps, prev_d, done = C(_pointer(refs[46], i8), n), C(_pointer(refs[47], f8), n), C(_pointer(refs[48], b1), n)
        commands, terms = C(_pointer(refs[49], f8), (n, 5)), C(_pointer(refs[50], f8), (n, 7))
        outcome, left_area = C(_pointer(refs[51], i1), n), C(_pointer(refs[52], b1), n)
        terminated, truncated = C(_pointer(refs[53], b1), n), C(_pointer(refs[54], b1), n)
        reward = C(_pointer(refs[55], f8), n)

        # The variant's per-step parts, where it has them (``dims`` flags; absent parts have
        # empty arrays): gusts and faults before the physics, the sensor model after the task,
        # each the compiled form of what ``DockingEpisodes.step_python`` runs in Python, in its order.
        gusts, fault, sensed = dims[13] != 0, dims[14], dims[15] != 0
        acts = C(_pointer(refs[65], f8), (n, 5))
        if phase != 2:
            if gusts:  # EpisodeWeather.before_step: the gusting wind of this step, to both physics paths
                wind_speed = C(_pointer(refs[58], f8), n)
                _weather.gust_kernel(C(_pointer(refs[56], f8), (n, 2)), C(_pointer(refs[57], f8), (n, dims[16])),
                                     steps, wind_speed)
                # Gusts on a drawn mean wind are finite and >= 0, so the speeds are always taken.
                wind_speeds_to_state(wind_speed, C(_pointer(refs[59], f8), (n, 2)), C(_pointer(refs[60], f8), (n, 2)),
                                     wind, wind_on, C(_pointer(refs[61], f8), dims[17]),
                                     C(_pointer(refs[62], i8), dims[18]), cur)
            # The step's own copy of the actions (the caller's stay as given), with ActuatorFaults.apply.
            for i in range(n):
                for j in range(5):
                    acts[i, j] = actions[i, j]
            if fault != 0:
                side, angle = C(_pointer(refs[63], i8), n), C(_pointer(refs[64], f8), n)
                half, angle_scale = scalars[5], scalars[6]
                for i in range(n):
                    if fault == 1:  # half thrust: np.clip of the faulty pod's thrust action
                        a = acts[i, side[i]]
                        acts[i, side[i]] = -half if a < -half else (half if a > half else a)
                    else:  # stuck: the pod's angle action is its stuck angle
                        acts[i, 3 + side[i]] = angle[i] / angle_scale
            apply_commands(acts, done, command_high, command_low, ctrl, act, thrust_act, thrust_scale, slew_act,
                           slew_actadr, control_dt, slew_rate, commands)
        if phase == 1:
            return
        if phase == 0:
            physics_step(model_addr, data_addr, layout, frame_skip, contact_margin, forces, qpos, qvel,
                         qfrc_actuator, qfrc_applied, qfrc_passive, psi_adr, hydro_dof_adr, cur, wind, wind_on, coef,
                         K, L, geom_hull, geom_is_obstacle, d_o, contact)
        else:  # physics_step's marks and refresh, after substeps stepped elsewhere
            sensor = C(_pointer(refs[74], i8), n)
            for i in range(n):
                contact[i] = False
                for k in range(substeps.shape[0]):
                    if substeps[k, sensor[i]] > 0.0:
                        contact[i] = True
            _kinematics(model_addr, data_addr)
            _collision(model_addr, data_addr)
            _mark_contacts(data_addr, layout, geom_hull, geom_is_obstacle, contact)
        for i in range(n):
            steps[i] += 1
        sense(model_addr, data_addr, hull_geoms, geom_xpos, obstacle_geoms, obstacle_centre, obstacle_radius,
              hull_radius, sensor_range, fromto, qpos, qvel, act, qpos_adr, dof_adr, az_qpos_adr, thrust_actadr,
              thrust_scale, berth, contact, d_o, p_o, obs, pose, nu_, berth_distance, speed, thrusters)
        _task.step_kernel(task_params, bounds, max_steps, steps, prev_d, berth_distance, obs[:, 2], speed, d_o,
                          acts, contact, pose, terms, outcome, left_area, terminated, truncated, reward)
        for i in range(n):
            prev_d[i] = berth_distance[i]
            done[i] = done[i] or terminated[i] or truncated[i]
        if sensed:  # ObservationModel.step: noise, delay; the pools it used up are refilled in Python
            pool, ring = dims[19], dims[23]
            empty = C(_pointer(refs[73], i8), 1)
            empty[0] = _sensors.step_kernel(
                dims[21] != 0, dims[22] != 0, C(_pointer(refs[66], f8), (n, pool, 6)), C(_pointer(refs[67], i8), n),
                np.arange(n), C(_pointer(refs[68], f8), (n, 6)), pose, nu_, obs, C(_pointer(refs[69], f8), n), berth,
                C(_pointer(refs[70], f8), (n, 9)), C(_pointer(refs[71], f8), (n, ring, 9)), steps, dims[20],
                C(_pointer(refs[72], f8), (n, 9)))

    @numba.njit(cache=False, nogil=True)
    def control_steps(refs, dims, scalars, actions, first_row, models, copies):
        """``control_step`` of several models in one call, each on its rows of ``actions``, and
        its results copied into the rows of arrays that hold every model's hulls.

        ``refs``, ``dims``, ``scalars``: one row per model (``control_refs``); ``first_row[k]``:
        model k's first row in ``actions`` and the destinations; ``models``: which to step,
        in this order. ``copies`` rows are (``CONTROL_ARRAYS`` index of the source, destination
        address, bytes per hull): the destinations are C-contiguous with one row per hull.
        A batched env's thread makes one call a step, not one per model, so the Python between
        the models' steps (which holds the GIL and so does not run in parallel) is gone.
        """
        for k in models:
            n, r0 = dims[k, 4], first_row[k]
            control_step(refs[k], dims[k], scalars[k], actions[r0:r0 + n])
            _copy_rows(refs[k], n, r0, copies)

    @numba.njit(cache=False, nogil=True)
    def _copy_rows(refs, n, r0, copies):
        """A model's results into rows r0 … r0 + n of the destinations of ``copies`` (``control_steps``)."""
        for j in range(copies.shape[0]):
            row = copies[j, 2]
            src = numba.carray(_pointer(refs[copies[j, 0]], np.uint8), n * row)
            dst = numba.carray(_pointer(copies[j, 1] + r0 * row, np.uint8), n * row)
            dst[:] = src

    @numba.njit(cache=False, nogil=True)
    def batch_begin(refs, dims, scalars, actions, first_row, models, rows, spec):
        """The first half of ``control_steps`` for models whose substeps ``mujoco.batch`` runs:
        per model k, what comes before the substeps (``_control`` phase 1), contacts disabled
        in its model where ``physics_step`` would disable them, and its MjData's state
        (mjtState ``spec``) copied to address ``rows[k]``, a row of the batch's state."""
        for k in models:
            n, r0 = dims[k, 4], first_row[k]
            _control(refs[k], dims[k], scalars[k], actions[r0:r0 + n], 1, np.empty((0, 0)))
            model_addr, data_addr, layout = dims[k, 0], dims[k, 1], numba.carray(_pointer(refs[k, 8], np.int64), 5)
            if _far(numba.carray(_pointer(refs[k, 36], np.float64), n), scalars[k, 0]):
                _switch_contacts(model_addr, layout, False)
            _get_state(model_addr, data_addr, rows[k], spec)

    @numba.njit(cache=False, nogil=True)
    def batch_end(refs, dims, scalars, first_row, models, rows, spec, recorded, copies):
        """The second half: per model k, its state back from ``rows[k]``, its contacts enabled again,
        the rest of the step (``_control`` phase 2) from the sensordata after each substep
        (address ``recorded[k]``: frame_skip rows of nsensordata), and its results copied."""
        for k in models:
            n, r0 = dims[k, 4], first_row[k]
            model_addr, data_addr, layout = dims[k, 0], dims[k, 1], numba.carray(_pointer(refs[k, 8], np.int64), 5)
            # The last observation's distances still (phase 2 renews them): the same decision as batch_begin's.
            if _far(numba.carray(_pointer(refs[k, 36], np.float64), n), scalars[k, 0]):
                _switch_contacts(model_addr, layout, True)
            _set_state(model_addr, data_addr, rows[k], spec)
            block = numba.carray(_pointer(recorded[k], np.float64), (dims[k, 2], dims[k, 24]))
            _control(refs[k], dims[k], scalars[k], np.empty((0, 5)), 2, block)
            _copy_rows(refs[k], n, r0, copies)


# (name, dtype, shape) of each array of ``control_step``, in its ``refs`` order; shapes name
# the entries of its ``dims``: hulls n, model sizes nq, nv, na, nu, ngeom, obstacles nobst,
# task parameters nparam.
CONTROL_ARRAYS = (
    ("qpos", "f8", ("nq",)), ("qvel", "f8", ("nv",)), ("act", "f8", ("na",)), ("ctrl", "f8", ("nu",)),
    ("qfrc_actuator", "f8", ("nv",)), ("qfrc_applied", "f8", ("nv",)), ("qfrc_passive", "f8", ("nv",)),
    ("geom_xpos", "f8", ("ngeom", 3)), ("layout", "i8", (5,)), ("command_high", "f8", (5,)),
    ("command_low", "f8", (5,)), ("thrust_act", "i8", ("n", 3)), ("thrust_scale", "f8", ("n", 3)),
    ("slew_act", "i8", ("n", 2)), ("slew_actadr", "i4", ("n", 2)), ("psi_adr", "i8", ("n",)),
    ("hydro_dof_adr", "i8", ("n", 3)), ("cur", "f8", ("n", 2)), ("wind", "f8", ("n", 2)), ("wind_on", "b1", ("n",)),
    ("coef", "f8", (15,)), ("K", "f8", (3, 3)), ("L", "f8", (3, 3)), ("geom_hull", "i8", ("ngeom",)),
    ("geom_is_obstacle", "b1", ("ngeom",)), ("hull_geoms", "i4", ("n",)), ("obstacle_geoms", "i4", ("nobst",)),
    ("obstacle_centre", "f8", ("nobst", 2)), ("obstacle_radius", "f8", ("nobst",)), ("fromto", "f8", (6,)),
    ("qpos_adr", "i4", ("n", 3)), ("dof_adr", "i4", ("n", 3)), ("az_qpos_adr", "i4", ("n", 2)),
    ("thrust_actadr", "i4", ("n", 3)), ("berth", "f8", (3,)), ("contact", "b1", ("n",)),
    ("obstacle_distance", "f8", ("n",)), ("obstacle_point", "f8", ("n", 2)), ("obs", "f8", ("n", 9)),
    ("pose", "f8", ("n", 3)), ("nu", "f8", ("n", 3)), ("berth_distance", "f8", ("n",)), ("speed", "f8", ("n",)),
    ("thrusters", "f8", ("n", 5)), ("task_params", "f8", ("nparam",)), ("bounds", "f8", (4,)),
    ("steps", "i8", ("n",)), ("prev_distance", "f8", ("n",)), ("done", "b1", ("n",)), ("commands", "f8", ("n", 5)),
    ("terms", "f8", ("n", 7)), ("outcome", "i1", ("n",)), ("left_area", "b1", ("n",)),
    ("terminated", "b1", ("n",)), ("truncated", "b1", ("n",)), ("reward", "f8", ("n",)),
    # the variant's parts (``hook_arrays``): gusts, faults, sensor model
    ("gust_mean", "f8", ("n", 2)), ("gust", "f8", ("n", "gust_steps")), ("wind_speed", "f8", ("n",)),
    ("wind_table", "f8", ("n", 2)), ("wind_unit", "f8", ("n", 2)), ("plugin_state", "f8", ("nstate",)),
    ("plugin_adr", "i8", ("nadr",)), ("fault_side", "i8", ("n",)), ("fault_angle", "f8", ("n",)),
    ("step_actions", "f8", ("n", 5)), ("noise_pool", "f8", ("n", "pool", 6)), ("noise_used", "i8", ("n",)),
    ("noise", "f8", ("n", 6)), ("heading_bias", "f8", ("n",)), ("measured", "f8", ("n", 9)),
    ("delay_ring", "f8", ("n", "ring", 9)), ("agent_obs", "f8", ("n", 9)), ("pools_empty", "i8", (1,)),
    # each hull's contact sensor in sensordata (the "batch" physics), -1 without
    ("contact_sensor", "i8", ("n",)))
CONTROL_DIMS = ("model_addr", "data_addr", "frame_skip", "max_steps", "n", "nq", "nv", "na", "nu", "ngeom", "nobst",
                "nparam", "hydro_forces", "gusts", "fault", "sensed", "gust_steps", "nstate", "nadr", "pool", "delay",
                "noisy", "measure", "ring", "nsensordata")
CONTROL_SCALARS = ("contact_margin", "control_dt", "slew_rate", "hull_radius", "sensor_range", "half_thrust",
                   "fault_angle_scale")
FAULT_CODES = {"none": 0, "half_thrust": 1, "stuck": 2}  # the ``fault`` entry of ``dims``


def hook_arrays(n: int, obs: np.ndarray, weather=None, faults=None, sensors=None) -> tuple[dict, dict, dict]:
    """(arrays, dims, scalars) of ``control_step`` for a variant's per-step parts: ``weather``
    (``EpisodeWeather``: its gusts), ``faults`` (``ActuatorFaults``), ``sensors``
    (``ObservationModel``), each None where the variant has none, and then given empty arrays.
    ``obs``: the sensed observation, which the agent sees where there is no sensor model."""
    f8 = lambda *shape: np.zeros(shape)  # noqa: E731
    i8 = lambda *shape: np.zeros(shape, dtype=np.int64)  # noqa: E731
    arrays = dict(gust_mean=f8(n, 2), gust=f8(n, 0), wind_speed=f8(n), wind_table=f8(n, 2), wind_unit=f8(n, 2),
                  plugin_state=f8(0), plugin_adr=i8(0), fault_side=i8(n), fault_angle=f8(n),
                  step_actions=f8(n, 5), noise_pool=f8(n, 0, 6), noise_used=i8(n), noise=f8(n, 6),
                  heading_bias=f8(n), measured=f8(n, 9), delay_ring=f8(n, 1, 9), agent_obs=obs, pools_empty=i8(1))
    dims = dict(gusts=0, fault=0, sensed=0, gust_steps=0, nstate=0, nadr=0, pool=0, delay=0, noisy=0, measure=0)
    scalars = dict(half_thrust=0.0, fault_angle_scale=1.0)
    if weather is not None and weather.gusts:
        arrays.update(weather.kernel_arrays())
        dims.update(gusts=1, gust_steps=arrays["gust"].shape[1], nstate=arrays["plugin_state"].size,
                    nadr=arrays["plugin_adr"].size)
    if faults is not None:
        arrays.update(faults.kernel_arrays())
        dims.update(fault=FAULT_CODES[faults.fault])
        scalars.update(faults.kernel_scalars())
    if sensors is not None:
        arrays.update(sensors.kernel_arrays())
        dims.update(sensed=1, pool=arrays["noise_pool"].shape[1], delay=sensors.delay, noisy=int(sensors.noisy),
                    measure=int(sensors.measures))
    dims["ring"] = arrays["delay_ring"].shape[1]
    return arrays, dims, scalars


def control_refs(arrays: dict, dims: dict, scalars: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(refs, dims, scalars) for ``control_step``: data addresses of ``arrays`` (by ``CONTROL_ARRAYS``
    name), each checked for dtype, shape and C order. The caller must keep the arrays alive and
    update them only in place (the kernel writes where they were)."""
    refs = np.empty(len(CONTROL_ARRAYS), dtype=np.int64)
    for k, (name, dtype, shape) in enumerate(CONTROL_ARRAYS):
        a = arrays[name]
        want = tuple(dims[x] if isinstance(x, str) else x for x in shape)
        if not (isinstance(a, np.ndarray) and a.dtype == np.dtype(dtype) and a.shape == want
                and a.flags.c_contiguous):
            raise ValueError(f"control_step array {name!r} must be C-contiguous {np.dtype(dtype)} of shape {want}, "
                             f"got {getattr(a, 'dtype', type(a))} {getattr(a, 'shape', '')}")
        refs[k] = a.ctypes.data
    return (refs, np.array([dims[k] for k in CONTROL_DIMS], dtype=np.int64),
            np.array([scalars[k] for k in CONTROL_SCALARS], dtype=np.float64))
