"""The docking task as a dm_control environment (envs.dm_docking, envs.dm_physics): dm_env's
conformance tests, the gymnasium env's trajectories to the bit, independent environments."""

from __future__ import annotations

import math
import unittest

import dm_env
import gymnasium as gym
import numpy as np
import pytest
from dm_env import test_utils

import envs
from envs import dm_docking, dm_physics, plugin

needs_plugin = pytest.mark.skipif(not plugin.AVAILABLE, reason=f"plugin unavailable: {plugin.REASON}")

# The berth is at the origin facing east (+x). Starts 60 m and 40 m east of it and 25 m to its
# north, heading east at 0.5 m/s: the scripted controller (bench.scripted) turns and docks
# from the first in ~540 steps and runs into the quay from the second in ~100.
DOCKING_START = [60.0, 25.0, 0.0, 0.5, 0.0, 0.0]
CRASHING_START = [40.0, 25.0, 0.0, 0.5, 0.0, 0.0]


def _pair(variant: str):
    """The gymnasium env of ``variant`` and its dm_control twin."""
    return gym.make(dm_docking.VARIANTS[variant]), dm_docking.load(variant)


def _same_run(genv, denv, start, policy, max_steps: int) -> tuple[str, int]:
    """Reset both envs to ``start`` and step them with the actions ``policy(gymnasium observation,
    k)``; assert every observation, reward and episode end agree to the bit. (outcome, steps)."""
    sim = genv.unwrapped.sim
    obs, info = genv.reset(options={"start": start})
    denv.task.set_start(start)
    ts = denv.reset()
    assert ts.first()
    np.testing.assert_array_equal(denv.physics.weather(), sim.data.plugin_state[:4])
    np.testing.assert_array_equal(denv.physics.water_bounds(), genv.unwrapped.episodes.bounds)
    np.testing.assert_array_equal(denv.task.start, info["start"])
    # sim.observe() senses the current state again (the same values): the float64 observation
    # behind the gymnasium env's float32 one
    np.testing.assert_array_equal(ts.observation["observation"], sim.observe()["obs"][0])
    np.testing.assert_array_equal(ts.observation["observation"].astype(np.float32), obs)
    for k in range(max_steps):
        action = policy(obs, k)
        obs, reward, terminated, truncated, info = genv.step(action)
        ts = denv.step(action)
        o = ts.observation
        assert np.array_equal(o["observation"], sim.observe()["obs"][0]), f"step {k}"
        assert np.array_equal(o["observation"].astype(np.float32), obs)
        assert ts.reward == reward, f"step {k}: reward {ts.reward!r} != {reward!r}"
        np.testing.assert_array_equal(o["pose"], info["pose"])
        np.testing.assert_array_equal(o["thrusters"], info["thrusters"])
        assert o["berth_distance"] == info["berth_distance"]
        np.testing.assert_array_equal(denv.task.command, info["command"])
        assert denv.task.reward_terms == {t: info[f"reward_{t}"] for t in envs.task.REWARD_TERMS}
        assert denv.task.outcome == info["outcome"]
        assert ts.last() == (terminated or truncated)
        if ts.last():
            assert ts.discount == (0.0 if terminated else 1.0)
            break
        assert ts.discount == 1.0
    return denv.task.outcome, k + 1


@needs_plugin
def test_a_crash_then_a_dock_are_the_gymnasium_envs_trajectories_to_the_bit():
    from bench.scripted import ScriptedDockingController

    genv, denv = _pair("calm")
    controller = ScriptedDockingController(genv.unwrapped.sim.model)
    outcome, steps = _same_run(genv, denv, CRASHING_START, lambda obs, k: controller(obs), 400)
    assert outcome == "crashed" and steps > 50
    # the second episode of both: the gymnasium env resets only the hull's state, dm_control all of MjData
    outcome, steps = _same_run(genv, denv, DOCKING_START, lambda obs, k: controller(obs), 800)
    assert outcome == "docked" and steps > 300
    genv.close()


@needs_plugin
@pytest.mark.parametrize("variant", ["current", "wind"])
def test_random_actions_in_weather_give_the_gymnasium_trajectory(variant):
    rng = np.random.default_rng(7)
    actions = np.clip(rng.normal(0.3, 0.6, (300, 5)), -1.2, 1.2)  # a few out of range: clipped alike
    start = [-150.0, 120.0, -0.7, 1.5, 0.2, 0.005]
    genv, denv = _pair(variant)
    outcome, steps = _same_run(genv, denv, start, lambda obs, k: actions[k], len(actions))
    assert steps >= 100, outcome
    genv.close()


def _record(env, actions) -> np.ndarray:
    """One row per step: every observation entry, the reward and the step count."""
    rows = []
    for a in actions:
        ts = env.step(a)
        rows.append(np.hstack([*ts.observation.values(), ts.reward or 0.0, env.task.steps]))
    return np.array(rows)


@needs_plugin
def test_two_environments_in_one_process_do_not_disturb_each_other():
    start = [-150.0, 120.0, -0.7, 1.5, 0.2, 0.005]
    actions = np.clip(np.random.default_rng(3).normal(0.4, 0.5, (200, 5)), -1, 1)
    alone = {}
    for variant in ("calm", "wind"):
        env = dm_docking.load(variant)
        env.task.set_start(start)
        env.reset()
        alone[variant] = _record(env, actions)
    calm, windy = dm_docking.load("calm"), dm_docking.load("wind")
    for env in (calm, windy):
        env.task.set_start(start)
        env.reset()
    together = {"calm": [], "wind": []}
    for a in actions:
        for name, env in (("calm", calm), ("wind", windy)):
            together[name].append(_record(env, [a])[0])
    for variant in ("calm", "wind"):
        np.testing.assert_array_equal(np.array(together[variant]), alone[variant])
    assert not np.array_equal(alone["calm"], alone["wind"])  # the wind does act
    assert np.all(calm.physics.weather() == 0.0) and np.any(windy.physics.weather() != 0.0)


@needs_plugin
def test_a_copy_made_mid_episode_steps_on_as_the_original():
    env = dm_docking.load("wind")
    env.task.set_start([-150.0, 120.0, -0.7, 1.5, 0.2, 0.005])
    env.reset()
    for _ in range(10):
        env.step(np.array([0.9, 0.7, 0.3, 0.5, -0.2]))  # thrust and azimuths under way
    twin = env.physics.copy()
    for _ in range(8):
        env.physics.step(5)
        twin.step(5)
    for name in ("qpos", "qvel", "act", "plugin_state"):
        np.testing.assert_array_equal(getattr(twin.data, name), getattr(env.physics.data, name))


@needs_plugin
def test_docked_at_the_berth_ends_with_discount_zero_and_the_time_limit_with_one():
    env = dm_docking.load("calm", environment_kwargs={"time_limit": 1.0})  # 4 control steps
    x, y, psi = env.physics.berth_pose()
    env.task.set_start([x, y, psi, 0.0, 0.0, 0.0])
    env.reset()
    ts = env.step(np.zeros(5))
    assert ts.last() and ts.discount == 0.0 and env.task.outcome == "docked"
    assert env.task.reward_terms["terminal"] == env.task.config.task.r_docked
    env.task.set_start([-150.0, 120.0, -0.7, 1.5, 0.2, 0.005])
    ts = env.reset()
    steps = [env.step(np.zeros(5)) for _ in range(4)]
    assert [s.step_type for s in steps] == [dm_env.StepType.MID] * 3 + [dm_env.StepType.LAST]
    assert steps[-1].discount == 1.0 and env.task.outcome == "timeout"
    assert env.step(np.zeros(5)).first()  # dm_control resets after the last step


@needs_plugin
def test_random_starts_come_from_the_gymnasium_envs_sampler():
    env = dm_docking.load("calm", random=11)
    env.reset()
    drawn = env.task.start
    oracle = envs.episodes.DockingConfig().build(1, physics="kernel")
    expected = oracle.sim.sample_start(np.random.RandomState(11), 0, **oracle.start_kwargs)
    np.testing.assert_array_equal(drawn, expected)
    assert oracle.sim.start_problem(0, drawn, clearance=15.0) is None
    second = env.reset()
    assert not np.array_equal(env.task.start, drawn) and second.first()


@needs_plugin
def test_bad_start_and_bad_actions_are_refused_with_the_allowed_range():
    env = dm_docking.load("calm")
    with pytest.raises(ValueError, match="allowed"):
        env.task.set_start([-300.0, -300.0, 0.0, 0.0, 0.0, 0.0])  # outside the harbour's bounds
    with pytest.raises(ValueError, match="speed"):
        env.task.set_start([-150.0, 120.0, 0.0, 20.0, 0.0, 0.0])
    env.reset()
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan, 0, 0, 0, 0]))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(4))
    with pytest.raises(ValueError, match="variant"):
        dm_docking.load("storm")


@needs_plugin
def test_accessors_read_by_name_agree_with_the_observation():
    env = dm_docking.load("current")
    env.task.set_start([-150.0, 120.0, 2.9, 2.0, -0.3, 0.01])
    env.reset()
    for _ in range(20):
        ts = env.step(np.array([0.8, 0.6, -0.3, 0.4, 0.2]))
    p, o = env.physics, ts.observation
    np.testing.assert_array_equal(p.pose(), o["pose"])
    np.testing.assert_array_equal(p.body_velocity(), o["observation"][3:6])
    np.testing.assert_array_equal(p.thruster_state(), o["thrusters"])
    d_o, point = p.nearest_obstacle()
    assert d_o == o["observation"][7] and np.all(np.isfinite(point))
    x, y, psi = p.pose()
    bearing = math.atan2(point[1] - y, point[0] - x) - psi
    assert math.isclose(math.remainder(bearing - o["observation"][8], 2 * math.pi), 0.0, abs_tol=1e-12)
    assert p.obstacle_contact() is False and o["observation"][6] == 0.0
    # the query through the bindings is the compiled one
    compiled = envs._kernels.AVAILABLE
    try:
        envs._kernels.AVAILABLE = False
        d_py, point_py = p.nearest_obstacle()
    finally:
        envs._kernels.AVAILABLE = compiled
    assert d_py == d_o and np.array_equal(point_py, point)
    np.testing.assert_allclose(p.weather()[:2], 0.5 * np.array([math.cos(math.pi / 4), math.sin(math.pi / 4)]))


@needs_plugin
def test_legacy_step_off_gives_the_same_trajectory():
    start = [-150.0, 120.0, -0.7, 1.5, 0.2, 0.005]
    actions = np.clip(np.random.default_rng(5).normal(0.4, 0.5, (60, 5)), -1, 1)
    runs = []
    for legacy in (True, False):
        env = dm_docking.load("wind", environment_kwargs={"legacy_step": legacy})
        env.task.set_start(start)
        env.reset()
        runs.append(_record(env, actions))
    np.testing.assert_array_equal(runs[0], runs[1])


@needs_plugin
def test_map_camera_renders_an_image():
    if dm_physics.RENDERING_PROBLEM is not None:
        pytest.skip(dm_physics.RENDERING_PROBLEM)
    env = dm_docking.load("calm", random=0)
    env.reset()
    try:
        image = env.physics.render(96, 128, camera_id="map")
    except RuntimeError as error:  # no OpenGL context could be made in this process
        pytest.skip(f"rendering unavailable: {error}")
    try:
        assert image.shape == (96, 128, 3) and image.dtype == np.uint8
        assert image.std() > 1.0  # water, quays and the hull, not one flat colour
    finally:
        env.physics.free()  # its OpenGL context now, not at interpreter exit


def test_without_the_plugin_load_says_why(monkeypatch):
    monkeypatch.setattr(plugin, "AVAILABLE", False)
    monkeypatch.setattr(plugin, "REASON", "not built (test)")
    monkeypatch.setattr(plugin, "load", lambda *args: False)
    with pytest.raises(RuntimeError, match=r"dockbench\.hydrodynamics.*not built \(test\)"):
        dm_docking.load("calm")


@unittest.skipIf(not plugin.AVAILABLE, f"plugin unavailable: {plugin.REASON}")
class DmEnvConformance(test_utils.EnvironmentTestMixin, unittest.TestCase):
    """dm_env's own contract tests; 5 s episodes (20 steps) so that episode ends are checked too."""

    def make_object_under_test(self):
        return dm_docking.load("wind", random=0, environment_kwargs={"time_limit": 5.0})

    def make_action_sequence(self):
        rng = np.random.default_rng(0)
        for _ in range(50):
            yield rng.uniform(-1.0, 1.0, 5)


@unittest.skipIf(not plugin.AVAILABLE, f"plugin unavailable: {plugin.REASON}")
class DmEnvConformanceFlat(DmEnvConformance):
    """The same with ``flat_observation`` (one concatenated array), ending in crashes: full ahead
    from 25 m off the quay heading south for it (contact after ~20 steps)."""

    def make_object_under_test(self):
        env = dm_docking.load("calm", environment_kwargs={"flat_observation": True})
        env.task.set_start([40.0, 25.0, -math.pi / 2, 3.0, 0.0, 0.0])
        return env

    def make_action_sequence(self):
        for _ in range(60):
            yield np.array([1.0, 1.0, 0.0, 0.0, 0.0])
