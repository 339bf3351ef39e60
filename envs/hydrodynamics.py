"""Hydrodynamics of the 3-DOF hull: pure force functions and the MuJoCo callback that applies them.

Model (Fossen, Handbook of Marine Craft Hydrodynamics and Motion Control,
2011 ch. 6-7; 2021 §10.1 wind, §10.3 current), body frame ν = [u, v, r]:

    M_RB ν̇ + C_RB(ν)ν + M_A ν̇_r + C_A(ν_r)ν_r + D(ν_r)ν_r = τ_thrust + τ_wind,
    η̇ = R(ψ)ν,   ν_r = ν - ν_c,   ν_c = [R(ψ)ᵀV_c, 0],   ν̇_c = [r v_c, -r u_c, 0]

(constant irrotational current V_c in the world frame: its body-frame
components rotate, hence ν̇_c ≠ 0). Frames: body x forward, y to port, z up.
The 180° rotation about x from Fossen's frame flips v, r, Y and N together, so
M_A, C_A and D keep Fossen's coefficients and formulas unchanged (see
``vessel``).

Who owns which term in the MuJoCo model (``models/xml/vessel.xml``):

* MuJoCo owns M_RB and C_RB(ν)ν (the hull is a rigid body on world-frame
  slides x, y and hinge yaw); they are never added here.
* Armature owns the isotropic part of M_A: a = max(-X_u̇, -Y_v̇) on both slides
  and -N_ṙ on yaw. Isotropic armature on world slides is rotation invariant:
  a·Ẍ_world equals, in the body frame, diag(a, a)(ν̇_r + S(r)ν_r), i.e. the
  isotropic mass *with* its Coriolis share [-a v_r r, a u_r r] (and, V_c being
  constant, with the current already accounted for). The yaw armature has no
  Coriolis share in 3 DOF (A66 never enters C_A(ν)ν).
* This module's ``mjcb_passive`` callback owns the rest, added to
  ``qfrc_passive`` every physics step: the anisotropic remainder
  ΔM = M_A - diag(a, a, A_yaw) times ν̇_r, its Coriolis share, D(ν_r)ν_r,
  the current (through ν_r and ν̇_c) and wind. With d11 = A11 - a,
  d22 = A22 - a, d26 = A26 the remainder's velocity terms are
  ΔM(-S(r)ν_r) + ΔC(ν_r)ν_r = [(d11-d22) r v_r - d26 r², (d11-d22) u_r r, (d22-d11) u_r v_r].

The remainder's acceleration term is solved exactly, not lagged: with F the
hull's other generalized forces (actuators via ``mj_fwdActuation`` called in
the callback, qfrc_applied, MuJoCo's own passive forces) and f_v the velocity
terms above, MuJoCo's hull block M_mj = diag(m+a, m+a, I_z+A_yaw) satisfies
M_mj w = TᵀF + F_cb, with w = Tᵀq̈ (q̈ in body axes, T = blockdiag(R(ψ), 1));
requiring (M_mj + ΔM) w = TᵀF + f_v gives F_cb = K f_v + (K - I) TᵀF with the
constant K = M_mj (M_RB + M_A)⁻¹ (MuJoCo's bias force on the hull dofs is
zero: the subtree's COM is on the yaw axis and gravity is off; checked at
construction).
This is Fossen's equation to round-off at every state, has no history (a
state fully determines the next step; reset needs no memory), and costs one
3x3 product. Not included in F: contact (constraint) forces, unknown when the
callback runs, and ``xfrc_applied``: during a contact the remainder reacts
as if the contact force were absent (the hull then has mass 819 t instead of
490 t in surge for the contact impulse only). A lagged-qacc scheme
(F_cb = -ΔM q̈_prev) would also be stable here (surge iteration factor 0.40,
sway-yaw |λ| = 0.06) but lags a step on every thrust change and depends on
the call history.

Four ways to apply it (same arithmetic, same trajectories, tested):

* the MuJoCo engine plugin ``dockbench.hydrodynamics`` (``envs/plugin.py``,
  C source ``envs/_plugin/hydrodynamics.c``): declared in a model (one instance
  per hull, ``compose.build_scene(hydrodynamics_plugin=True)``,
  ``models/xml/scene.xml``), it adds these forces inside every ``mj_step``, in
  any MuJoCo program; the envs use it where it is built. It does the kernel's
  operations in its order and builds K with ``mass_inverse``'s, so it steps a
  hull to the same bits. F's actuator share it sums itself, as
  ``mj_fwdActuation`` does, for a hull whose actuators are all fixed gains on
  one activation through joints or sites (Gunnerus' are); otherwise it calls
  ``mj_fwdActuation`` once per step for the model, as the other paths do.

* the envs' compiled control step (``_kernels.physics_step``, see
  ``simulation``): calls ``_hull_forces`` (the N-hull kernel below) between
  MuJoCo's C ``mj_step1`` and ``mj_step2`` from numba, after
  ``mj_fwdActuation``, exactly as ``callback`` does. It holds this applier's
  ``_cur``, ``_wind``, ``_wind_on`` and ``_coef`` arrays, so
  ``set_disturbance`` updates them in place.

* ``applier.step(data, nstep)``: ``mj_step1``, add the forces to
  ``qfrc_passive``, ``mj_step2`` (identical to ``mj_step`` for Euler/implicit
  integrators). No global state at all; this is what the envs should use.
* ``applier.install()`` / ``install(model, prefixes, data=d)``: register in a
  process-global ``mjcb_passive`` registry, then step with plain ``mj_step``
  (viewers, dm_control physics). MuJoCo's callbacks are process-global, so one
  dispatcher is installed for all models: it looks the model up by address and
  runs that model's applier on the bound MjData (``bind(data)``); other models
  are left alone, so several envs in one process do not disturb each other.
  The dispatcher is a ctypes function pointer, not a Python callable: with a
  Python callable set, every later model compilation in the process fails
  ("engine error: Python exception raised", measured with mujoco 4.0.1: the
  bindings cannot wrap the temporary model mj_setConst steps). An unbound
  MjData of a registered model gets no hydrodynamics and a RuntimeWarning.
  ``uninstall()`` (or leaving the ``with`` block) removes the applier; the
  dispatcher goes with the last one. Installing over a foreign mjcb_passive
  raises. ``mujoco.rollout`` and ``mujoco.batch`` run neither of these two paths
  (they step on threads of their own): they need the plugin.

N hulls in one model (the batched env): one applier with the joint prefix of
each hull; a numba kernel loops over hulls (N = 1 uses a math-module closure;
both do the same operations in the same order, so a hull steps bit-identically
alone or batched). Measured on this 2-core machine (busy, best of 3): mj_step
of vessel.xml alone 3.2-3.6 µs (idle machine), +4.5-7 µs with the forces
(kernel ~1.5 µs below the closure; ctypes dispatch ~0.8 µs above ``step``);
16 hulls ~8-16 µs of forces per physics step for all of them.
"""

from __future__ import annotations

import ctypes
import math
import threading
import warnings
from dataclasses import dataclass

import mujoco
import numpy as np

from .vessel import GUNNERUS, VesselParams

HULL_JOINTS = ("x", "y", "yaw")


# ------------------------------------------------------------ pure functions
def rotation(psi):
    """R(ψ) (…, 3, 3): body → world for [x, y, ψ] (Fossen 2011 eq. 7.2)."""
    psi = np.asarray(psi, dtype=np.float64)
    c, s = np.cos(psi), np.sin(psi)
    z, o = np.zeros_like(psi), np.ones_like(psi)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


def coriolis_rigid_body(nu, p: VesselParams = GUNNERUS):
    """C_RB(ν)ν (…, 3) [N, N, N m], left-hand side (x_g = 0; MuJoCo owns this term)."""
    nu = np.asarray(nu, dtype=np.float64)
    u, v, r = nu[..., 0], nu[..., 1], nu[..., 2]
    m, xg = p.rigid_body.mass, p.rigid_body.x_g
    return np.stack([-m * (v + xg * r) * r, m * u * r, m * xg * u * r], -1)


def coriolis_added_mass(nu_r, p: VesselParams = GUNNERUS):
    """C_A(ν_r)ν_r (…, 3) [N, N, N m], left-hand side (Fossen 2011 ch. 6, 3-DOF form).

    From Kirchhoff's equations with T_A = ½ν_rᵀM_Aν_r: X = -(A22 v + A26 r) r,
    Y = A11 u r, N = (A22 - A11) u v + A26 u r (the Munk moment).
    """
    nu_r = np.asarray(nu_r, dtype=np.float64)
    u, v, r = nu_r[..., 0], nu_r[..., 1], nu_r[..., 2]
    MA = p.added_mass.matrix()
    a11, a22, a26 = MA[0, 0], MA[1, 1], MA[1, 2]
    return np.stack([-(a22 * v + a26 * r) * r, a11 * u * r, (a22 - a11) * u * v + a26 * u * r], -1)


def damping_matrix(nu_r, p: VesselParams = GUNNERUS):
    """D(ν_r) (…, 3, 3): linear + quadratic, ν·D(ν)ν ≥ 0 for all ν (see ``vessel.Damping``)."""
    nu_r = np.asarray(nu_r, dtype=np.float64)
    q = p.damping
    au, av, ar = np.abs(nu_r[..., 0]), np.abs(nu_r[..., 1]), np.abs(nu_r[..., 2])
    z = np.zeros_like(au)
    return -np.stack([
        np.stack([q.X_u + q.X_uu * au, z, z], -1),
        np.stack([z, q.Y_v + q.Y_vv * av + q.Y_uv * au, q.Y_ur * au], -1),
        np.stack([z, q.N_uv * au, q.N_r + q.N_rr * ar + q.N_ur * au], -1)], -2)


def damping(nu_r, p: VesselParams = GUNNERUS):
    """D(ν_r)ν_r (…, 3) [N, N, N m], left-hand side (the force on the hull is its negative)."""
    nu_r = np.asarray(nu_r, dtype=np.float64)
    q = p.damping
    u, v, r = nu_r[..., 0], nu_r[..., 1], nu_r[..., 2]
    au = np.abs(u)
    return -np.stack([
        (q.X_u + q.X_uu * au) * u,
        (q.Y_v + q.Y_vv * np.abs(v)) * v + au * (q.Y_uv * v + q.Y_ur * r),
        (q.N_r + q.N_rr * np.abs(r)) * r + au * (q.N_uv * v + q.N_ur * r)], -1)


def current_world(speed, direction):
    """V_c (…, 2) world m/s from speed (m/s) and the direction it flows TOWARDS (rad, CCW from east)."""
    speed, direction = np.asarray(speed, dtype=np.float64), np.asarray(direction, dtype=np.float64)
    return np.stack([speed * np.cos(direction), speed * np.sin(direction)], -1)


def current_body(psi, r, speed, direction):
    """(ν_c, ν̇_c), each (…, 3): the constant world current seen in the body frame (Fossen 2021 §10.3).

    ν_c = [R(ψ)ᵀV_c, 0]; since V_c is constant, ν̇_c = -S(r)ν_c = [r v_c, -r u_c, 0].
    """
    vc = current_world(speed, direction)
    psi, r = np.asarray(psi, dtype=np.float64), np.asarray(r, dtype=np.float64)
    c, s = np.cos(psi), np.sin(psi)
    uc, vcb = c * vc[..., 0] + s * vc[..., 1], -s * vc[..., 0] + c * vc[..., 1]
    z = np.zeros_like(uc)
    return np.stack([uc, vcb, z], -1), np.stack([r * vcb, -r * uc, z], -1)


def wind_force(nu, psi, speed, direction, p: VesselParams = GUNNERUS):
    """τ_wind (…, 3) [N, N, N m] on the hull (Fossen 2021 §10.1, simple coefficient model).

    Wind blows TOWARDS ``direction`` (rad, CCW from east) at ``speed`` (m/s). With
    [u_rw, v_rw] = ν - R(ψ)ᵀV_w (the hull's velocity relative to the air), V_rw its
    norm and γ = atan2(v_rw, u_rw): X = -q c_x A_F cos γ, Y = -q c_y A_L sin γ,
    N = -q c_n A_L L_oa sin 2γ, q = ½ρ_a V_rw² (Fossen's C_X = -c_x cos γ_rw,
    C_Y = c_y sin γ_rw, C_N = c_n sin 2γ_rw with γ_rw = -γ in his y-starboard frame).
    Zero wind speed gives exactly zero (the hull's own air drag is then neglected).
    """
    nu = np.asarray(nu, dtype=np.float64)
    psi, speed = np.asarray(psi, dtype=np.float64), np.asarray(speed, dtype=np.float64)
    w = p.wind
    vw = current_world(speed, direction)
    c, s = np.cos(psi), np.sin(psi)
    urw = nu[..., 0] - (c * vw[..., 0] + s * vw[..., 1])
    vrw = nu[..., 1] - (-s * vw[..., 0] + c * vw[..., 1])
    V = np.hypot(urw, vrw)
    half_rho = 0.5 * p.environment.rho_air
    on = (speed != 0.0)
    return on[..., None] * np.stack([-half_rho * w.c_x * w.frontal_area * V * urw,
                                     -half_rho * w.c_y * w.lateral_area * V * vrw,
                                     -2.0 * half_rho * w.c_n * w.lateral_area * w.length_oa * urw * vrw], -1)


def thruster_force(f, alpha, p: VesselParams = GUNNERUS):
    """τ_thrust (…, 3) [N, N, N m] from thrusts f = [f1, f2, f3] (N) and azimuth angles α = [α1, α2] (rad).

    Azimuth i at (x_a, y_i) pushes f_i (cos α_i, sin α_i); the tunnel at (x_b, 0) pushes
    f3 along +y (to port). N = Σ x F_y - y F_x.
    """
    f, alpha = np.asarray(f, dtype=np.float64), np.asarray(alpha, dtype=np.float64)
    t = p.thrusters
    fx1, fy1 = f[..., 0] * np.cos(alpha[..., 0]), f[..., 0] * np.sin(alpha[..., 0])
    fx2, fy2 = f[..., 1] * np.cos(alpha[..., 1]), f[..., 1] * np.sin(alpha[..., 1])
    f3 = f[..., 2]
    n = (t.azimuth_x * (fy1 + fy2) - t.port_azimuth_y * fx1 - t.starboard_azimuth_y * fx2 + t.bow_x * f3)
    return np.stack([fx1 + fx2, fy1 + fy2 + f3, n], -1)


def kinetic_energy(nu, p: VesselParams = GUNNERUS):
    """½νᵀMν (J), M = M_RB + M_A."""
    nu = np.asarray(nu, dtype=np.float64)
    return 0.5 * np.einsum("...i,ij,...j->...", nu, p.mass_matrix(), nu)


def body_acceleration(nu, psi, tau, p: VesselParams = GUNNERUS, current_speed=0.0, current_direction=0.0,
                      wind_speed=0.0, wind_direction=0.0):
    """ν̇ (…, 3) from Fossen's equation above, given τ_thrust (…, 3). Reference use (tests, analysis)."""
    nu = np.asarray(nu, dtype=np.float64)
    nu_c, nu_c_dot = current_body(psi, nu[..., 2], current_speed, current_direction)
    nu_r = nu - nu_c
    rhs = (np.asarray(tau, dtype=np.float64) + wind_force(nu, psi, wind_speed, wind_direction, p)
           - coriolis_rigid_body(nu, p) - coriolis_added_mass(nu_r, p) - damping(nu_r, p)
           + nu_c_dot @ p.added_mass.matrix().T)
    return np.linalg.solve(p.mass_matrix(), rhs[..., None])[..., 0]


def mass_inverse(M) -> np.ndarray:
    """M⁻¹ of a 3-DOF mass matrix (surge decoupled from sway-yaw), by Gaussian elimination of the
    sway-yaw block without pivoting (M is symmetric positive definite).

    The engine plugin (``envs/_plugin/hydrodynamics.c``) does these operations in this order, so
    both build the same bits of K; for Gunnerus they equal LAPACK's (``np.linalg.inv``; tested).
    """
    M = np.asarray(M, dtype=np.float64)
    if M.shape != (3, 3) or M[0, 1] != 0 or M[0, 2] != 0 or M[1, 0] != 0 or M[2, 0] != 0:
        raise ValueError(f"expected a 3x3 mass matrix with surge decoupled from sway and yaw, got {M.tolist()}")
    t11, t22, t23, t32, t33 = (float(M[0, 0]), float(M[1, 1]), float(M[1, 2]), float(M[2, 1]), float(M[2, 2]))
    l32 = t32 / t22
    u33 = t33 - l32 * t23
    if not (t11 > 0.0 and t22 > 0.0 and u33 > 0.0):
        raise ValueError(f"mass matrix is not positive definite: {M.tolist()}")
    x3 = -l32 / u33
    x2 = (1.0 - t23 * x3) / t22
    y3 = 1.0 / u33
    y2 = (0.0 - t23 * y3) / t22
    return np.array([[1.0 / t11, 0.0, 0.0], [0.0, x2, y2], [0.0, x3, y3]])


# ------------------------------------------------------------ compiled kernel (N hulls)
def _hull_forces_kernel(qpos, qvel, f_act, f_app, f_pas, psi_adr, dof_adr, cur, wind, wind_on, coef, K, L):
    """Add the callback-owned force of every hull to f_pas (in place). Same arithmetic, in the
    same order, as the scalar closure of ``HullHydrodynamics._build_scalar`` (bit-identical)."""
    Xu, Xuu, Yv, Yvv, Yuv, Yur, Nr, Nrr, Nuv, Nur, cuv, d26, kx, ky, kn = (
        coef[0], coef[1], coef[2], coef[3], coef[4], coef[5], coef[6], coef[7], coef[8], coef[9],
        coef[10], coef[11], coef[12], coef[13], coef[14])
    for i in range(dof_adr.shape[0]):
        ix, iy, ir = dof_adr[i, 0], dof_adr[i, 1], dof_adr[i, 2]
        psi = qpos[psi_adr[i]]
        c, s = math.cos(psi), math.sin(psi)
        qx, qy, r = qvel[ix], qvel[iy], qvel[ir]
        Fx = f_act[ix] + f_app[ix] + f_pas[ix]
        Fy = f_act[iy] + f_app[iy] + f_pas[iy]
        Fn = f_act[ir] + f_app[ir] + f_pas[ir]
        u, v = c * qx + s * qy, c * qy - s * qx
        cx, cy = cur[i, 0], cur[i, 1]
        ur, vr = u - (c * cx + s * cy), v - (c * cy - s * cx)
        au = abs(ur)
        fx = d26 * r * r - cuv * r * vr + (Xu + Xuu * au) * ur
        fy = (Yv + Yvv * abs(vr)) * vr + au * (Yuv * vr + Yur * r) - cuv * ur * r
        fn = cuv * ur * vr + (Nr + Nrr * abs(r)) * r + au * (Nuv * vr + Nur * r)
        if wind_on[i]:
            wx, wy = wind[i, 0], wind[i, 1]
            urw, vrw = u - (c * wx + s * wy), v - (c * wy - s * wx)
            V = math.hypot(urw, vrw)
            fx -= kx * V * urw
            fy -= ky * V * vrw
            fn -= kn * urw * vrw
        bx, by = c * Fx + s * Fy, c * Fy - s * Fx
        ox = K[0, 0] * fx + K[0, 1] * fy + K[0, 2] * fn + L[0, 0] * bx + L[0, 1] * by + L[0, 2] * Fn
        oy = K[1, 0] * fx + K[1, 1] * fy + K[1, 2] * fn + L[1, 0] * bx + L[1, 1] * by + L[1, 2] * Fn
        on = K[2, 0] * fx + K[2, 1] * fy + K[2, 2] * fn + L[2, 0] * bx + L[2, 1] * by + L[2, 2] * Fn
        f_pas[ix] = f_pas[ix] + c * ox - s * oy
        f_pas[iy] = f_pas[iy] + s * ox + c * oy
        f_pas[ir] = f_pas[ir] + on


def _wind_speeds_kernel(speed, table, unit, wind, wind_on):
    """table[:, 0] = speed, wind = speed · unit (one IEEE product each, as numpy's), wind_on =
    speed > 0; False, writing nothing, if a speed is negative, NaN or infinite."""
    n = speed.shape[0]
    for i in range(n):
        if not (speed[i] >= 0.0 and speed[i] < math.inf):
            return False
    for i in range(n):
        v = speed[i]
        table[i, 0] = v
        wind[i, 0] = v * unit[i, 0]
        wind[i, 1] = v * unit[i, 1]
        wind_on[i] = v > 0.0
    return True


def _plugin_state_kernel(state, adr, cur, wind, wind_on):
    """Each hull's 4 plugin-state numbers (``envs.plugin``): current, then wind (zero: no wind)."""
    for h in range(adr.shape[0]):
        a = adr[h]
        state[a] = cur[h, 0]
        state[a + 1] = cur[h, 1]
        state[a + 2] = wind[h, 0] if wind_on[h] else 0.0
        state[a + 3] = wind[h, 1] if wind_on[h] else 0.0


def _wind_speeds_to_state_kernel(speed, table, unit, wind, wind_on, state, adr, cur):
    """``_wind_speeds_kernel``, then, if it took the speeds, ``_plugin_state_kernel`` into one
    plugin state (``adr`` empty: none): the per-step wind of the gusts in one compiled call."""
    if not _wind_speeds(speed, table, unit, wind, wind_on):
        return False
    _plugin_state(state, adr, cur, wind, wind_on)
    return True


try:  # compiled once per machine (cache=True); the pure-Python kernels are the fallback
    import numba as _numba
    _hull_forces = _numba.njit(cache=True, nogil=True)(_hull_forces_kernel)
    _wind_speeds = _numba.njit(cache=True, nogil=True)(_wind_speeds_kernel)
    _plugin_state = _numba.njit(cache=True, nogil=True)(_plugin_state_kernel)
    wind_speeds_to_state = _numba.njit(cache=True, nogil=True)(_wind_speeds_to_state_kernel)
    HAVE_NUMBA = True
except ImportError:  # pragma: no cover
    _hull_forces, _wind_speeds, _plugin_state = _hull_forces_kernel, _wind_speeds_kernel, _plugin_state_kernel
    wind_speeds_to_state = _wind_speeds_to_state_kernel
    HAVE_NUMBA = False


# ------------------------------------------------------------ the applier
@dataclass(frozen=True)
class HullIndex:
    """Addresses of one hull's joints x, y, yaw in qpos and qvel."""

    qpos: tuple[int, int, int]
    dof: tuple[int, int, int]


def hull_index(model: mujoco.MjModel, prefix: str = "") -> HullIndex:
    """Find joints ``prefix + x|y|yaw`` (e.g. prefix "hull3/") and return their addresses."""
    ids = []
    for j in HULL_JOINTS:
        i = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, prefix + j)
        if i < 0:
            raise ValueError(f"model has no joint named {prefix + j!r} (hull prefix {prefix!r})")
        ids.append(i)
    types = [model.jnt_type[i] for i in ids]
    want = [mujoco.mjtJoint.mjJNT_SLIDE, mujoco.mjtJoint.mjJNT_SLIDE, mujoco.mjtJoint.mjJNT_HINGE]
    if types != want:
        raise ValueError(f"hull {prefix!r}: joints x, y, yaw must be slide, slide, hinge")
    return HullIndex(tuple(int(model.jnt_qposadr[i]) for i in ids), tuple(int(model.jnt_dofadr[i]) for i in ids))


class HullHydrodynamics:
    """Applies the callback-owned terms to N hulls of one MjModel (vectorised; fast scalar path for N = 1).

    ``prefixes``: the joint-name prefix of each hull ("" for vessel.xml alone). Per-hull
    disturbances: ``set_disturbance`` (current and wind, speed m/s and the direction they
    move towards, rad CCW from east). Then either ``step(data, nstep)`` (no global state) or
    ``bind(data)`` + ``install()`` and plain ``mj_step``. ``path``: "kernel" (the compiled N-hull
    loop), "scalar" (math-module closure, N = 1 only) or "auto" (kernel when numba is present:
    measured faster than the closure even for one hull, ~5.5 vs ~7 µs a step here; bit-identical).
    """

    def __init__(self, model: mujoco.MjModel, prefixes=("",), params: VesselParams = GUNNERUS, *,
                 current_speed=0.0, current_direction=0.0, wind_speed=0.0, wind_direction=0.0,
                 path: str = "auto"):
        if isinstance(prefixes, str):
            prefixes = (prefixes,)
        prefixes = list(prefixes)
        if not prefixes:
            raise ValueError("need at least one hull prefix")
        self.model = model
        self.params = params
        self.prefixes = prefixes
        self.n = n = len(prefixes)
        idx = [hull_index(model, p) for p in prefixes]
        self.qpos_adr = np.array([h.qpos for h in idx], dtype=np.int64)
        self.dof_adr = np.array([h.dof for h in idx], dtype=np.int64)
        self.psi_adr = self.qpos_adr[:, 2].copy()
        self._check_model()
        if path not in ("auto", "kernel", "scalar"):
            raise ValueError(f"path must be 'auto', 'kernel' or 'scalar', got {path!r}")
        if path == "scalar" and n != 1:
            raise ValueError(f"the scalar path serves one hull; this applier has {n}")
        self._scalar = path == "scalar" or (path == "auto" and n == 1 and not HAVE_NUMBA)
        self._cur = np.zeros((n, 2))  # world current velocity (m/s)
        self._wind = np.zeros((n, 2))  # world wind velocity (m/s)
        self._speed_dir = {"current": np.zeros((n, 2)), "wind": np.zeros((n, 2))}  # (speed, direction)
        self._unit = {"current": np.zeros((n, 2)), "wind": np.zeros((n, 2))}  # (cos, sin) of the direction
        self._wind_on = np.zeros(n, dtype=bool)
        self._coef = np.zeros(15)  # damping, Coriolis remainder and wind coefficients (``_build_scalar``)
        self._plugin_states: list[tuple[np.ndarray, np.ndarray]] = []  # (d.plugin_state, hull addresses)
        self._no_state, self._no_adr = np.zeros(0), np.zeros(0, dtype=np.int64)
        self._gusts_compiled = False  # gust_arrays handed out: a compiled step writes the wind
        self.set_disturbance(current_speed=current_speed, current_direction=current_direction,
                             wind_speed=wind_speed, wind_direction=wind_direction)
        self._installed = False
        self._datas: dict[int, mujoco.MjData] = {}
        self._warned = False

    # -- model consistency and the constant matrices
    def _check_model(self) -> None:
        m, p = self.model, self.params
        for i, prefix in enumerate(self.prefixes):
            jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, prefix + "x")
            b = m.jnt_bodyid[jid]
            if m.body_parentid[b] != 0 or not np.allclose(m.body_quat[b], [1, 0, 0, 0], atol=1e-12):
                raise ValueError(f"hull {prefix!r} must be a child of the world with an unrotated frame "
                                 "(slides along world x, y; current and wind directions are world angles)")
        arm = m.dof_armature[self.dof_adr]  # (n, 3)
        if not np.all(arm[:, 0] == arm[:, 1]):
            raise ValueError("armature on slides x and y must be equal (isotropic added mass), got "
                             f"{arm[:, :2].tolist()}")
        if np.ptp(arm, axis=0).max() > 0:
            raise ValueError("all hulls of one model must carry the same armature")
        # MuJoCo's hull block at qpos0 (diagonal; invariant in ψ when the COM is on the yaw axis).
        M0 = m.dof_M0[self.dof_adr]
        d = mujoco.MjData(m)
        mujoco.mj_fwdPosition(m, d)
        Mfull_cols = []
        for i in range(self.n):
            for k in range(3):
                e = np.zeros(m.nv)
                e[self.dof_adr[i, k]] = 1.0
                out = np.zeros(m.nv)
                mujoco.mj_mulM(m, d, out, e)
                Mfull_cols.append(out[self.dof_adr[i]])
        blocks = np.array(Mfull_cols).reshape(self.n, 3, 3)
        off = blocks - np.einsum("ni,ij->nij", M0, np.eye(3))
        if np.abs(off).max() > 1e-6 * M0.max():
            raise ValueError("hull mass matrix block must be diagonal (centre of mass on the yaw axis, x_g = 0)")
        if np.ptp(M0, axis=0).max() > 1e-9 * M0.max():
            raise ValueError("all hulls of one model must have the same inertia")
        a, a_yaw = float(arm[0, 0]), float(arm[0, 2])
        m_rb, iz_rb = float(M0[0, 0] - a), float(M0[0, 2] - a_yaw)
        MA = p.added_mass.matrix()
        M_mj = np.diag([m_rb + a, m_rb + a, iz_rb + a_yaw])
        M_total = np.diag([m_rb, m_rb, iz_rb]) + MA
        self.armature = (a, a, a_yaw)
        self.rigid_mass, self.rigid_inertia = m_rb, iz_rb
        self.delta_M = MA - np.diag([a, a, a_yaw])  # anisotropic remainder ΔM
        self.K = np.diag(M_mj)[:, None] * mass_inverse(M_total)
        self.K_minus_I = self.K - np.eye(3)
        dm = self.delta_M
        self._c_uv = float(dm[0, 0] - dm[1, 1])  # d11 - d22 = A11 - A22
        self._d26 = float(dm[1, 2])

    # -- disturbances
    def set_disturbance(self, *, current_speed=None, current_direction=None, wind_speed=None,
                        wind_direction=None, hulls=None) -> None:
        """Set current and/or wind (speed m/s ≥ 0, direction of travel rad) for all or some hulls.

        A quantity not given keeps its value; giving a speed without a direction
        keeps the previous direction (and vice versa).
        """
        idx = np.arange(self.n) if hulls is None else np.atleast_1d(np.asarray(hulls, dtype=np.int64))
        if idx.size and (idx.min() < 0 or idx.max() >= self.n):
            raise ValueError(f"hull indices must lie in [0, {self.n - 1}], got {idx}")
        for name, arr, sp, di in (("current", self._cur, current_speed, current_direction),
                                  ("wind", self._wind, wind_speed, wind_direction)):
            if sp is None and di is None:
                continue
            table, unit = self._speed_dir[name], self._unit[name]
            new_direction = di is not None
            sp = table[idx, 0] if sp is None else np.broadcast_to(np.asarray(sp, dtype=np.float64), idx.shape)
            di = table[idx, 1] if di is None else np.broadcast_to(np.asarray(di, dtype=np.float64), idx.shape)
            if not (np.all(np.isfinite(sp)) and np.all(np.isfinite(di))):
                raise ValueError(f"{name} speed and direction must be finite, got {sp}, {di}")
            if np.any(sp < 0):
                raise ValueError(f"{name} speed must be >= 0 m/s (use the direction to reverse it), got {sp}")
            table[idx, 0], table[idx, 1] = sp, di
            if new_direction:
                for i in idx:  # math, not numpy's SIMD cos/sin: the same bits whatever the batch size
                    direction = float(table[i, 1])
                    unit[i] = math.cos(direction), math.sin(direction)
            # speed · (cos, sin): one IEEE product each, the same bits as the scalar products, so a
            # speed-only change (gusts, every control step) costs no Python loop over the hulls
            arr[idx] = table[idx, 0:1] * unit[idx]
        self._publish()

    def set_wind_speeds(self, speed: np.ndarray) -> None:
        """Every hull's wind speed (n,), m/s ≥ 0, directions kept: what ``set_disturbance(
        wind_speed=speed)`` does for all hulls, with the same products, without its general
        bookkeeping (the gusts change the wind of every hull at every control step)."""
        speed = np.asarray(speed, dtype=np.float64)
        # In place: compiled callers (``_kernels.physics_step``) hold these arrays. The same call
        # writes the first plugin state (the env's, usually the only one); the hand-off does the rest.
        states = self._plugin_states
        state, adr = states[0] if states else (self._no_state, self._no_adr)
        if speed.shape != (self.n,) or not wind_speeds_to_state(speed, self._speed_dir["wind"], self._unit["wind"],
                                                                  self._wind, self._wind_on, state, adr, self._cur):
            raise ValueError(f"wind speeds must be {self.n} finite values >= 0 m/s, got {speed}")
        self._hand_off(written=1)  # the kernel has set wind_on

    def gust_arrays(self) -> dict:
        """What a compiled step needs to do ``set_wind_speeds`` itself (``wind_speeds_to_state``):
        the wind's (speed, direction) table and its unit vectors, and the plugin state it writes
        (the one MjData this applier drives; empty when the kernel applies the forces). Held by
        address: the applier updates them in place. From then on it drives no further MjData."""
        if len(self._plugin_states) > 1:
            raise ValueError(f"the compiled gusts write one plugin state; this applier drives "
                             f"{len(self._plugin_states)}")
        self._gusts_compiled = True
        state, adr = self._plugin_states[0] if self._plugin_states else (self._no_state, self._no_adr)
        return dict(wind_table=self._speed_dir["wind"], wind_unit=self._unit["wind"], plugin_state=state,
                    plugin_adr=adr)

    def _publish(self) -> None:
        """Hand the new weather to every path that applies it."""
        # In place: compiled callers (``_kernels.physics_step``) hold these arrays.
        np.greater(self._speed_dir["wind"][:, 0], 0.0, out=self._wind_on)
        self._hand_off()

    def _hand_off(self, written: int = 0) -> None:
        """The weather arrays (wind_on included) to the scalar closure and the plugin states, but
        the first ``written`` of those, already up to date."""
        if self._scalar or not hasattr(self, "callback"):  # the closure holds the weather as floats
            self._build_scalar()
        for state, adr in self._plugin_states[written:]:
            _plugin_state(state, adr, self._cur, self._wind, self._wind_on)

    def drive_plugin(self, data: mujoco.MjData) -> "HullHydrodynamics":
        """Keep ``data``'s ``dockbench.hydrodynamics`` plugin state (the hulls' instances, ``envs.plugin``)
        equal to this applier's weather: written now and on every ``set_disturbance``."""
        from . import plugin

        if self._gusts_compiled and self._plugin_states:
            raise ValueError("a compiled step already writes this applier's plugin state (gust_arrays): "
                             "it cannot drive a second MjData")
        adr = plugin.state_addresses(self.model, self.prefixes)
        # data.plugin_state is a view of MjData's buffer, which MuJoCo never reallocates: held once,
        # it saves the attribute lookup at every hand-off. The same numbers the compiled kernel
        # reads; zero wind is "no wind".
        self._plugin_states.append((data.plugin_state, adr))
        _plugin_state(data.plugin_state, adr, self._cur, self._wind, self._wind_on)
        return self

    def reset(self, hulls=None) -> None:
        """Nothing to forget: the callback has no memory (exact acceleration solve). Kept for the env API."""

    # -- stepping without global state (recommended)
    def step(self, data: mujoco.MjData, nstep: int = 1) -> None:
        """``nstep`` physics steps of ``data`` with the hydrodynamics: mj_step1, forces, mj_step2."""
        if self._installed:
            raise RuntimeError("this applier is installed as mjcb_passive: step with mujoco.mj_step "
                               "(or uninstall it first), else the forces would be applied twice")
        m = self.model
        step1, step2, cb = mujoco.mj_step1, mujoco.mj_step2, self.callback
        for _ in range(nstep):
            step1(m, data)
            cb(m, data)
            step2(m, data)

    # -- installation as mjcb_passive
    def bind(self, data: mujoco.MjData) -> "HullHydrodynamics":
        """Let the mjcb_passive dispatcher apply the forces when ``data`` is stepped."""
        self._datas[data._address] = data
        return self

    def unbind(self, data: mujoco.MjData) -> None:
        self._datas.pop(data._address, None)

    def install(self, data: mujoco.MjData | None = None) -> "HullHydrodynamics":
        if data is not None:
            self.bind(data)
        _REGISTRY.add(self)
        self._installed = True
        return self

    def uninstall(self) -> None:
        if self._installed:
            _REGISTRY.remove(self)
            self._installed = False

    @property
    def installed(self) -> bool:
        return self._installed

    def __enter__(self):
        return self.install()

    def __exit__(self, *exc):
        self.uninstall()

    def _from_dispatch(self, data_address: int) -> None:
        d = self._datas.get(data_address)
        if d is None:
            if not self._warned:
                self._warned = True
                warnings.warn("an MjData not bound to this model's hydrodynamics applier was stepped: no "
                              "hydrodynamic forces applied (call applier.bind(data))", RuntimeWarning, 2)
            return
        self.callback(self.model, d)

    # -- the forces
    def __call__(self, m: mujoco.MjModel, d: mujoco.MjData) -> None:
        """mjcb_passive body: add the callback-owned generalized forces to d.qfrc_passive."""
        self.callback(m, d)

    def _vector_callback(self, m: mujoco.MjModel, d: mujoco.MjData) -> None:
        mujoco.mj_fwdActuation(m, d)  # qfrc_actuator of the current state (MuJoCo recomputes it after us)
        _hull_forces(d.qpos, d.qvel, d.qfrc_actuator, d.qfrc_applied, d.qfrc_passive, self.psi_adr,
                     self.dof_adr, self._cur, self._wind, self._wind_on, self._coef, self.K, self.K_minus_I)

    def generalized_force(self, d: mujoco.MjData) -> np.ndarray:
        """(n, 3) callback force on [x, y, yaw] of each hull, world frame (N, N, N m), without applying it.

        Needs d.qfrc_actuator of the current state (``mj_fwdActuation``) and d.qfrc_passive
        without this callback's contribution, i.e. call it after ``mj_step1``/``mj_fwdVelocity``.
        """
        base = d.qfrc_passive.copy()
        out = base.copy()
        _hull_forces(d.qpos, d.qvel, d.qfrc_actuator, d.qfrc_applied, out, self.psi_adr, self.dof_adr,
                     self._cur, self._wind, self._wind_on, self._coef, self.K, self.K_minus_I)
        return (out - base)[self.dof_adr]

    def _build_scalar(self) -> None:
        """Build the N = 1 path: a closure over plain floats (the math module, no numpy temporaries).

        Same arithmetic in the same order as the compiled N-hull kernel ``_hull_forces_kernel``
        (so single and batched envs step bit-identically). Rebuilt when the disturbance changes.
        """
        q = self.params.damping
        Xu, Xuu, Yv, Yvv, Yuv, Yur = q.X_u, q.X_uu, q.Y_v, q.Y_vv, q.Y_uv, q.Y_ur
        Nr, Nrr, Nuv, Nur = q.N_r, q.N_rr, q.N_uv, q.N_ur
        ix, iy, ir = (int(i) for i in self.dof_adr[0])
        ipsi = int(self.psi_adr[0])
        cuv, d26 = self._c_uv, self._d26
        cx, cy = (float(x) for x in self._cur[0])
        wx, wy = (float(x) for x in self._wind[0])
        wind_on = bool(self._wind_on[0])
        w, half_rho = self.params.wind, 0.5 * self.params.environment.rho_air
        kx, ky, kn = (half_rho * w.c_x * w.frontal_area, half_rho * w.c_y * w.lateral_area,
                      2.0 * half_rho * w.c_n * w.lateral_area * w.length_oa)
        self._coef[:] = [Xu, Xuu, Yv, Yvv, Yuv, Yur, Nr, Nrr, Nuv, Nur, cuv, d26, kx, ky, kn]
        (k00, k01, k02), (k10, k11, k12), (k20, k21, k22) = self.K.tolist()
        (l00, l01, l02), (l10, l11, l12), (l20, l21, l22) = self.K_minus_I.tolist()
        cos, sin, hypot = math.cos, math.sin, math.hypot

        def apply(d) -> None:
            qv = d.qvel.tolist()
            fa = d.qfrc_actuator.tolist()
            fq = d.qfrc_applied.tolist()
            fp_arr = d.qfrc_passive
            fp = fp_arr.tolist()
            psi = d.qpos[ipsi]
            c, s = cos(psi), sin(psi)
            qx, qy, r = qv[ix], qv[iy], qv[ir]
            Fx, Fy, Fn = fa[ix] + fq[ix] + fp[ix], fa[iy] + fq[iy] + fp[iy], fa[ir] + fq[ir] + fp[ir]
            u, v = c * qx + s * qy, c * qy - s * qx
            ur, vr = u - (c * cx + s * cy), v - (c * cy - s * cx)
            au = abs(ur)
            fx = d26 * r * r - cuv * r * vr + (Xu + Xuu * au) * ur
            fy = (Yv + Yvv * abs(vr)) * vr + au * (Yuv * vr + Yur * r) - cuv * ur * r
            fn = cuv * ur * vr + (Nr + Nrr * abs(r)) * r + au * (Nuv * vr + Nur * r)
            if wind_on:
                urw, vrw = u - (c * wx + s * wy), v - (c * wy - s * wx)
                V = hypot(urw, vrw)
                fx -= kx * V * urw
                fy -= ky * V * vrw
                fn -= kn * urw * vrw
            bx, by = c * Fx + s * Fy, c * Fy - s * Fx
            ox = k00 * fx + k01 * fy + k02 * fn + l00 * bx + l01 * by + l02 * Fn
            oy = k10 * fx + k11 * fy + k12 * fn + l10 * bx + l11 * by + l12 * Fn
            on = k20 * fx + k21 * fy + k22 * fn + l20 * bx + l21 * by + l22 * Fn
            fp_arr[ix] = fp[ix] + c * ox - s * oy
            fp_arr[iy] = fp[iy] + s * ox + c * oy
            fp_arr[ir] = fp[ir] + on

        fwd_actuation = mujoco.mj_fwdActuation

        def callback(m, d) -> None:
            fwd_actuation(m, d)  # qfrc_actuator of the current state (MuJoCo recomputes it after us)
            apply(d)

        self._apply_scalar = apply
        self.callback = callback if self._scalar else self._vector_callback


_CALLBACK_TYPE = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_void_p)


class _Registry:
    """Process-global mjcb_passive dispatch to the applier of each model (keyed by model address).

    The dispatcher is a ctypes function pointer receiving raw mjModel*/mjData* addresses
    (see the module docstring for why not a Python callable).
    """

    def __init__(self):
        self._by_model: dict[int, HullHydrodynamics] = {}
        self._lock = threading.Lock()
        self._trampoline = _CALLBACK_TYPE(self._dispatch)

    def _is_ours(self, cb) -> bool:
        if cb is None:
            return False
        if cb is self._trampoline:
            return True
        try:
            return ctypes.cast(cb, ctypes.c_void_p).value == ctypes.cast(self._trampoline, ctypes.c_void_p).value
        except (TypeError, ctypes.ArgumentError):
            return False

    def add(self, applier: HullHydrodynamics) -> None:
        key = applier.model._address
        with self._lock:
            other = self._by_model.get(key)
            if other is not None and other is not applier:
                raise ValueError("this MjModel already has a hydrodynamics applier installed; "
                                 "uninstall it first (one applier per model, covering all its hulls)")
            current = mujoco.get_mjcb_passive()
            if not self._is_ours(current):
                # Also when appliers are registered: someone may have cleared the global
                # callback behind the registry's back; re-arm it rather than run silently dry.
                if current is not None:
                    raise ValueError(f"another mjcb_passive is set ({current!r}); clear it with "
                                     "mujoco.set_mjcb_passive(None) or use applier.step(data) instead")
                mujoco.set_mjcb_passive(self._trampoline)
            self._by_model[key] = applier

    def remove(self, applier: HullHydrodynamics) -> None:
        with self._lock:
            key = applier.model._address
            if self._by_model.get(key) is applier:
                del self._by_model[key]
            if not self._by_model and self._is_ours(mujoco.get_mjcb_passive()):
                mujoco.set_mjcb_passive(None)

    def get(self, model: mujoco.MjModel):
        return self._by_model.get(model._address)

    def __len__(self):
        return len(self._by_model)

    def _dispatch(self, model_address, data_address):
        h = self._by_model.get(model_address)
        if h is not None:
            h._from_dispatch(data_address)


_REGISTRY = _Registry()


def install(model: mujoco.MjModel, prefixes=("",), params: VesselParams = GUNNERUS, *,
            data: mujoco.MjData | None = None, **disturbance) -> HullHydrodynamics:
    """Build the applier for ``model``'s hulls (joint prefixes), register it as mjcb_passive for
    ``data`` (more MjData: ``.bind``), and return it. Then step with ``mujoco.mj_step``.

    ``disturbance``: current_speed, current_direction, wind_speed, wind_direction
    (m/s; rad CCW from east, the direction of travel), scalars or one per hull.
    Call ``.uninstall()`` when the model is discarded. Without global state: build
    ``HullHydrodynamics(model, prefixes, ...)`` and use its ``step(data, nstep)``.
    """
    return HullHydrodynamics(model, prefixes, params, **disturbance).install(data)


def installed(model: mujoco.MjModel):
    """The applier registered for ``model``, or None."""
    return _REGISTRY.get(model)
