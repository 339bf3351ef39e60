"""The monitor: eq. 8 attributions equal lmt's explain, the alarm fires exactly past the threshold,
and a logged episode reads back."""

import math

import numpy as np
import pytest

from bench import monitor as mon
from envs import vessel
from lmt import LinearModelTree


def _states(n, seed):
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(-150, 150, (n, 2)), rng.uniform(-math.pi, math.pi, n),
                            rng.normal(0, 1, (n, 2)), rng.normal(0, 0.05, n), np.zeros(n),
                            rng.uniform(0, 80, n), rng.uniform(-math.pi, math.pi, n)])


@pytest.fixture(scope="module")
def tree():
    X = _states(3000, 0)
    # A piecewise-linear, partly saturating teacher in normalised action units.
    Y = np.column_stack([np.tanh(X[:, 0] / 80), np.tanh(X[:, 1] / 60), 0.5 * np.sin(X[:, 2]),
                         np.clip(X[:, 1] / 100 - X[:, 3], -1.5, 1.5), np.where(X[:, 7] < 30, -0.5, 0.4)])
    return LinearModelTree(max_leaves=16, min_samples_leaf=40, random_state=0).fit(X, Y)


def test_attributions_and_action_equal_lmt(tree):
    m = mon.Monitor(tree)
    X = _states(300, 1)
    A = np.random.default_rng(2).uniform(-1, 1, (300, 5))
    ref_attr = tree.explain(X)
    ref_y = np.clip(tree.predict(X), -1, 1)
    ref_leaf = tree.apply(X)
    for i in range(len(X)):
        m.step(X[i], A[i])
        np.testing.assert_allclose(m.attr, ref_attr[i], rtol=0, atol=1e-12)
        np.testing.assert_allclose(m.tree_action, ref_y[i], rtol=0, atol=1e-12)
        assert m.leaf == ref_leaf[i]
        assert m.rules() == tree.decision_rules(X[i])
        assert m.path()[-1] == tree.leaf_node_[m.leaf] and m.path()[0] == 0


@pytest.mark.parametrize("units", mon.UNITS)
def test_alarm_fires_exactly_past_threshold(tree, units):
    thr = np.array([10.0, 15.0, 5.0, 20.0, 8.0]) if units == "physical" else np.array([0.1, 0.2, 0.05, 0.3, 0.15])
    m = mon.Monitor(tree, threshold=thr, units=units)
    X = _states(400, 3)
    y = np.clip(tree.predict(X), -1, 1)
    A = y + np.random.default_rng(4).normal(0, 0.12, (400, 5))  # near the tree: some alarm, some not
    to_units = (lambda a: vessel.action_to_command(a) * vessel.OUTPUT_SCALE) if units == "physical" \
        else (lambda a: np.clip(a, -1, 1))
    dev = to_units(y) - to_units(A)  # independent of the kernel: the env's own conversion
    fired = 0
    for i in range(len(X)):
        any_alarm = m.step(X[i], A[i])
        np.testing.assert_allclose(m.deviation, dev[i], rtol=1e-12, atol=1e-9)
        np.testing.assert_array_equal(m.alarms, np.abs(dev[i]) > thr)
        assert any_alarm == bool(np.any(np.abs(dev[i]) > thr)) == m.alarm
        fired += any_alarm
    assert 0 < fired < len(X)
    assert 0 < (np.abs(dev) > thr).sum() < dev.size


def test_alarm_boundary_is_strict(tree):
    x = _states(1, 5)[0]
    y = np.clip(tree.predict(x[None])[0], -1, 1)
    m = mon.Monitor(tree, threshold=[0.25, 0.25, 0.25, 0.25, 0.25], units="normalised")
    p = y.copy()
    p[0] = y[0] - 0.25 if y[0] > -0.75 else y[0] + 0.25  # exactly the threshold: no alarm
    p[1] = y[1] - 0.2500001 if y[1] > -0.7 else y[1] + 0.2500001  # just past it: alarm
    m.step(x, p)
    assert m.alarms.tolist()[:2] == [abs(y[0] - p[0]) > 0.25, True]
    m2 = mon.Monitor(tree, threshold=[math.inf, 0, 0, 0, 0], units="normalised")
    m2.step(x, -np.sign(y) - (y == 0))
    assert not m2.alarms[0]


@pytest.mark.parametrize("bad", [-1.0, [1, 2, 3], [0, 0, 0, 0, float("nan")]])
def test_bad_threshold_raises(tree, bad):
    with pytest.raises(ValueError, match="threshold"):
        mon.Monitor(tree, threshold=bad)


def test_non_finite_inputs_raise(tree):
    m = mon.Monitor(tree)
    with pytest.raises(ValueError, match="policy_action"):
        m.step(np.zeros(9), [0, 0, np.nan, 0, 0])
    with pytest.raises(ValueError, match="finite"):
        m.step(np.r_[np.inf, np.zeros(8)], np.zeros(5))


def test_bad_units_raises(tree):
    with pytest.raises(ValueError, match="units"):
        mon.Monitor(tree, units="kN")


def test_episode_log_round_trip(tree, tmp_path):
    from bench.scripted import ScriptedDockingController
    from envs.docking import AsvDockingEnv

    env = AsvDockingEnv()
    try:
        policy = ScriptedDockingController(env.sim.model)
        m = mon.Monitor(tree, units="physical")
        start = env.reset(seed=3)[1]["start"]  # a valid start drawn by the env
        log = mon.run_episodes(env, policy, m, np.array([start, start]), max_steps=15)
    finally:
        env.close()
    assert log.n == 30 and [e["steps"] for e in log.episodes] == [15, 15]
    head, d = mon.read_log(log.write(tmp_path / "ep.csv", meta={"tree": "fixture"}))
    assert head["units"] == "physical" and head["tree"] == "fixture" and len(head["episodes"]) == 2
    np.testing.assert_array_equal(d["episode"], np.repeat([0, 1], 15))
    np.testing.assert_allclose(d["attr"], tree.explain(log.obs[:30]), atol=1e-8)
    np.testing.assert_array_equal(d["leaf"], tree.apply(log.obs[:30]))
    dev = np.column_stack([d[f"dev_{o}"] for o in vessel.OUTPUT_NAMES])
    alarms = np.column_stack([d[f"alarm_{o}"] for o in vessel.OUTPUT_NAMES]).astype(bool)
    np.testing.assert_array_equal(alarms, np.abs(dev) > m.threshold)
    np.testing.assert_array_equal(d["alarm"].astype(bool), alarms.any(axis=1))
    # Same start twice under a deterministic controller → the same logged episode.
    np.testing.assert_allclose(d["obs_x_tilde"][:15], d["obs_x_tilde"][15:])
    assert np.all(np.isfinite(d["pose"]))
