"""Weather drawn per episode: the NORSOK gust spectrum, the gust time series against it, the draws,
their reproducibility, and that the gusts reach both physics paths."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import envs
from envs import weather
from envs.episodes import DockingConfig


def test_norsok_spectrum_against_hand_values():
    # U = 10 m/s, z = 10 m, f = 0.01 Hz: x = 1.72, S = 320 / (1 + 1.72^0.468)^(5/(3 * 0.468)), by hand 16.765
    assert weather.norsok_spectrum(0.01, 10.0) == pytest.approx(16.765, rel=1e-4)
    # the low-frequency plateau is 320 (U/10)^2 (z/10)^0.45
    assert weather.norsok_spectrum(1e-16, 20.0) == pytest.approx(320.0 * 4.0, rel=1e-4)
    assert weather.norsok_spectrum(1e-16, 10.0, height=20.0) == pytest.approx(320.0 * 2.0**0.45, rel=1e-4)
    # tends to f^(-5/3) (Kolmogorov's inertial range) at high frequency
    f = np.array([1e4, 2e4])
    s = weather.norsok_spectrum(f, 10.0)
    assert math.log(s[1] / s[0]) / math.log(2.0) == pytest.approx(-5.0 / 3.0, abs=0.01)
    assert np.all(weather.norsok_spectrum(f, 0.0) == 0.0)
    with pytest.raises(ValueError, match="mean_speed"):
        weather.norsok_spectrum(f, -1.0)


@pytest.mark.parametrize("mean", [5.0, 10.0, 20.0])
def test_gust_series_has_the_norsok_spectrum(mean):
    """Over one period (600 s, the grid's resolution) the periodogram of the sampled series equals
    S(f_k) on every frequency of the band and is zero off it."""
    dt, n = 0.25, 2400
    freqs, df = weather.gust_frequencies(n * dt)
    assert df == pytest.approx(1 / 600) and freqs[0] == pytest.approx(weather.GUST_F_MIN)
    assert freqs[-1] == pytest.approx(weather.GUST_F_MAX)
    phases = np.random.default_rng(7).uniform(0, 2 * np.pi, freqs.size)
    v = weather.gust_series(mean, phases, dt, n)
    X = np.fft.rfft(v)
    periodogram = 2.0 * np.abs(X) ** 2 / (n**2 * df)  # one-sided PSD, (m/s)^2/Hz
    bins = np.rint(freqs / df).astype(int)
    np.testing.assert_allclose(periodogram[bins], weather.norsok_spectrum(freqs, mean), rtol=1e-8)
    off = np.setdiff1d(np.arange(len(X)), bins)
    assert periodogram[off].max() < 1e-12 * periodogram[bins].max()
    # so the series' variance is the spectrum's integral over the band, and its mean zero
    assert v.var() == pytest.approx(np.sum(weather.norsok_spectrum(freqs, mean) * df), rel=1e-9)
    assert abs(v.mean()) < 1e-9


def test_gust_strength_matches_the_documented_values():
    freqs, df = weather.gust_frequencies(375.0)
    for mean, sigma in ((10.0, 0.91), (20.0, 2.35)):
        assert math.sqrt(np.sum(weather.norsok_spectrum(freqs, mean) * df)) == pytest.approx(sigma, abs=0.005)


def test_gusts_per_episode_are_seeded_and_applied_every_step():
    env = gym.make("AsvDockingStorm-v0", max_episode_steps=40)
    winds = []
    for seed in (3, 3, 4):
        env.reset(seed=seed)
        ep = env.unwrapped.episodes
        hydro = env.unwrapped.sim.hydro
        mean, direction = ep.weather.mean_wind[0]
        applied = []
        for t in range(30):
            env.step(np.zeros(5))
            applied.append(hydro._speed_dir["wind"][0].copy())
        applied = np.array(applied)
        # step t ran under mean + v_g(t dt), towards the episode's direction
        np.testing.assert_array_equal(applied[:, 0], np.maximum(mean + ep.weather.gust[0, :30], 0.0))
        assert np.all(applied[:, 1] == direction)
        assert applied[:, 0].std() > 0.1  # gusts, not a constant wind
        winds.append(applied)
    np.testing.assert_array_equal(winds[0], winds[1])  # same seed, same gusts
    assert not np.array_equal(winds[0], winds[2])
    env.close()


def test_drawn_weather_lies_in_the_variant_ranges():
    config = DockingConfig.from_kwargs(**envs.VARIANTS["AsvDockingStorm-v0"])
    ep = config.build(1)
    cur, wind = [], []
    for seed in range(300):
        ep.reset(np.array([0]), [np.random.default_rng(seed)])
        cur.append(ep.weather.current_now[0].copy())
        wind.append(ep.weather.mean_wind[0].copy())
        np.testing.assert_array_equal(ep.sim.hydro._speed_dir["current"][0], cur[-1])
    cur, wind = np.array(cur), np.array(wind)
    for arr, (lo, hi) in ((cur, (0.75, 1.5)), (wind, (10.0, 20.0))):
        assert lo <= arr[:, 0].min() < lo + 0.05 * (hi - lo) and hi - 0.05 * (hi - lo) < arr[:, 0].max() <= hi
        assert np.all(np.abs(arr[:, 1]) <= math.pi)
        # every direction: each quadrant gets about a quarter of the draws
        quadrant = np.histogram(arr[:, 1], bins=4, range=(-math.pi, math.pi))[0]
        assert quadrant.min() > 50
    ep.sim.close()


def test_weather_draws_leave_the_starts_alone():
    """Drawn after the start: a weather variant starts where the calm one does, seed for seed."""
    calm, storm = gym.make("AsvDocking-v0"), gym.make("AsvDockingStorm-v0")
    for seed in (0, 11):
        np.testing.assert_array_equal(calm.reset(seed=seed)[1]["start"], storm.reset(seed=seed)[1]["start"])
    calm.close(), storm.close()


@pytest.mark.skipif(not envs._plugin.AVAILABLE, reason="the engine plugin is not built")
def test_gusts_reach_both_physics_paths_to_the_bit():
    rng = np.random.default_rng(5)
    actions = rng.uniform(-1, 1, (60, 5))
    runs = {}
    for physics in ("plugin", "kernel"):
        env = gym.make("AsvDockingWeather-v0", physics=physics)
        obs = [env.reset(seed=21)[0]]
        obs += [env.step(a)[0] for a in actions]
        runs[physics] = np.array(obs)
        env.close()
    np.testing.assert_array_equal(runs["plugin"], runs["kernel"])
    calm = gym.make("AsvDocking-v0")
    calm_obs = [calm.reset(seed=21)[0]] + [calm.step(a)[0] for a in actions]
    assert np.abs(np.array(calm_obs)[-1, :2] - runs["kernel"][-1, :2]).max() > 0.1  # the weather moved the hull
    calm.close()


@pytest.mark.parametrize("kwargs, match", [
    (dict(current_speed_range=(0.0, 2.0), current_direction_range=(0.0, 1.0)), r"0 <= low <= high <= 1.5 m/s"),
    (dict(wind_speed_range=(5.0, 25.0), wind_direction_range=(0.0, 1.0)), r"<= 20 m/s"),
    (dict(wind_speed_range=(5.0, 2.0), wind_direction_range=(0.0, 1.0)), r"low <= high"),
    (dict(wind_speed_range=(5.0, 10.0)), "go together"),
    (dict(current_direction_range=(0.0, 1.0)), "go together"),
    (dict(wind_speed=5.0, wind_speed_range=(5.0, 10.0), wind_direction_range=(0.0, 1.0)), "not both"),
    (dict(wind_speed_range=(5.0, 10.0), wind_direction_range=(-7.0, 0.0)), r"-6.28319 <= low"),
    (dict(wind_speed_range=(5.0, 10.0), wind_direction_range=(-4.0, 4.0)), "at most 2 pi"),
    (dict(wind_speed_range="windy", wind_direction_range=(0.0, 1.0)), r"\(low, high\)"),
    (dict(wind_gusts="yes"), "True or False"),
    (dict(current_speed=1.6), r"current_speed must be <= 1.5 m/s"),
    (dict(wind_speed=21.0), r"wind_speed must be <= 20 m/s"),
])
def test_bad_weather_settings_are_refused_naming_the_range(kwargs, match):
    with pytest.raises(ValueError, match=match):
        DockingConfig.from_kwargs(**kwargs)


def test_ranges_from_json_lists_are_the_same_config():
    a = DockingConfig.from_kwargs(**envs.VARIANTS["AsvDockingWeather-v0"])
    b = DockingConfig.from_kwargs(**{k: list(v) if isinstance(v, tuple) else v
                                     for k, v in envs.VARIANTS["AsvDockingWeather-v0"].items()})
    assert a == b and isinstance(b.wind_speed_range, tuple)


@pytest.mark.parametrize("physics", ["kernel", "plugin"])
def test_the_gusts_fast_path_sets_what_set_disturbance_sets(physics):
    from envs import plugin
    from envs.simulation import HarbourSimulation

    if physics == "plugin" and not plugin.AVAILABLE:
        pytest.skip("the engine plugin is not built")
    sims = [HarbourSimulation(3, physics=physics, wind_speed=8.0, wind_direction=0.3) for _ in range(2)]
    speed = np.array([0.0, 5.25, 17.125])
    sims[0].hydro.set_disturbance(wind_speed=speed)
    sims[1].hydro.set_wind_speeds(speed)
    a, b = (s.hydro for s in sims)
    assert np.array_equal(a._wind, b._wind) and np.array_equal(a._wind_on, b._wind_on)
    assert np.array_equal(sims[0].data.plugin_state, sims[1].data.plugin_state)
    assert not b._wind_on[0] and b._wind[2, 0] == 17.125 * math.cos(0.3)
    for bad in (np.array([1.0, -0.5, 2.0]), np.array([1.0, np.nan, 2.0]), np.array([np.inf, 1.0, 1.0]), speed[:2]):
        with pytest.raises(ValueError, match="3 finite values >= 0 m/s"):
            b.set_wind_speeds(bad)
