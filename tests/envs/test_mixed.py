"""The mixed batched env (domain randomisation): each model is one variant, and each vessel
steps exactly as that variant's single env does."""

import gymnasium as gym
import numpy as np
import pytest

import envs
from envs.batched import AsvDockingVectorEnv

IDS = ["AsvDocking-v0", "AsvDockingPir1Slip-v0", "AsvDockingWeather-v0", "AsvDockingHalfThrust-v0"]
HULLS = 2  # hulls per model: small models keep the test short


def test_each_vessel_steps_as_its_variants_single_env():
    n = HULLS * len(IDS) * 2  # two rounds of the variants
    vec = envs.make_mixed_vec(n, IDS, hulls_per_model=HULLS, max_episode_steps=60)
    assert [c.berth for c in vec.chunk_configs] == [None, "pir1_slip", None, None] * 2
    assert vec.chunk_of.tolist() == np.repeat(np.arange(n // HULLS), HULLS).tolist()
    seed = 7
    obs_v, _ = vec.reset(seed=seed)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, size=(40, n, 5)).astype(np.float32)
    traj, rewards, ended = [obs_v], [], np.full(n, 40)
    for t in range(40):
        obs_v, r, term, trunc, _ = vec.step(actions[t])
        traj.append(obs_v)
        rewards.append(r)
        ended[(term | trunc) & (ended == 40)] = t + 1
    checked = 0
    for i in range(n):
        env_id = IDS[(i // HULLS) % len(IDS)]
        single = gym.make(f"envs:{env_id}", max_episode_steps=60).unwrapped
        obs, _ = single.reset(seed=seed + i)
        np.testing.assert_array_equal(obs, traj[0][i], err_msg=f"vessel {i} ({env_id}) start")
        for t in range(ended[i]):
            obs, r, term, trunc, _ = single.step(actions[t, i])
            np.testing.assert_allclose(obs, traj[t + 1][i], rtol=1e-6, atol=1e-5, err_msg=f"vessel {i} step {t + 1}")
            assert r == pytest.approx(rewards[t][i], rel=1e-6, abs=1e-6)
            checked += 1
        single.close()
    assert checked > n * 10
    # the variants really differ: the slip berth's vessels see another berth
    assert vec.vessel_harbour(HULLS).berth.name != vec.vessel_harbour(0).berth.name
    assert vec.vessel_config(3 * HULLS).actuator_fault == "half_thrust"
    vec.close()


def test_bad_mixes_are_refused():
    with pytest.raises(ValueError, match="unknown: \\['AsvDockingNope-v0'\\]"):
        envs.make_mixed_vec(16, ["AsvDocking-v0", "AsvDockingNope-v0"])
    with pytest.raises(ValueError, match="multiple of hulls_per_model x len\\(mix\\) = 16 x 2"):
        envs.make_mixed_vec(48, ["AsvDocking-v0", "AsvDockingWind-v0"])
    with pytest.raises(ValueError, match="share one control step"):
        AsvDockingVectorEnv(4, hulls_per_model=2, mix=[{}, {"frame_skip": 4}])
    with pytest.raises(ValueError, match="non-empty list of keyword-argument dicts"):
        AsvDockingVectorEnv(4, hulls_per_model=2, mix=[])


def test_weather_faults_and_sensors_step_as_their_single_envs_on_two_threads():
    """The batched step runs the models' weather and faults before the compiled physics of all
    models and their sensor models after it: each vessel still sees what its single env sees,
    noise and delay included, and one thread or two give the same bits."""
    ids = ["AsvDockingSensors-v0", "AsvDockingStuck-v0", "AsvDockingVagenWeather-v0", "AsvDocking-v0"]
    n, steps, seed = HULLS * len(ids), 30, 11
    actions = np.random.default_rng(1).uniform(-1, 1, size=(steps, n, 5)).astype(np.float32)
    runs = []
    for threads in (1, 2):
        vec = envs.make_mixed_vec(n, ids, hulls_per_model=HULLS, max_episode_steps=60, threads=threads)
        assert vec.threads == threads
        traj = [vec.reset(seed=seed)[0]]
        traj += [vec.step(a)[0] for a in actions]
        runs.append(np.array(traj))
        vec.close()
    np.testing.assert_array_equal(runs[0], runs[1])
    for i in range(n):
        env_id = ids[i // HULLS]
        single = gym.make(f"envs:{env_id}", max_episode_steps=60).unwrapped
        obs, _ = single.reset(seed=seed + i)
        np.testing.assert_array_equal(obs, runs[1][0, i], err_msg=f"vessel {i} ({env_id}) start")
        for t in range(steps):
            obs, _, term, trunc, _ = single.step(actions[t, i])
            np.testing.assert_allclose(obs, runs[1][t + 1, i], rtol=1e-6, atol=1e-5,
                                       err_msg=f"vessel {i} ({env_id}) step {t + 1}")
            if term or trunc:
                break
        single.close()
