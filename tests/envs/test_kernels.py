"""The compiled control step (``_kernels.control_step`` / ``physics_step``) against the Python path.

The Python path (``HarbourSimulation.step_python``, ``DockingEpisodes.step_python``: the
bindings' mj_step1/mj_step2 around the hydrodynamics callback) is the reference; the
compiled one must give the same trajectory to the bit, through contacts, crashes,
resets, current and wind, for one hull and for several in one model.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from envs import _kernels
from envs.episodes import DockingConfig

pytestmark = pytest.mark.skipif(not _kernels.AVAILABLE, reason="libmujoco not loadable through ctypes")


def test_compiled_path_is_available():
    """The struct layout from mujoco.introspect matched the live bindings (else the envs run the slow path)."""
    assert _kernels.STEP_AVAILABLE
    assert _kernels.LAYOUT is not None and _kernels.LAYOUT.dtype == np.int64


def _aimed_starts(episodes, rng):
    """Random starts, turned towards the nearest obstacle at 3 m/s: contacts and crashes come soon."""
    sim = episodes.sim
    starts = []
    for h in range(sim.n):
        start = sim.sample_start(rng, h, **episodes.start_kwargs)
        _, point = sim.nearest_obstacle([h])
        start[2] = math.atan2(point[0, 1] - start[1], point[0, 0] - start[0]) + 0.2 * h
        start[3] = 3.0
        starts.append(start)
    return starts


def _run(config, n, compiled, steps=240, seed=3):
    episodes = config.build(n)
    rng = np.random.default_rng(seed)
    starts = _aimed_starts(episodes, rng)
    episodes.reset(np.arange(n), [np.random.default_rng(seed + 1 + h) for h in range(n)], starts)
    act_rng = np.random.default_rng(seed + 100)
    out, flags, far = [], [], 0
    sim = episodes.sim
    for _ in range(steps):
        a = act_rng.uniform(-1.0, 1.0, (n, 5))
        a[:, :2] = np.abs(a[:, :2])  # ahead, nearly straight: into the quays
        a[:, 2:] *= 0.2
        far += bool(sim.observe()["obstacle_distance"].min() > sim.contact_margin)
        res = episodes.step(a) if compiled else episodes.step_python(a)
        out.append(res)
        flags.append(sim.model.opt.disableflags)
        ended = np.flatnonzero(episodes.done)
        if ended.size:
            episodes.reset(ended, [np.random.default_rng(seed + 7 + int(h)) for h in ended])
    state = np.concatenate([sim.data.qpos, sim.data.qvel, sim.data.act, sim.data.ctrl])
    sim.close()
    return out, flags, far, state


@pytest.mark.parametrize("n, disturbance", [
    (1, {}),
    (1, {"current_speed": 0.5, "current_direction": 0.8, "wind_speed": 12.0, "wind_direction": -0.6}),
    (3, {"current_speed": 0.4, "current_direction": -2.0, "wind_speed": 8.0, "wind_direction": 2.5}),
])
def test_control_step_equals_python_path_bit_for_bit(n, disturbance):
    config = DockingConfig(**disturbance)
    fast, fast_flags, far, fast_state = _run(config, n, compiled=True)
    ref, ref_flags, far_ref, ref_state = _run(config, n, compiled=False)
    assert far == far_ref and 0 < far < len(ref)  # both branches: contacts skipped and contacts checked
    crashes = sum(int((r.outcome == 2).sum()) for r in ref)
    assert crashes >= 1  # the contact marking ran and ended episodes
    assert fast_flags == ref_flags  # opt.disableflags restored after every step
    for k, (a, b) in enumerate(zip(fast, ref)):
        for name, x, y in zip(a._fields, a, b):
            assert x.dtype == y.dtype and x.shape == y.shape, (k, name)
            assert np.array_equal(x, y, equal_nan=True), f"step {k}: {name} differs: {x} vs {y}"
    assert np.array_equal(fast_state, ref_state)


@pytest.mark.parametrize("physics", ["kernel", "plugin"])
@pytest.mark.parametrize("env_id", ["AsvDockingStorm-v0", "AsvDockingSensors-v0", "AsvDockingStuck-v0",
                                    "AsvDockingHalfThrust-v0", "AsvDockingVagenWeather-v0"])
def test_gusts_faults_and_sensors_inside_the_compiled_step_equal_their_python_parts(env_id, physics):
    """The compiled step runs the variant's gusts, faults and sensor model itself; the Python
    path runs ``EpisodeWeather``, ``ActuatorFaults`` and ``ObservationModel`` (the reference).
    Same results to the bit over 150 steps of 3 hulls: pools used up and refilled (64 rows),
    the delay line wrapped, episodes ended and reset with their new weather and faults."""
    import envs
    from envs import plugin

    if physics == "plugin" and not plugin.AVAILABLE:
        pytest.skip("the engine plugin is not built")
    config = DockingConfig.from_kwargs(**envs.VARIANTS[env_id])
    fast, ref = (config.build(3, physics) for _ in range(2))
    for ep in (fast, ref):
        ep.reset(np.arange(3), [np.random.default_rng(h) for h in range(3)])
    rng = np.random.default_rng(1)
    given, resets = [], 0
    for k in range(150):
        a = rng.uniform(-1, 1, (3, 5))
        given.append(a.copy())
        got, want = fast.step(a), ref.step_python(a)
        assert np.array_equal(a, given[-1])  # the caller's actions are not the faulted ones
        for name, x, y in zip(got._fields, got, want):
            assert x.dtype == y.dtype and np.array_equal(x, y), f"step {k}: {name} differs"
        ended = np.arange(3) if k == 99 else np.flatnonzero(fast.done)  # and every hull, after 100 steps
        if ended.size:
            resets += ended.size
            for ep in (fast, ref):
                ep.reset(ended, [np.random.default_rng(100 + k + int(h)) for h in ended])
    assert resets >= 3
    if fast.sensors is not None:
        assert fast.sensors.delay > 0 or fast.sensors.noisy
        np.testing.assert_array_equal(fast.sensors.used, ref.sensors.used)
    if fast.weather is not None:
        np.testing.assert_array_equal(fast.sim.hydro._wind, ref.sim.hydro._wind)
        assert np.any(fast.weather._speed != fast.weather.mean_wind[:, 0])  # gusts moved the wind
    if physics == "plugin":
        np.testing.assert_array_equal(fast.sim.data.plugin_state, ref.sim.data.plugin_state)


def test_physics_step_equals_step_python_and_sees_disturbance_changes():
    """``set_disturbance`` after construction reaches the compiled step (arrays updated in place)."""
    sims = [DockingConfig().build(1).sim for _ in range(3)]
    start = None
    for sim in sims:
        if start is None:
            start = sim.sample_start(np.random.default_rng(0), 0, max_distance=300.0, min_distance=100.0,
                                     clearance=40.0, max_surge=2.0, max_sway=0.0, max_yaw_rate=0.0)
        sim.set_state([0], start[None])
        sim.refresh()
        sim.observe()
    fast, ref, calm = sims
    for sim in (fast, ref):
        sim.hydro.set_disturbance(current_speed=1.0, current_direction=1.0, wind_speed=15.0, wind_direction=2.0)
    act = np.array([[0.6, 0.4, 0.2, 0.3, -0.2]])
    for _ in range(40):
        for sim in sims:
            sim.command_actions(act, np.zeros(1, dtype=bool))
        fast.step()
        calm.step()
        ref.step_python()
        for sim in sims:
            sim.observe()
        assert np.array_equal(fast.data.qpos, ref.data.qpos) and np.array_equal(fast.data.qvel, ref.data.qvel)
    assert not np.allclose(fast.data.qpos[fast.qpos_adr[0]], calm.data.qpos[calm.qpos_adr[0]], atol=1e-3)
    for sim in sims:
        sim.close()


def test_contact_marking_reads_mujoco_contacts():
    """A hull placed into a quay, another in open water: the compiled step marks only the first,
    as the Python path does (the contact pushes the hull out within the step, so the mark
    comes from the substeps' contacts, read from d->contact through the struct layout)."""
    sims = [DockingConfig().build(2).sim for _ in range(2)]
    for sim in sims:
        start = sim.sample_start(np.random.default_rng(1), 1, max_distance=300.0, min_distance=100.0,
                                 clearance=60.0, max_surge=0.0, max_sway=0.0, max_yaw_rate=0.0)
        _, point = sim.nearest_obstacle([1])
        sim.set_state([0, 1], np.array([[point[0, 0], point[0, 1], 0.0, 0.0, 0.0, 0.0], start]))
        sim.refresh()
        assert sim.data.ncon > 0 and sim.observe()["obstacle_distance"][0] < 0
    fast, ref = sims
    fast.step()
    ref.step_python()
    assert fast.contact.tolist() == [True, False] == ref.contact.tolist()
    assert np.array_equal(fast.data.qpos, ref.data.qpos) and fast.data.ncon == ref.data.ncon
    for sim in sims:
        sim.close()


def test_gym_env_step_equals_python_path(monkeypatch):
    """AsvDocking-v0 through the compiled step (reused arrays) and through the Python path: same
    observations, rewards and info, across a crash and the reset after it."""
    from envs.docking import AsvDockingEnv

    envs_ = [AsvDockingEnv(wind_speed=10.0, wind_direction=1.0) for _ in range(2)]
    for env in envs_:
        obs, info = env.reset(seed=4)
        _, point = env.sim.nearest_obstacle()
        start = info["start"].copy()
        start[2] = math.atan2(point[0, 1] - start[1], point[0, 0] - start[0])
        start[3] = 3.0
        env.reset(options={"start": start})
    rng = np.random.default_rng(0)
    ended = 0
    for _ in range(150):
        a = rng.uniform(-1, 1, 5).astype(np.float32)
        a[:2] = np.abs(a[:2])
        a[2:] *= 0.2
        results = []
        for env, compiled in zip(envs_, (True, False)):
            monkeypatch.setattr(_kernels, "STEP_AVAILABLE", compiled)
            results.append(env.step(a))
        (o1, r1, te1, tr1, i1), (o2, r2, te2, tr2, i2) = results
        assert np.array_equal(o1, o2) and r1 == r2 and te1 == te2 and tr1 == tr2
        assert i1.keys() == i2.keys()
        for k in i1:
            assert np.array_equal(i1[k], i2[k]), k
        if te1 or tr1:
            ended += 1
            for env in envs_:
                env.reset()
    assert ended >= 1
    for env in envs_:
        env.close()


def test_simulation_refuses_copies():
    """A deep copy would keep the original's addresses (and step it): refused loudly."""
    import copy
    import pickle

    sim = DockingConfig().build(1).sim
    with pytest.raises(TypeError, match="cannot be copied"):
        copy.deepcopy(sim)
    with pytest.raises(TypeError, match="cannot be copied"):
        pickle.dumps(sim)
    sim.close()


@pytest.mark.parametrize("name", ["trondheim", "basin", "vagen"])
def test_compiled_point_in_polygon_answers_as_the_numpy_test(name):
    """The start sampler's compiled even-odd test against ``geometry.point_in_polygon`` for every
    polygon of each harbour (its water and each obstacle): random points over the bounds, and points
    at the vertices' own x and y levels, where the ray meets vertices and horizontal edges."""
    from envs import geometry
    from envs.harbour import HARBOURS

    h = HARBOURS[name]
    rng = np.random.default_rng(2)
    xmin, ymin, xmax, ymax = h.bounds
    for poly in [h.water_polygon, *h.obstacle_polygons]:
        poly = np.ascontiguousarray(poly, dtype=np.float64)
        pts = np.column_stack([rng.uniform(xmin, xmax, 3000), rng.uniform(ymin, ymax, 3000)])
        level = np.column_stack([rng.uniform(xmin, xmax, len(poly)), poly[:, 1]])
        pts = np.concatenate([pts, level, poly, poly + [0.5, 0.0]])
        expect = geometry.point_in_polygon(pts, poly)
        got = np.array([_kernels.inside_polygon(x, y, poly) for x, y in pts])
        assert np.array_equal(got, expect)
        assert 0 < expect.sum() < len(pts)  # both answers occur


def test_set_state_places_hulls_as_numpy_indexing_would_and_refuses_other_indices():
    """The compiled set_state: the pose, the world-frame velocity from the body frame (the C
    library's cos and sin), zeroed lags and references; negative indices count from the end
    as NumPy's do, and an index outside [-n, n) is refused before anything is written."""
    from envs.simulation import HarbourSimulation

    sim = HarbourSimulation(3)
    d = sim.data
    d.act[:] = 7.0
    start = np.array([-120.0, 60.0, 2.3, 3.0, -0.4, 0.05])
    sim.set_state([-1], start[None])
    x, y, psi, u, v, r = start
    c, s = math.cos(psi), math.sin(psi)
    assert np.array_equal(d.qpos[sim.qpos_adr[2]], [x, y, psi])
    assert np.array_equal(d.qvel[sim.dof_adr[2]], [c * u - s * v, s * u + c * v, r])
    assert np.all(d.act[sim.thrust_actadr[2]] == 0.0) and np.all(d.act[sim.slew_actadr[2]] == 0.0)
    assert np.all(d.act[sim.thrust_actadr[:2]] == 7.0)  # the other hulls are untouched
    before = d.qpos.copy()
    with pytest.raises(IndexError, match=r"hull indices must lie in \[-3, 2\]"):
        sim.set_state([0, 3], np.zeros((2, 6)))
    assert np.array_equal(d.qpos, before)
    sim.close()
