"""The batched env's ``physics="batch"``: every model's substeps run by ``mujoco.batch``.

The reference is the plugin path (``physics="plugin"``), which steps each model's own MjData
with ``mj_step1``/``mj_step2``: the batch runs the same model's ``mj_step`` on the same state,
so every array the env returns must be the same to the bit, crashes, autoresets, gusts, faults,
sensor noise and models of several harbours included. The contact sensors that carry the
substeps' contacts out of the batch are checked against MuJoCo's own contact list.
"""

from __future__ import annotations

import mujoco
import mujoco.batch
import numpy as np
import pytest

import envs
from envs import _kernels, compose, plugin
from envs.simulation import HarbourSimulation

pytestmark = pytest.mark.skipif(not (plugin.AVAILABLE and _kernels.STEP_AVAILABLE),
                                reason=f"needs the plugin ({plugin.REASON}) and the compiled step")


def trace(env, steps: int, seed: int) -> tuple[np.ndarray, int, int]:
    """Every array the env returns over ``steps`` random-action steps, flattened; crashes; resets."""
    n = env.num_envs
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    out, crashes, ends = [obs.ravel()], 0, 0
    for _ in range(steps):
        obs, reward, terminated, truncated, info = env.step(rng.uniform(-1, 1, (n, 5)))
        out += [obs.ravel(), reward, terminated, truncated, info["reward_terminal"], info["berth_distance"],
                info["thrusters"].ravel(), info["pose"].ravel()]
        crashes += int(np.sum(info["outcome"] == "crashed"))
        ends += int(np.sum(terminated | truncated))
    env.close()
    return np.concatenate([np.asarray(a, dtype=np.float64) for a in out]), crashes, ends


@pytest.mark.parametrize("threads", [1, 2])
def test_batch_steps_the_bits_of_the_plugin_path(threads):
    """40 vessels: models of 16, 16 and 8 hulls (two layouts, two batches); random actions crash
    some, others time out after 100 steps, and the ended episodes reset."""
    ref, crashes, ends = trace(envs.make_vec(40, physics="plugin", threads=1, max_episode_steps=100), 250, 5)
    env = envs.make_vec(40, physics="batch", threads=threads, max_episode_steps=100)
    assert env.batched_physics
    batches = [b for share in env._compiled.batches for b, _ in share]
    # one thread: the two 16-hull models in one batch, the 8-hull model (another layout) in its
    # own; two threads: models 0 and 2 on one, model 1 on the other, each its own batches
    assert sorted(b.nsim for b in batches) == ([1, 2] if threads == 1 else [1, 1, 1])
    assert len(env._compiled.batches) == threads
    assert all(isinstance(b, mujoco.batch.Batch) and b.nthread == 1 for b in batches)
    got, *_ = trace(env, 250, 5)
    assert crashes > 0 and ends > crashes  # contacts and resets were exercised
    assert np.array_equal(ref, got)


@pytest.mark.parametrize("env_id", ["AsvDockingStorm-v0", "AsvDockingStuck-v0", "AsvDockingSensors-v0"])
def test_batch_steps_the_hard_variants_as_the_plugin_path_does(env_id):
    """Gusts (the plugin state rewritten every step), a stuck pod, navigation noise and delay."""
    ref, *_ = trace(envs.make_vec(20, env_id, physics="plugin", hulls_per_model=8, threads=1), 120, 2)
    got, *_ = trace(envs.make_vec(20, env_id, physics="batch", hulls_per_model=8, threads=2), 120, 2)
    assert np.array_equal(ref, got)


def test_batch_steps_a_mix_of_harbours_as_the_plugin_path_does():
    """Models of two harbours (two MjData layouts, so two batches) in one env."""
    ids = ["AsvDocking-v0", "AsvDockingVagenWeather-v0"]
    ref, *_ = trace(envs.make_mixed_vec(16, ids, physics="plugin", hulls_per_model=4, threads=1), 100, 8)
    env = envs.make_mixed_vec(16, ids, physics="batch", hulls_per_model=4, threads=2)
    assert sum(len(share) for share in env._compiled.batches) == 2  # the two harbours, one thread's each
    got, *_ = trace(env, 100, 8)
    assert np.array_equal(ref, got)


def test_contact_sensors_report_the_hulls_that_mujoco_finds_touching():
    """After every mj_step, hull i's contact sensor is non-zero exactly when d.contact holds a
    contact of hull i's geom with an obstacle (what the env's kernel marks)."""
    sim = HarbourSimulation(3, physics="batch")
    m, d = sim.model, sim.data
    centre = sim.obstacle_centre[0]
    # hull 0 driven into the first obstacle, hull 1 beside it, hull 2 in open water
    sim.set_state(np.arange(3), np.array([[centre[0] - 40.0, centre[1], 0.0, 6.0, 0.0, 0.0],
                                          [centre[0] + 5.0, centre[1] + 5.0, 1.0, 0.0, 2.0, 0.2],
                                          [0.0, 0.0, 0.0, 1.0, 0.0, 0.0]]))
    mujoco.mj_forward(m, d)
    touched = np.zeros(3, dtype=bool)
    for _ in range(400):
        mujoco.mj_step(m, d)
        marks = np.zeros(3, dtype=bool)
        for c in d.contact[:d.ncon]:
            for g, other in ((c.geom1, c.geom2), (c.geom2, c.geom1)):
                if sim.geom_hull[g] >= 0 and sim.geom_is_obstacle[other]:
                    marks[sim.geom_hull[g]] = True
        assert np.array_equal(d.sensordata[sim.hull_contact_sensor] > 0, marks)
        touched |= marks
    assert touched[0] or touched[1]  # the check saw contacts, not only their absence
    sim.close()


def test_contact_sensors_are_named_per_hull_and_checked():
    m = compose.build_scene(n_hulls=2, contact_sensors=True)
    names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_SENSOR, i) for i in range(m.nsensor)]
    assert names == ["hull0/contact", "hull1/contact"]
    assert compose.build_scene(n_hulls=2).nsensor == 0
    with pytest.raises(ValueError, match="contact_sensors must be True or False"):
        compose.build_scene(n_hulls=2, contact_sensors=1)


def test_batch_physics_is_refused_where_it_cannot_run():
    with pytest.raises(ValueError, match="physics must be one of"):
        HarbourSimulation(1, physics="batched")
    env = envs.make_vec(4, physics="plugin")
    with pytest.raises(ValueError, match="physics='batch'"):
        env._compiled.use_batch(1)
    env.close()
