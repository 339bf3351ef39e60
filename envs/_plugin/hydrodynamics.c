// dockbench.hydrodynamics: the 3-DOF hull hydrodynamics of envs/hydrodynamics.py as a MuJoCo
// engine plugin (passive-force capability), so that plain mj_step, viewers, dm_control,
// mujoco.rollout and mujoco.batch step the vessel with its water forces.
//
// One <instance> per hull. Its config attributes are the vessel's constants, written by the
// model composer (envs/compose.py) from envs/vessel.py:
//   body                             the hull body, carrying slide x, slide y, hinge yaw (in this order)
//   X_udot Y_vdot Y_rdot N_vdot N_rdot    added-mass derivatives (Fossen; M_A = -[derivatives])
//   X_u X_uu Y_v Y_vv Y_uv Y_ur N_r N_rr N_uv N_ur   damping derivatives (all <= 0 but Y_ur, N_uv)
//   rho_air wind_cx wind_cy wind_cn frontal_area lateral_area length_oa   wind load model
//   current_speed current_direction wind_speed wind_direction   disturbance after mj_resetData
// Plugin state, 4 numbers per instance at d->plugin_state + m->plugin_stateadr[instance]:
//   [current x, current y, wind x, wind y], world-frame velocities in m/s (write them to change
//   the weather at run time; zero wind applies no wind force at all).
//
// The arithmetic is envs/hydrodynamics.py's _hull_forces_kernel, operation for operation and in
// the same order (compiled with -ffp-contract=off, no fast-math), and the constant matrices are
// built as HullHydrodynamics builds them, so the plugin and the compiled path step a hull to the
// same bits. The docstring of envs/hydrodynamics.py derives the terms.

#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include <mujoco/mujoco.h>

#ifndef DOCKBENCH_SOURCE_SHA256
#define DOCKBENCH_SOURCE_SHA256 "unknown"
#endif

// Read by envs/plugin.py to refuse a library built from another version of this file.
__attribute__((visibility("default"))) const char dockbench_hydrodynamics_source[] = DOCKBENCH_SOURCE_SHA256;

enum {
  A_BODY, A_XUDOT, A_YVDOT, A_YRDOT, A_NVDOT, A_NRDOT,
  A_XU, A_XUU, A_YV, A_YVV, A_YUV, A_YUR, A_NR, A_NRR, A_NUV, A_NUR,
  A_RHO_AIR, A_CX, A_CY, A_CN, A_FRONTAL, A_LATERAL, A_LOA,
  A_CUR_SPEED, A_CUR_DIR, A_WIND_SPEED, A_WIND_DIR,
  N_ATTR
};

static const char* const kAttributes[N_ATTR] = {
  "body", "X_udot", "Y_vdot", "Y_rdot", "N_vdot", "N_rdot",
  "X_u", "X_uu", "Y_v", "Y_vv", "Y_uv", "Y_ur", "N_r", "N_rr", "N_uv", "N_ur",
  "rho_air", "wind_cx", "wind_cy", "wind_cn", "frontal_area", "lateral_area", "length_oa",
  "current_speed", "current_direction", "wind_speed", "wind_direction",
};

#define NSTATE 4

#define MAXOWN 16  // actuators of one hull whose forces the fast path sums itself

typedef struct {
  int leader;        // the first instance of this plugin in the model
  int all_own;       // (leader) every hull sums its own actuator forces: no mj_fwdActuation needed
  int nown;          // > 0: this hull's actuator forces can be summed here (own_actuation); -1: cannot
  int own[MAXOWN];   // those actuators, ascending (MuJoCo's order of summation)
  int ipsi;          // qpos address of yaw
  int ix, iy, ir;    // dof addresses of x, y, yaw
  double coef[15];   // Xu Xuu Yv Yvv Yuv Yur Nr Nrr Nuv Nur cuv d26 kx ky kn
  double K[9], L[9]; // row-major K = M_mj (M_RB + M_A)^-1 and L = K - I
} Hull;

// One attribute as a finite double; mju_error (a compile error when called from nstate) otherwise.
static double number(const mjModel* m, int instance, int a, int required) {
  const char* text = mj_getPluginConfig(m, instance, kAttributes[a]);
  if (!text || !text[0]) {
    if (required) {
      mju_error("dockbench.hydrodynamics: attribute '%s' is required (plugin instance %d)",
                kAttributes[a], instance);
    }
    return 0.0;
  }
  char* end = NULL;
  double x = strtod(text, &end);
  while (end && (*end == ' ' || *end == '\t' || *end == '\n')) end++;
  if (end == text || (end && *end) || !isfinite(x)) {
    mju_error("dockbench.hydrodynamics: attribute '%s' must be a finite number, got '%s' (plugin instance %d)",
              kAttributes[a], text, instance);
  }
  return x;
}

// All attributes, checked: the same limits as envs/vessel.py's dataclasses.
static void read_config(const mjModel* m, int instance, double v[N_ATTR]) {
  for (int a = A_XUDOT; a < N_ATTR; a++) {
    v[a] = number(m, instance, a, a < A_CUR_SPEED);
  }
  static const int nonpositive[] = {A_XUDOT, A_YVDOT, A_NRDOT, A_XU, A_XUU, A_YV, A_YVV, A_YUV,
                                    A_NR, A_NRR, A_NUR};
  for (size_t k = 0; k < sizeof(nonpositive) / sizeof(int); k++) {
    int a = nonpositive[k];
    if (!(v[a] <= 0.0)) {
      mju_error("dockbench.hydrodynamics: attribute '%s' must be <= 0 (%s), got %g (plugin instance %d)",
                kAttributes[a], a <= A_NRDOT ? "an added mass is -derivative >= 0, a negative mass otherwise"
                                             : "dissipative damping", v[a], instance);
    }
  }
  if (v[A_YRDOT] != v[A_NVDOT]) {
    mju_error("dockbench.hydrodynamics: Y_rdot and N_vdot must be equal (M_A symmetric), got %g and %g "
              "(plugin instance %d)", v[A_YRDOT], v[A_NVDOT], instance);
  }
  if (!((v[A_YUR] + v[A_NUV]) * (v[A_YUR] + v[A_NUV]) / 4.0 <= v[A_YUV] * v[A_NUR])) {
    mju_error("dockbench.hydrodynamics: damping not dissipative: need (Y_ur + N_uv)^2/4 <= Y_uv N_ur, got "
              "Y_ur=%g, N_uv=%g, Y_uv=%g, N_ur=%g (plugin instance %d)",
              v[A_YUR], v[A_NUV], v[A_YUV], v[A_NUR], instance);
  }
  static const int nonnegative[] = {A_RHO_AIR, A_CX, A_CY, A_CN, A_FRONTAL, A_LATERAL, A_LOA,
                                    A_CUR_SPEED, A_WIND_SPEED};
  for (size_t k = 0; k < sizeof(nonnegative) / sizeof(int); k++) {
    int a = nonnegative[k];
    if (!(v[a] >= 0.0)) {
      mju_error("dockbench.hydrodynamics: attribute '%s' must be >= 0, got %g (plugin instance %d)",
                kAttributes[a], v[a], instance);
    }
  }
}

// Called by the compiler: the configuration is checked here, so a bad attribute fails compilation.
static int nstate(const mjModel* m, int instance) {
  double v[N_ATTR];
  read_config(m, instance, v);
  const char* body = mj_getPluginConfig(m, instance, "body");
  if (!body || !body[0]) {
    mju_error("dockbench.hydrodynamics: attribute 'body' (the hull body's name) is required (plugin instance %d)",
              instance);
  }
  return NSTATE;
}

static void disturbance_state(const mjModel* m, int instance, mjtNum* state) {
  double cs = number(m, instance, A_CUR_SPEED, 0), cd = number(m, instance, A_CUR_DIR, 0);
  double ws = number(m, instance, A_WIND_SPEED, 0), wd = number(m, instance, A_WIND_DIR, 0);
  // speed * cos(direction), as HullHydrodynamics.set_disturbance computes it
  state[0] = cs * cos(cd);
  state[1] = cs * sin(cd);
  state[2] = ws == 0.0 ? 0.0 : ws * cos(wd);
  state[3] = ws == 0.0 ? 0.0 : ws * sin(wd);
}

// 1 if body b is body k or one of its ancestors.
static int is_ancestor(const mjModel* m, int b, int k) {
  for (; k > 0; k = m->body_parentid[k]) {
    if (k == b) return 1;
  }
  return 0;
}

// The hull's hydrodynamics needs this state's actuator forces on its three dofs, which MuJoCo
// computes only after the passive forces. mj_fwdActuation would give them, for all hulls of the
// model (~9 % of an mj_step at 16 hulls); for a hull driven only by actuators of the kinds below
// (a fixed gain on one activation, no bias, joint or site transmissions) the sum is formed here
// instead, as mj_fwdActuation forms it: force = gain * act (+ 0 bias, then its force range),
// then qfrc_actuator = moment' * force, rows in actuator order, from zero. Writes those
// actuators (ascending) into own and returns their count, or -1 where any actuator reaching
// the hull, or a joint-level limit on its dofs, is of another kind.
static int own_actuators(const mjModel* m, int b, int j, int own[MAXOWN]) {
  for (int k = j; k < j + 3; k++) {
    if (m->jnt_actfrclimited[k] || (m->flg_gravcomp && m->jnt_actgravcomp[k])) return -1;
  }
  int n = 0;
  for (int i = 0; i < m->nactuator; i++) {
    int trn = m->actuator_trntype[i], reaches;
    if (trn == mjTRN_JOINT || trn == mjTRN_JOINTINPARENT) {
      reaches = m->jnt_bodyid[m->actuator_trnid[2 * i]] == b;
    } else if (trn == mjTRN_SITE) {
      int s0 = m->actuator_trnid[2 * i], s1 = m->actuator_trnid[2 * i + 1];
      reaches = is_ancestor(m, b, m->site_bodyid[s0]) || (s1 >= 0 && is_ancestor(m, b, m->site_bodyid[s1]));
    } else {
      return -1;  // tendons, slider-cranks, bodies: the dofs they reach are not traced here
    }
    if (!reaches) continue;
    int dyn = m->actuator_dyntype[i];
    if (m->actuator_gaintype[i] != mjGAIN_FIXED || m->actuator_biastype[i] != mjBIAS_NONE ||
        !(dyn == mjDYN_INTEGRATOR || dyn == mjDYN_FILTER || dyn == mjDYN_FILTEREXACT) ||
        m->actuator_actnum[i] != 1 || m->actuator_actearly[i] || m->actuator_plugin[i] >= 0 ||
        m->actuator_outnum[i] != 1 || n == MAXOWN) {
      return -1;
    }
    own[n++] = i;
  }
  return n;
}

// The hull body of an instance and its first joint; mju_error where the model does not fit.
static int hull_body(const mjModel* m, int instance, int* joint) {
  const char* name = mj_getPluginConfig(m, instance, "body");
  int b = name ? mj_name2id(m, mjOBJ_BODY, name) : -1;
  if (b < 0) {
    mju_error("dockbench.hydrodynamics: no body named '%s' (plugin instance %d)", name ? name : "", instance);
  }
  if (m->body_parentid[b] != 0 || m->body_quat[4 * b] != 1.0) {
    mju_error("dockbench.hydrodynamics: body '%s' must be a child of the world with an unrotated frame", name);
  }
  int j = m->body_jntadr[b];
  if (m->body_jntnum[b] < 3 || m->jnt_type[j] != mjJNT_SLIDE || m->jnt_type[j + 1] != mjJNT_SLIDE ||
      m->jnt_type[j + 2] != mjJNT_HINGE) {
    mju_error("dockbench.hydrodynamics: body '%s' must carry joints slide x, slide y, hinge yaw, in this order",
              name);
  }
  *joint = j;
  return b;
}

static int init(const mjModel* m, mjData* d, int instance) {
  double v[N_ATTR];
  read_config(m, instance, v);
  const char* name = mj_getPluginConfig(m, instance, "body");
  int j, b = hull_body(m, instance, &j);
  Hull* h = (Hull*)calloc(1, sizeof(Hull));
  if (!h) return -1;
  h->leader = 1;
  for (int i = 0; i < instance; i++) {
    if (m->plugin[i] == m->plugin[instance]) h->leader = 0;
  }
  h->nown = own_actuators(m, b, j, h->own);
  if (h->leader) {  // whether any hull of the model needs mj_fwdActuation
    h->all_own = 1;
    for (int i = instance; i < m->nplugin && h->all_own; i++) {
      int own[MAXOWN], ji, bi;
      if (m->plugin[i] != m->plugin[instance]) continue;
      bi = hull_body(m, i, &ji);
      if (own_actuators(m, bi, ji, own) < 0) h->all_own = 0;
    }
  }
  h->ix = m->jnt_dofadr[j];
  h->iy = m->jnt_dofadr[j + 1];
  h->ir = m->jnt_dofadr[j + 2];
  h->ipsi = m->jnt_qposadr[j + 2];

  // HullHydrodynamics._check_model: rigid body = MuJoCo's hull block minus the armature.
  double a = m->dof_armature[h->ix], a_yaw = m->dof_armature[h->ir];
  if (m->dof_armature[h->iy] != a) {
    mju_error("dockbench.hydrodynamics: armature on slides x and y must be equal (isotropic added mass)");
  }
  double m_rb = m->dof_M0[h->ix] - a, iz_rb = m->dof_M0[h->ir] - a_yaw;
  // M_A = -[derivatives]; the sway-yaw coupling is its only off-diagonal entry in 3 DOF.
  double A11 = -v[A_XUDOT], A22 = -v[A_YVDOT], A26 = -v[A_YRDOT], A62 = -v[A_NVDOT], A66 = -v[A_NRDOT];
  double mj0 = m_rb + a, mj1 = m_rb + a, mj2 = iz_rb + a_yaw;  // M_mj diagonal
  double t11 = m_rb + A11, t22 = m_rb + A22, t23 = A26, t32 = A62, t33 = iz_rb + A66;
  // (M_RB + M_A)^-1 by Gaussian elimination of the sway-yaw block (symmetric positive definite:
  // no pivoting); hydrodynamics.mass_inverse does the same operations.
  double l32 = t32 / t22;
  double u33 = t33 - l32 * t23;
  if (!(t11 > 0.0 && t22 > 0.0 && u33 > 0.0)) {
    mju_error("dockbench.hydrodynamics: M_RB + M_A of body '%s' is not positive definite", name);
  }
  double x3 = -l32 / u33, x2 = (1.0 - t23 * x3) / t22;
  double y3 = 1.0 / u33, y2 = (0.0 - t23 * y3) / t22;
  double inv[9] = {1.0 / t11, 0.0, 0.0, 0.0, x2, y2, 0.0, x3, y3};
  double mj[3] = {mj0, mj1, mj2};
  for (int r = 0; r < 3; r++) {
    for (int c = 0; c < 3; c++) {
      h->K[3 * r + c] = mj[r] * inv[3 * r + c];
      h->L[3 * r + c] = h->K[3 * r + c] - (r == c ? 1.0 : 0.0);
    }
  }
  double dm00 = A11 - a, dm11 = A22 - a, dm12 = A26 - 0.0;
  double half_rho = 0.5 * v[A_RHO_AIR];
  double coef[15] = {
    v[A_XU], v[A_XUU], v[A_YV], v[A_YVV], v[A_YUV], v[A_YUR], v[A_NR], v[A_NRR], v[A_NUV], v[A_NUR],
    dm00 - dm11, dm12,
    half_rho * v[A_CX] * v[A_FRONTAL], half_rho * v[A_CY] * v[A_LATERAL],
    2.0 * half_rho * v[A_CN] * v[A_LATERAL] * v[A_LOA],
  };
  memcpy(h->coef, coef, sizeof(coef));
  d->plugin_data[instance] = (uintptr_t)h;
  return 0;
}

static void destroy(mjData* d, int instance) {
  free((Hull*)d->plugin_data[instance]);
  d->plugin_data[instance] = 0;
}

// mj_copyData: the destination gets its own copy (never the source's pointer: no double free).
static void copy(mjData* dest, const mjModel* m, const mjData* src, int instance) {
  const Hull* from = (const Hull*)src->plugin_data[instance];
  Hull* to = (Hull*)dest->plugin_data[instance];
  if (!to || to == from) {
    to = (Hull*)malloc(sizeof(Hull));
    if (!to) mju_error("dockbench.hydrodynamics: out of memory copying mjData");
  }
  if (from) memcpy(to, from, sizeof(Hull));
  dest->plugin_data[instance] = (uintptr_t)to;
}

static void reset(const mjModel* m, mjtNum* plugin_state, void* plugin_data, int instance) {
  disturbance_state(m, instance, plugin_state);
}

// qfrc_actuator at the hull's dofs x, y, yaw, to mj_fwdActuation's bits (own_actuators).
static void own_actuation(const mjModel* m, const mjData* d, const Hull* h, double* ax, double* ay, double* an) {
  double sx = 0.0, sy = 0.0, sn = 0.0;
  for (int k = 0; k < h->nown; k++) {
    int i = h->own[k];
    double f = m->actuator_gainprm[mjNGAIN * i] * d->act[m->actuator_actadr[i]];
    f += 0.0;  // the bias
    if (m->actuator_forcelimited[i]) {
      const mjtNum* range = m->actuator_forcerange + 2 * i;
      f = f < range[0] ? range[0] : (f > range[1] ? range[1] : f);
    }
    if (!f) continue;  // as mju_mulMatTVecSparse skips a zero force
    int row = m->actuator_outadr[i], adr = d->moment_rowadr[row], nnz = d->moment_rownnz[row];
    for (int e = adr; e < adr + nnz; e++) {
      int col = d->moment_colind[e];
      if (col == h->ix) {
        sx += d->actuator_moment[e] * f;
      } else if (col == h->iy) {
        sy += d->actuator_moment[e] * f;
      } else if (col == h->ir) {
        sn += d->actuator_moment[e] * f;
      }
    }
  }
  *ax = sx, *ay = sy, *an = sn;
}

static void compute(const mjModel* m, mjData* d, int instance, int capability_bit) {
  const Hull* h = (const Hull*)d->plugin_data[instance];
  if (!h || !(capability_bit & mjPLUGIN_PASSIVE)) return;
  // The acceleration solve needs the actuator forces of this state (own_actuators). Options that
  // change what mj_fwdActuation sums (actuation off, actuator groups off, sleeping) take its path.
  int own = h->nown >= 0 && !mjDISABLED(mjDSBL_ACTUATION) && !m->opt.disableactuator && !mjENABLED(mjENBL_SLEEP);
  if (h->leader && !(own && h->all_own)) mj_fwdActuation(m, d);  // MuJoCo recomputes the same values later
  const mjtNum* st = d->plugin_state + m->plugin_stateadr[instance];
  const double* q = h->coef;
  const double Xu = q[0], Xuu = q[1], Yv = q[2], Yvv = q[3], Yuv = q[4], Yur = q[5], Nr = q[6], Nrr = q[7],
               Nuv = q[8], Nur = q[9], cuv = q[10], d26 = q[11], kx = q[12], ky = q[13], kn = q[14];
  const double* K = h->K;
  const double* L = h->L;
  const int ix = h->ix, iy = h->iy, ir = h->ir;
  const mjtNum* f_act = d->qfrc_actuator;
  const mjtNum* f_app = d->qfrc_applied;
  mjtNum* f_pas = d->qfrc_passive;

  double psi = d->qpos[h->ipsi];
  double c = cos(psi), s = sin(psi);
  double qx = d->qvel[ix], qy = d->qvel[iy], r = d->qvel[ir];
  double ax, ay, an;
  if (own) {
    own_actuation(m, d, h, &ax, &ay, &an);
  } else {
    ax = f_act[ix], ay = f_act[iy], an = f_act[ir];
  }
  double Fx = ax + f_app[ix] + f_pas[ix];
  double Fy = ay + f_app[iy] + f_pas[iy];
  double Fn = an + f_app[ir] + f_pas[ir];
  double u = c * qx + s * qy, v = c * qy - s * qx;
  double cx = st[0], cy = st[1];
  double ur = u - (c * cx + s * cy), vr = v - (c * cy - s * cx);
  double au = fabs(ur);
  double fx = d26 * r * r - cuv * r * vr + (Xu + Xuu * au) * ur;
  double fy = (Yv + Yvv * fabs(vr)) * vr + au * (Yuv * vr + Yur * r) - cuv * ur * r;
  double fn = cuv * ur * vr + (Nr + Nrr * fabs(r)) * r + au * (Nuv * vr + Nur * r);
  double wx = st[2], wy = st[3];
  if (wx != 0.0 || wy != 0.0) {
    double urw = u - (c * wx + s * wy), vrw = v - (c * wy - s * wx);
    double V = hypot(urw, vrw);
    fx -= kx * V * urw;
    fy -= ky * V * vrw;
    fn -= kn * urw * vrw;
  }
  double bx = c * Fx + s * Fy, by = c * Fy - s * Fx;
  double ox = K[0] * fx + K[1] * fy + K[2] * fn + L[0] * bx + L[1] * by + L[2] * Fn;
  double oy = K[3] * fx + K[4] * fy + K[5] * fn + L[3] * bx + L[4] * by + L[5] * Fn;
  double on = K[6] * fx + K[7] * fy + K[8] * fn + L[6] * bx + L[7] * by + L[8] * Fn;
  f_pas[ix] = f_pas[ix] + c * ox - s * oy;
  f_pas[iy] = f_pas[iy] + s * ox + c * oy;
  f_pas[ir] = f_pas[ir] + on;
}

mjPLUGIN_LIB_INIT(dockbench_hydrodynamics) {
  mjpPlugin plugin;
  mjp_defaultPlugin(&plugin);
  plugin.name = "dockbench.hydrodynamics";
  plugin.capabilityflags = mjPLUGIN_PASSIVE;
  plugin.nattribute = N_ATTR;
  plugin.attributes = kAttributes;
  plugin.nstate = nstate;
  plugin.init = init;
  plugin.destroy = destroy;
  plugin.copy = copy;
  plugin.reset = reset;
  plugin.compute = compute;
  mjp_registerPlugin(&plugin);
}
