"""Sensors and actuators: observation noise statistics, the delay's exact shift, the task on the true
state, and the actuator faults (half thrust, a stuck azimuth)."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import envs
from envs import faults, sensors
from envs.episodes import DockingConfig


class _Sim:
    """The two attributes ObservationModel reads from a HarbourSimulation."""

    def __init__(self, n=1, berth=(0.0, 0.0, 0.0)):
        self.n, self._berth = n, np.asarray(berth, dtype=np.float64)


def _sensed(x=-120.0, y=40.0, psi=0.3, nu=(1.5, -0.2, 0.01)):
    """One hull's sensing of a fixed true state, in the arrays HarbourSimulation.observe fills."""
    pose, nu = np.array([[x, y, psi]]), np.array([nu])
    obs = np.zeros((1, 9))
    c, s = math.cos(psi), math.sin(psi)
    obs[0, :6] = [c * -x + s * -y, -s * -x + c * -y, -psi, *nu[0]]
    obs[0, 6:] = [0.0, 35.0, 1.2]
    return {"pose": pose, "nu": nu, "obs": obs}


def _samples(n_steps=20000, seed=0, **noise):
    model = sensors.ObservationModel(_Sim(), **noise)
    sensed = _sensed()
    model.draw(0, np.random.default_rng(seed))
    out = [model.reset(np.array([0]), sensed)[0].copy()]
    for t in range(1, n_steps):
        out.append(model.step(sensed, np.array([t]))[0].copy())
    return np.array(out) - sensed["obs"][0], model


def test_position_noise_has_the_datasheet_sigma_and_is_white():
    err, _ = _samples(position_noise=sensors.POSITION_NOISE)
    # x~, y~ are the berth in the body frame: an isotropic position error rotates into them unchanged
    for k in (0, 1):
        assert err[:, k].std() == pytest.approx(sensors.POSITION_NOISE, rel=0.03)
        assert abs(err[:, k].mean()) < 4 * sensors.POSITION_NOISE / math.sqrt(len(err))
        assert abs(np.corrcoef(err[1:, k], err[:-1, k])[0, 1]) < 0.03  # independent between steps
    assert abs(np.corrcoef(err[:, 0], err[:, 1])[0, 1]) < 0.03
    assert np.abs(err[:, 2:]).max() < 1e-12  # heading, velocities, l, d_o, bearing untouched


def test_heading_noise_and_bias():
    err, model = _samples(heading_noise=sensors.HEADING_NOISE, heading_bias=sensors.HEADING_BIAS, seed=3)
    bias = model.bias[0]
    assert 0 < abs(bias) <= sensors.HEADING_BIAS
    # psi~ = psi_berth - psi_measured: the error is minus the bias plus noise
    assert err[:, 2].mean() == pytest.approx(-bias, abs=4 * sensors.HEADING_NOISE / math.sqrt(len(err)))
    assert err[:, 2].std() == pytest.approx(sensors.HEADING_NOISE, rel=0.03)
    # the bias is drawn per episode within its bound
    biases = [_samples(10, seed=s, heading_bias=sensors.HEADING_BIAS)[1].bias[0] for s in range(200)]
    assert max(np.abs(biases)) <= sensors.HEADING_BIAS and np.std(biases) > 0.5 * sensors.HEADING_BIAS / math.sqrt(3)


def test_velocity_and_yaw_rate_noise():
    err, _ = _samples(velocity_noise=sensors.VELOCITY_NOISE, yaw_rate_noise=sensors.YAW_RATE_NOISE)
    for k, sigma in ((3, sensors.VELOCITY_NOISE), (4, sensors.VELOCITY_NOISE), (5, sensors.YAW_RATE_NOISE)):
        assert err[:, k].std() == pytest.approx(sigma, rel=0.03)
    assert np.abs(err[:, :3]).max() < 1e-12 and np.all(err[:, 6:] == 0.0)


def test_sensor_constants_follow_their_sources():
    sec = 1.0 / math.cos(math.radians(63.4393))
    assert sensors.POSITION_NOISE == pytest.approx(0.45 / math.sqrt(2))
    assert math.degrees(sensors.HEADING_NOISE) == pytest.approx(0.25 * sec) == pytest.approx(0.559, abs=1e-3)
    assert math.degrees(sensors.HEADING_BIAS) == pytest.approx(0.75 * sec)
    assert math.degrees(sensors.YAW_RATE_NOISE) * 60.0 == pytest.approx(0.5)


def _run(env_id, actions, seed=4, **kwargs):
    env = gym.make(env_id, **kwargs)
    obs, info = env.reset(seed=seed)
    out = {"obs": [obs], "pose": [], "reward": [], "outcome": []}
    for a in actions:
        o, r, te, tr, info = env.step(a)
        out["obs"].append(o), out["pose"].append(info["pose"]), out["reward"].append(r)
        out["outcome"].append(info["outcome"])
        if te or tr:
            break
    env.close()
    return {k: np.array(v) for k, v in out.items()}


def test_the_task_uses_the_true_state():
    """Same seed and actions: the sensor variant's hull moves, is rewarded and ends exactly as the calm
    one's; only what the agent sees differs (its navigation part: contact and obstacle range stay true)."""
    actions = np.random.default_rng(2).uniform(-1, 1, (80, 5))
    plain = _run("AsvDocking-v0", actions)
    for delay in (0, 2):
        noisy = _run("AsvDockingSensors-v0", actions, observation_delay=delay)
        for k in ("pose", "reward", "outcome"):
            np.testing.assert_array_equal(plain[k], noisy[k])
        diff = np.abs(plain["obs"] - noisy["obs"])
        assert diff[:, :6].max() > 0.05
        assert np.all(diff[:, 6:8] == 0.0) == (delay == 0)


@pytest.mark.parametrize("k", [1, 3])
def test_the_delay_shifts_observations_by_exactly_k_steps(k):
    actions = np.random.default_rng(8).uniform(-1, 1, (60, 5))
    plain = _run("AsvDocking-v0", actions)["obs"]
    late = _run("AsvDocking-v0", actions, observation_delay=k)["obs"]
    assert len(plain) == len(late) == 61
    for t in range(61):
        np.testing.assert_array_equal(late[t], plain[max(t - k, 0)])


def test_pooled_noise_is_the_generator_drawn_six_at_a_time():
    """The noise is drawn ObservationModel.POOL measurements at a time; what the agent sees must be
    the per-measurement draws ``standard_normal(6) * sigma`` of the episode's generator, across
    pool refills and a second episode (a fresh generator)."""
    sigma = dict(position_noise=0.3, heading_noise=0.01, velocity_noise=0.05, yaw_rate_noise=0.002)
    order = np.array([0.3, 0.3, 0.01, 0.05, 0.05, 0.002])
    model = sensors.ObservationModel(_Sim(), **sigma)
    sensed = _sensed(psi=0.0)  # true heading 0, berth at the origin (_Sim)
    steps = 3 * sensors.ObservationModel.POOL + 5
    for episode in range(2):
        model.draw(0, np.random.default_rng(40 + episode))
        # draw seeds the episode's noise generator with the first integer of the episode's one
        noise_rng = np.random.default_rng(int(np.random.default_rng(40 + episode).integers(2**63)))
        seen = [model.reset(np.array([0]), sensed)[0].copy()]
        seen += [model.step(sensed, np.array([t]))[0].copy() for t in range(1, steps)]
        want = np.array([noise_rng.standard_normal(6) * order for _ in range(steps)])
        got = np.array(seen)
        x, y = sensed["pose"][0, :2]
        for k in range(steps):  # eq. of sensors._measure, in its order
            xn, yn, psi = x + want[k, 0], y + want[k, 1], 0.0 + want[k, 2]
            c, s = math.cos(psi), math.sin(psi)
            assert got[k, 0] == c * (0.0 - xn) + s * (0.0 - yn)
            assert got[k, 1] == -s * (0.0 - xn) + c * (0.0 - yn)
        np.testing.assert_array_equal(got[:, 3:6], sensed["nu"][0] + want[:, 3:6])


def test_noise_is_seeded_per_episode():
    actions = np.zeros((20, 5))
    a, b = _run("AsvDockingSensors-v0", actions, seed=9), _run("AsvDockingSensors-v0", actions, seed=9)
    c = _run("AsvDockingSensors-v0", actions, seed=10)
    np.testing.assert_array_equal(a["obs"], b["obs"])
    assert not np.array_equal(a["obs"][5], c["obs"][5])


def test_batched_sensor_variant_steps_as_the_single_env():
    n, seed = 3, 30
    actions = np.random.default_rng(1).uniform(-1, 1, (15, n, 5))
    vec = envs.make_vec(n, "AsvDockingSensors-v0", hulls_per_model=2)
    vec.reset(seed=seed)
    runs = [_run("AsvDockingSensors-v0", actions[:, i], seed=seed + i) for i in range(n)]
    for t in range(15):
        obs = vec.step(actions[t])[0]
        for i in range(n):
            np.testing.assert_array_equal(obs[i], runs[i]["obs"][t + 1])
    vec.close()


def test_batched_reset_shows_the_sensor_view():
    vec = envs.make_vec(2, "AsvDockingSensors-v0")
    obs = vec.reset(seed=5)[0]
    for i in range(2):
        single = gym.make("AsvDockingSensors-v0")
        np.testing.assert_array_equal(obs[i], single.reset(seed=5 + i)[0])
        single.close()
    vec.close()


@pytest.mark.parametrize("kwargs, match", [
    (dict(position_noise=-0.1), r"position_noise must be a number in \[0, 10\] m"),
    (dict(heading_noise=1.0), r"heading_noise must be a number in \[0, 0.174533\] rad"),
    (dict(velocity_noise=float("nan")), "velocity_noise"),
    (dict(observation_delay=1.5), r"observation_delay must be an integer in \[0, 40\]"),
    (dict(observation_delay=41), r"\[0, 40\]"),
    (dict(observation_delay=True), "integer"),
    (dict(actuator_fault="jammed"), r"actuator_fault must be one of \['none', 'half_thrust', 'stuck'\]"),
    (dict(fault_azimuth="bow"), r"fault_azimuth must be one of \['port', 'starboard', 'random'\]"),
])
def test_bad_sensor_and_fault_settings_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        DockingConfig.from_kwargs(**kwargs)


# ---- actuator faults ---------------------------------------------------------------------------

def test_a_stuck_azimuth_does_not_move():
    actions = np.random.default_rng(3).uniform(-1, 1, (150, 5))
    for side, j in (("port", 3), ("starboard", 4)):
        env = gym.make("AsvDockingStuck-v0", fault_azimuth=side)
        env.reset(seed=12)
        angle = env.unwrapped.episodes.faults.angle[0]
        assert 0 < abs(angle) <= faults.STUCK_ANGLE_MAX
        alpha = []
        for a in actions:
            _, _, te, tr, info = env.step(a)
            alpha.append(info["thrusters"][3:].copy())
            if te or tr:
                break
        alpha = np.array(alpha)
        assert len(alpha) > 50
        assert np.abs(alpha[:, j - 3] - angle).max() < 1e-6  # stuck
        assert np.ptp(alpha[:, 4 - j]) > 0.5  # the other one slews as commanded
        env.close()


def test_half_thrust_limits_one_azimuth():
    env = gym.make("AsvDockingHalfThrust-v0", fault_azimuth="starboard")
    env.reset(seed=1)
    for a, expect in (([1.0, 1.0, 0.0, 0.0, 0.0], (100e3, 50e3)), ([-1.0, -1.0, 0.0, 0.0, 0.0], (-70e3, -35e3))):
        for _ in range(60):  # 15 s: the 1 s thrust lag has settled
            info = env.step(np.array(a))[4]
        np.testing.assert_array_equal(info["command"][:2], expect)
        np.testing.assert_allclose(info["thrusters"][:2], expect, rtol=1e-4)
    env.close()


def test_the_faulty_azimuth_is_drawn_per_episode():
    ep = DockingConfig.from_kwargs(actuator_fault="stuck").build(1)
    sides, angles = [], []
    for seed in range(60):
        ep.reset(np.array([0]), [np.random.default_rng(seed)])
        sides.append(int(ep.faults.side[0]))
        angles.append(ep.faults.angle[0])
        j = sides[-1]
        assert ep.sim.data.qpos[ep.sim.az_qpos_adr[0, j]] == angles[-1]  # the pod starts at its stuck angle
    assert 15 < sum(sides) < 45 and np.ptp(angles) > faults.STUCK_ANGLE_MAX
    ep.sim.close()
