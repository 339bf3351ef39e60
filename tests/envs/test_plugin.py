"""The ``dockbench.hydrodynamics`` engine plugin: built, loaded, and exactly the applier's forces.

The applier (``envs.hydrodynamics.HullHydrodynamics``) is the oracle: the plugin does its
operations in its order, so forces and trajectories must agree to the bit; both are checked
against Fossen's equations in ``tests/envs/test_physics.py`` (parametrised over the two paths).
"""

from __future__ import annotations

import copy
import math
import os

import mujoco
import mujoco.batch
import mujoco.rollout
import numpy as np
import pytest

import envs  # noqa: F401  (loads the plugin)
from envs import compose, hydrodynamics as hy, plugin, vessel
from envs.simulation import HarbourSimulation
from models import XML_DIR

SCENE = XML_DIR / "scene.xml"  # the packaged models (tests/common/test_common.py checks XML_DIR)
VESSEL = XML_DIR / "vessel.xml"
WEATHER = dict(current_speed=0.9, current_direction=2.5, wind_speed=14.0, wind_direction=-1.0)


def test_plugin_is_built_and_loaded_where_a_compiler_exists():
    """CI installs with a compiler: the plugin must be there, or every plugin test below would skip."""
    if plugin.find_compiler() is None:
        pytest.skip("no C compiler on this machine: the envs use the compiled kernel")
    assert plugin.AVAILABLE, plugin.REASON
    assert plugin.library_problem() is None


needs_plugin = pytest.mark.skipif(not plugin.AVAILABLE, reason=f"plugin unavailable: {plugin.REASON}")


def vessel_with_plugin(**weather) -> mujoco.MjModel:
    spec = mujoco.MjSpec.from_file(str(VESSEL))
    plugin.add_instances(spec, [""], **weather)
    return spec.compile()


def random_state(rng, m, d):
    d.qpos[:3] = rng.uniform(-50, 50), rng.uniform(-50, 50), rng.uniform(-4, 4)
    d.qvel[:3] = rng.uniform(-4, 6), rng.uniform(-2, 2), rng.uniform(-0.3, 0.3)
    d.qpos[3:5] = rng.uniform(-1.5, 1.5, 2)
    d.act[:3] = rng.uniform(-50, 100, 3)
    d.act[3:5] = d.qpos[3:5]
    d.ctrl[:5] = rng.uniform(-1, 1, 5) * [100, 100, 50, 0.4, 0.4]
    d.qfrc_applied[:3] = rng.normal(0, 2e4, 3)


def plugin_and_applier(mp, dp, mk, dk, h):
    """From the bare model's state in ``dk``: the plugin model's qfrc_passive, and the bare model's
    plus the applier's ``generalized_force`` (which reads MuJoCo's own qfrc_actuator)."""
    for name in ("qpos", "qvel", "act", "ctrl", "qfrc_applied"):
        getattr(dp, name)[:] = getattr(dk, name)
    mujoco.mj_fwdPosition(mk, dk)
    mujoco.mj_fwdVelocity(mk, dk)
    mujoco.mj_fwdActuation(mk, dk)
    expect = dk.qfrc_passive.copy()
    np.add.at(expect, h.dof_adr, h.generalized_force(dk))
    mujoco.mj_fwdPosition(mp, dp)
    mujoco.mj_fwdVelocity(mp, dp)
    return dp.qfrc_passive, expect


@needs_plugin
@pytest.mark.parametrize("weather", [{}, WEATHER], ids=["calm", "current+wind"])
def test_plugin_force_equals_applier_force_bit_for_bit(weather):
    """At random states (thrust, applied forces, current, wind), the plugin's share of qfrc_passive is
    the applier's ``generalized_force``, to the bit."""
    mp = vessel_with_plugin(**weather)
    mk = mujoco.MjModel.from_xml_path(str(VESSEL))
    dp, dk = mujoco.MjData(mp), mujoco.MjData(mk)
    h = hy.HullHydrodynamics(mk, [""], **weather)
    rng = np.random.default_rng(3)
    for _ in range(50):
        random_state(rng, mk, dk)
        got, expect = plugin_and_applier(mp, dp, mk, dk, h)
        assert np.array_equal(got, expect)
        assert np.abs(expect[:3]).max() > 1e3  # the forces are not trivially zero


def _extra_motor_on_x(spec):  # a stateless actuator on the hull: its forces are not summed by the plugin
    spec.add_actuator(name="push", target="x", trntype=mujoco.mjtTrn.mjTRN_JOINT, gainprm=[1.0] + [0.0] * 9)


def _extra_tendon_motor(spec):  # a tendon actuator: the plugin does not trace which dofs it reaches
    t = spec.add_tendon(name="turn")
    t.wrap_joint("yaw", 1.0)
    spec.add_actuator(name="twist", target="turn", trntype=mujoco.mjtTrn.mjTRN_TENDON, gainprm=[1.0] + [0.0] * 9)


def _force_limited_thrust(spec):  # force ranges clip the thrust: the plugin clips as MuJoCo does
    for a in spec.actuators:
        if a.name.endswith("_thrust"):
            a.forcelimited, a.forcerange = mujoco.mjtLimited.mjLIMITED_TRUE, [-20e3, 60e3]


def _no_actuation(m):
    m.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_ACTUATION


def _group_0_off(m):  # the thrusters' group
    m.opt.disableactuator = 1


@needs_plugin
@pytest.mark.parametrize("edit_spec, edit_model", [
    (None, None), (_extra_motor_on_x, None), (_extra_tendon_motor, None), (_force_limited_thrust, None),
    (None, _no_actuation), (None, _group_0_off)],
    ids=["thrusters", "motor-on-x", "tendon-motor", "force-limited", "actuation-off", "group-off"])
def test_plugin_sums_the_actuator_forces_as_mj_fwdActuation_does(edit_spec, edit_model):
    """The plugin needs the actuator forces on the hull before MuJoCo computes them. It sums them itself
    where the hull's actuators allow it (fixed gain on one activation, joint or site transmission) and
    calls mj_fwdActuation otherwise; either way its share of qfrc_passive is the applier's, which reads
    MuJoCo's own qfrc_actuator, to the bit."""
    specs = []
    for with_plugin in (True, False):
        spec = mujoco.MjSpec.from_file(str(VESSEL))
        if edit_spec is not None:
            edit_spec(spec)
        if with_plugin:
            plugin.add_instances(spec, [""], **WEATHER)
        specs.append(spec)
    mp, mk = (s.compile() for s in specs)
    for m in (mp, mk):
        if edit_model is not None:
            edit_model(m)
    dp, dk = mujoco.MjData(mp), mujoco.MjData(mk)
    h = hy.HullHydrodynamics(mk, [""], **WEATHER)
    rng = np.random.default_rng(5)
    for _ in range(40):
        random_state(rng, mk, dk)
        dk.ctrl[5:] = rng.uniform(-3e4, 3e4, mk.nu - 5)
        got, expect = plugin_and_applier(mp, dp, mk, dk, h)
        assert np.array_equal(got, expect)
    # the case is what it says: actuator forces on the hull, or none where actuation is off
    assert (np.abs(dk.qfrc_actuator[:3]).max() > 1e3) == (edit_model is None)
    if edit_spec is _force_limited_thrust:
        assert np.any(np.abs(dk.actuator_force[:3] - 1000.0 * dk.act[:3]) > 1.0)  # some thrust clipped


@needs_plugin
@pytest.mark.parametrize("pushed", [None, 0, 2], ids=["all-summed-here", "first-hull-pushed", "last-hull-pushed"])
def test_hulls_of_one_model_get_their_actuator_forces_whichever_way_each_takes(pushed):
    """Three hulls in one harbour model. A motor on one hull's x slide makes that hull read MuJoCo's
    qfrc_actuator (mj_fwdActuation, called once, by the first instance) while the others may sum
    their own: every hull's force is still the applier's, to the bit."""
    n = 3
    prefixes = [compose.hull_prefix(i, n) for i in range(n)]
    models = []
    for with_plugin in (True, False):
        spec = compose.build_spec("trondheim", n_hulls=n, hydrodynamics_plugin=with_plugin)
        if pushed is not None:
            spec.add_actuator(name="push", target=prefixes[pushed] + "x", trntype=mujoco.mjtTrn.mjTRN_JOINT,
                              gainprm=[1.0] + [0.0] * 9)
        models.append(compose.compile_spec(spec))
    mp, mk = models
    dp, dk = mujoco.MjData(mp), mujoco.MjData(mk)
    h = hy.HullHydrodynamics(mk, prefixes)
    mk.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
    mp.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
    rng = np.random.default_rng(8)
    for _ in range(20):
        dk.qvel[:] = rng.uniform(-1, 1, mk.nv)
        dk.act[:] = rng.uniform(-50, 100, mk.na)
        dk.ctrl[:] = rng.uniform(-3e4, 3e4, mk.nu)
        got, expect = plugin_and_applier(mp, dp, mk, dk, h)
        assert np.array_equal(got, expect)
    assert mk.nu == 5 * n + (pushed is not None)  # the motor is there
    assert np.abs(dk.qfrc_actuator[h.dof_adr]).min() > 1.0  # every hull is driven


@needs_plugin
def test_plugin_acceleration_is_fossens_from_the_pure_functions():
    """ν̇ from MuJoCo with the plugin equals ``hydrodynamics.body_acceleration`` (Fossen's equation
    from the pure force functions) at random states, to round-off."""
    m = vessel_with_plugin(**WEATHER)
    d = mujoco.MjData(m)
    rng = np.random.default_rng(11)
    for _ in range(30):
        random_state(rng, m, d)
        d.qfrc_applied[:] = 0.0
        d.qvel[3:5] = 0.0
        mujoco.mj_forward(m, d)
        psi = d.qpos[2]
        c, s = math.cos(psi), math.sin(psi)
        nu = np.array([c * d.qvel[0] + s * d.qvel[1], -s * d.qvel[0] + c * d.qvel[1], d.qvel[2]])
        w = np.array([c * d.qacc[0] + s * d.qacc[1], -s * d.qacc[0] + c * d.qacc[1], d.qacc[2]])
        nu_dot = w + np.array([nu[2] * nu[1], -nu[2] * nu[0], 0.0])
        tau = hy.thruster_force(d.act[:3] * 1000.0, d.qpos[3:5])
        ref = hy.body_acceleration(nu, psi, tau, current_speed=WEATHER["current_speed"],
                                   current_direction=WEATHER["current_direction"],
                                   wind_speed=WEATHER["wind_speed"], wind_direction=WEATHER["wind_direction"])
        np.testing.assert_allclose(nu_dot, ref, rtol=1e-7, atol=1e-9 * np.abs(ref).max())


@needs_plugin
def test_plain_mj_step_on_scene_xml_decays_and_reaches_top_speed():
    """models/xml/scene.xml with plain mujoco: no thrust, the speed decays; 2 x 100 kN, 12.5 kn ± 2 %."""
    m = mujoco.MjModel.from_xml_path(str(SCENE))
    d = mujoco.MjData(m)
    x = m.joint("x").dofadr[0]
    d.qvel[x] = 3.0
    speeds = []
    for _ in range(20):
        for _ in range(20):  # 1 s
            mujoco.mj_step(m, d)
        speeds.append(d.qvel[x])
    assert np.all(np.diff(speeds) < 0) and speeds[-1] < 0.6 * 3.0
    m.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT  # 2.5 km straight run: quays out of the way
    d = mujoco.MjData(m)
    d.ctrl[m.actuator("port_thrust").id] = d.ctrl[m.actuator("starboard_thrust").id] = 100.0
    for _ in range(8000):  # 400 s
        mujoco.mj_step(m, d)
    assert abs(d.qvel[x] - vessel.TOP_SPEED) < 0.02 * vessel.TOP_SPEED
    assert abs(vessel.TOP_SPEED / vessel.KNOT - 12.5) < 1e-12


def test_scene_xml_declares_the_plugin_with_the_vessels_constants():
    """The committed scene carries the instance the composer writes (from envs/vessel.py), nothing by hand."""
    text = SCENE.read_text()
    assert f'<plugin plugin="{plugin.NAME}">' in text
    for key, value in plugin.instance_config("hull").items():
        assert f'<config key="{key}" value="{value}"/>' in text
    assert float(plugin.instance_config("hull")["N_rdot"]) == vessel.GUNNERUS.added_mass.N_rdot


@needs_plugin
def test_env_steps_the_same_with_plugin_and_kernel():
    """The env's compiled control step with the plugin gives the compiled kernel's trajectory to the bit."""
    runs = {}
    for physics in ("plugin", "kernel"):
        env = envs.make_vec(4, physics=physics, hulls_per_model=2, threads=1, **{
            k: v for k, v in WEATHER.items()})
        obs, _ = env.reset(seed=5)
        rng = np.random.default_rng(1)
        trace = [obs]
        for _ in range(120):
            obs, reward, term, trunc, info = env.step(rng.uniform(-1, 1, (4, 5)))
            trace.append(obs)
            trace.append(reward)
        assert env.chunks[0].sim.physics == physics
        runs[physics] = np.concatenate([np.ravel(t) for t in trace])
        env.close()
    assert np.array_equal(runs["plugin"], runs["kernel"])


@needs_plugin
def test_threads_change_no_trajectory():
    """The batched env on 1 and 2 threads (chunks stepped in parallel): the same arrays, bit for bit."""
    out = []
    for threads in (1, 2):
        env = envs.make_vec(6, hulls_per_model=2, threads=threads)
        assert env.threads == threads
        obs, _ = env.reset(seed=9)
        rng = np.random.default_rng(2)
        trace = [obs]
        for _ in range(80):
            obs, reward, *_ = env.step(rng.uniform(-1, 1, (6, 5)))
            trace += [obs, reward]
        out.append(np.concatenate([np.ravel(t) for t in trace]))
        env.close()
    assert np.array_equal(out[0], out[1])


@needs_plugin
def test_weather_is_plugin_state_set_at_run_time_and_restored_by_reset():
    sim = HarbourSimulation(2, physics="plugin", **WEATHER)
    m, d = sim.model, sim.data
    adr = plugin.state_addresses(m, sim.prefixes)
    cur = WEATHER["current_speed"] * np.array([math.cos(WEATHER["current_direction"]),
                                               math.sin(WEATHER["current_direction"])])
    np.testing.assert_array_equal(d.plugin_state[adr[1]:adr[1] + 2], cur)
    sim.hydro.set_disturbance(wind_speed=0.0, hulls=[1])  # reaches the plugin state too
    assert np.all(d.plugin_state[adr[1] + 2:adr[1] + 4] == 0.0)
    assert np.any(d.plugin_state[adr[0] + 2:adr[0] + 4] != 0.0)
    mujoco.mj_resetData(m, d)  # back to the weather the instances were declared with
    np.testing.assert_array_equal(d.plugin_state[adr[1]:adr[1] + 2], cur)
    assert np.any(d.plugin_state[adr[1] + 2:adr[1] + 4] != 0.0)
    plugin.set_disturbance(m, d, sim.prefixes, current_speed=[0.0, 1.0], current_direction=math.pi / 2)
    np.testing.assert_array_equal(d.plugin_state[adr[0]:adr[0] + 4], [0.0, 0.0, 0.0, 0.0])
    assert d.plugin_state[adr[1] + 1] == 1.0
    with pytest.raises(ValueError, match="current_speed must be >= 0"):
        plugin.set_disturbance(m, d, sim.prefixes, current_speed=-1.0)
    sim.close()


@needs_plugin
def test_models_with_and_without_the_plugin_do_not_disturb_each_other():
    """Interleaved stepping of a plugin model and a bare one equals stepping each alone: the bare
    hull glides at constant speed, the other slows down."""
    def fresh():
        mp, mb = vessel_with_plugin(), mujoco.MjModel.from_xml_path(str(VESSEL))
        dp, db = mujoco.MjData(mp), mujoco.MjData(mb)
        dp.qvel[0] = db.qvel[0] = 3.0
        return (mp, dp), (mb, db)

    (mp, dp), (mb, db) = fresh()
    for _ in range(200):
        mujoco.mj_step(mp, dp)
        mujoco.mj_step(mb, db)
    (mp2, dp2), (mb2, db2) = fresh()
    for _ in range(200):
        mujoco.mj_step(mp2, dp2)
    for _ in range(200):
        mujoco.mj_step(mb2, db2)
    assert np.array_equal(dp.qvel, dp2.qvel) and np.array_equal(db.qvel, db2.qvel)
    assert db.qvel[0] == 3.0 and dp.qvel[0] < 2.5


@needs_plugin
@pytest.mark.parametrize("key, value, message", [
    ("X_udot", "79320.59", "'X_udot' must be <= 0"),  # a negative added mass
    ("Y_v", "nan", "'Y_v' must be a finite number"),
    ("N_rr", "heavy", "'N_rr' must be a finite number"),
    ("wind_speed", "-3", "'wind_speed' must be >= 0"),
    ("N_vdot", "1.0", "Y_rdot and N_vdot must be equal"),
])
def test_bad_instance_attribute_fails_compilation_with_a_clear_message(key, value, message):
    text = SCENE.read_text().replace(f'<config key="{key}" value="{plugin.instance_config("hull")[key]}"/>',
                                     f'<config key="{key}" value="{value}"/>')
    assert value in text
    with pytest.raises(ValueError, match=message):
        mujoco.MjModel.from_xml_string(text.replace('file="vessel.xml"', f'file="{VESSEL}"')
                                       .replace('file="harbour_trondheim.xml"',
                                                f'file="{SCENE.parent / "harbour_trondheim.xml"}"'))


@needs_plugin
def test_negative_body_mass_is_refused():
    """A hull whose mass and armature leave M_RB + M_A indefinite is refused when its data is made."""
    m = vessel_with_plugin()
    m.dof_M0[:3] = m.dof_armature[:3] - 2e9  # the rigid body M_RB = M0 - armature: negative mass
    with pytest.raises(mujoco.FatalError, match=r"M_RB \+ M_A of body 'hull' is not positive definite"):
        mujoco.MjData(m)


@needs_plugin
def test_mujoco_batch_and_rollout_step_it_as_a_loop_does():
    """mujoco.batch (2 threads) and mujoco.rollout give the bits of a loop of mj_step on one MjData."""
    m = vessel_with_plugin(**WEATHER)
    n, steps = 4, 60
    rng = np.random.default_rng(4)
    starts = []
    ref = []
    for _ in range(n):
        d = mujoco.MjData(m)
        d.qvel[:3] = rng.uniform(-3, 5), rng.uniform(-1, 1), rng.uniform(-0.2, 0.2)
        d.ctrl[:3] = rng.uniform(-50, 100, 3)
        starts.append(d)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    state0 = np.array([_state(m, d, spec) for d in starts])
    ctrl = np.array([d.ctrl.copy() for d in starts])
    for d in starts:
        d2 = copy.copy(d)  # mj_copyData: the plugin's own copy
        for _ in range(steps):
            mujoco.mj_step(m, d2)
        ref.append(d2.qvel[:3].copy())
    ref = np.array(ref)
    b = mujoco.batch.Batch(m, n, nthread=2)
    qpos, qvel, bctrl = b.bind("qpos"), b.bind("qvel"), b.bind("ctrl")
    for i, d in enumerate(starts):
        qpos[i], qvel[i], bctrl[i] = d.qpos, d.qvel, d.ctrl
    b.step(nstep=steps)
    assert np.array_equal(b.bind("qvel")[:, :3], ref)
    datas = [mujoco.MjData(m) for _ in range(2)]
    state, _ = mujoco.rollout.rollout(m, datas, state0, np.repeat(ctrl[:, None], steps, 1), nstep=steps)
    qvel_adr = mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_TIME | mujoco.mjtState.mjSTATE_QPOS)
    assert np.array_equal(state[:, -1, qvel_adr:qvel_adr + 3], ref)


def _state(m, d, spec):
    out = np.empty(mujoco.mj_stateSize(m, spec))
    mujoco.mj_getState(m, d, out, spec)
    return out


def test_library_from_another_source_is_refused(tmp_path):
    fake = tmp_path / "libfake.so"
    fake.write_bytes(b"\0ELF..." + b"dockbench-hydrodynamics-source-sha256:" + b"0" * 64 + b"\0")
    assert "another version" in plugin.library_problem(fake)
    assert "not built" in plugin.library_problem(tmp_path / "missing.so")


def test_build_without_a_compiler_says_what_to_install(tmp_path, monkeypatch):
    monkeypatch.delenv("CC", raising=False)
    monkeypatch.setenv("PATH", str(tmp_path))
    with pytest.raises(plugin.PluginBuildError, match="apt-get install gcc"):
        plugin.build(tmp_path / "lib.so")
    assert not list(tmp_path.iterdir())  # nothing half-written


@pytest.mark.skipif(plugin.find_compiler() is None, reason="no C compiler")
def test_build_is_reproducible_and_atomic(tmp_path):
    out = plugin.build(tmp_path / "lib.so", force=True)
    assert plugin.library_problem(out) is None
    assert [p.name for p in tmp_path.iterdir()] == ["lib.so"]
    assert os.access(out, os.R_OK)


def test_plugin_unavailable_kernel_path_still_works():
    """``physics="kernel"`` never needs the plugin; the model then declares no instance."""
    sim = HarbourSimulation(1, physics="kernel")
    assert sim.physics == "kernel" and not plugin.has_instances(sim.model)
    with pytest.raises(ValueError, match="physics must be one of"):
        HarbourSimulation(1, physics="gpu")
    sim.close()
    assert compose.build_scene().nplugin == 0


def test_mass_inverse_gives_lapacks_bits_for_gunnerus():
    """K's inverse comes from one written-out elimination (shared by the plugin's C); for Gunnerus it is
    np.linalg.inv's to the bit, so K (and every trajectory) is what it was with LAPACK."""
    m = mujoco.MjModel.from_xml_path(str(VESSEL))
    h = hy.HullHydrodynamics(m, [""])
    M = np.diag([h.rigid_mass, h.rigid_mass, h.rigid_inertia]) + h.params.added_mass.matrix()
    assert np.array_equal(hy.mass_inverse(M), np.linalg.inv(M))
    np.testing.assert_allclose(hy.mass_inverse(M) @ M, np.eye(3), atol=1e-15)
    with pytest.raises(ValueError, match="surge decoupled"):
        hy.mass_inverse(np.ones((3, 3)))
