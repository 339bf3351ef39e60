"""Distillation: the random feature-space samples, the paper's data rule, caps, resume after a kill."""

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import json  # noqa: E402
import math  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from bench import distill as dl  # noqa: E402
from bench import starts as starts_lib  # noqa: E402
from envs import vessel  # noqa: E402

TINY = dict(env_kwargs={"max_episode_steps": 60}, n_random=300, rollout_starts=3, rounds=2, starts_per_round=3,
            heldout_starts=2, check_starts=2, cut=50, batch=8, tree={"max_leaves": 4, "min_samples_leaf": 10})


@pytest.fixture(scope="module")
def policy(steering_policy):
    """A steering policy (tests/bench/conftest.py), its weights drawn from torch seed 1."""
    return steering_policy(1)


def test_velocity_envelope_is_where_full_thrust_meets_the_damping():
    lo, hi = dl.velocity_envelope()
    d, t = vessel.GUNNERUS.damping, vessel.GUNNERUS.thrusters
    damp = lambda lin, quad, x: lin * x + quad * abs(x) * x  # force on the hull (N or N m)
    assert damp(d.X_u, d.X_uu, hi[0]) + 2 * t.azimuth_thrust_max == pytest.approx(0, abs=1e-6)
    assert damp(d.X_u, d.X_uu, lo[0]) + 2 * t.azimuth_thrust_min == pytest.approx(0, abs=1e-6)
    assert damp(d.Y_v, d.Y_vv, hi[1]) + 2 * t.azimuth_thrust_max + t.bow_thrust_max == pytest.approx(0, abs=1e-6)
    moment = 2 * t.azimuth_thrust_max * abs(t.azimuth_x) + t.bow_thrust_max * t.bow_x
    assert damp(d.N_r, d.N_rr, hi[2]) + moment == pytest.approx(0, abs=1e-3)
    assert hi[0] == pytest.approx(vessel.TOP_SPEED) and np.allclose(lo[1:], -hi[1:])
    lo_c, hi_c = dl.velocity_envelope({"current_speed": 0.5})
    assert hi_c[0] == pytest.approx(hi[0] + 0.5) and lo_c[1] == pytest.approx(lo[1] - 0.5)


@pytest.mark.parametrize("mode", ["harbour", "box"])
def test_random_states_lie_where_the_vessel_can_be(mode):
    cfg = dl.DistillConfig(random_mode=mode, n_random=100, random_velocity_fraction=0.5)
    X = dl.random_states(cfg)
    assert X.shape == (100, 9) and X.dtype == np.float32 and np.all(np.isfinite(X))
    lo, hi = dl.velocity_envelope()
    assert np.all(X[:, 3:6] >= 0.5 * lo - 1e-6) and np.all(X[:, 3:6] <= 0.5 * hi + 1e-6)
    assert np.all(X[:, 6] == 0.0)
    assert np.all(np.hypot(X[:, 0], X[:, 1]) <= cfg.random_max_distance + 1e-3)
    assert np.all(np.abs(X[:, [2, 8]]) <= math.pi + 1e-6)
    assert np.all(X[:, 7] >= (0.5 - 1e-4 if mode == "harbour" else 0.0))
    if mode == "harbour":  # features of real poses: near obstacles somewhere, near the berth somewhere
        assert X[:, 7].min() < 20 and np.hypot(X[:, 0], X[:, 1]).min() < 100
    np.testing.assert_array_equal(X, dl.random_states(cfg))  # seeded


def test_rounds_follow_the_paper_rule_and_resume_after_a_kill(policy, tmp_path, monkeypatch):
    cfg = dl.DistillConfig(**TINY)
    tree, metrics = dl.distill(cfg, policy, tmp_path / "a", log=None)
    assert [m["round"] for m in metrics] == [0, 1, 2]
    d = dl.Distiller(cfg, policy, tmp_path / "a", resume=True, log=None)
    X0, A0, S0 = d.load_data(0)
    m0 = metrics[0]
    assert np.sum(S0 == 0) == cfg.n_random and np.sum(S0 == 1) == m0["n_new"] - cfg.n_random
    np.testing.assert_allclose(A0, policy(X0), rtol=0, atol=1e-6)  # labelled by the policy
    for m in metrics[1:]:
        ep = m["collect_episodes"]
        not_docked = sum(s for o, s in zip(ep["outcome"], ep["steps"]) if o != "docked")
        assert m["n_new"] == not_docked  # paper: the states of episodes that did not dock
        assert m["n_fit"] == m["n_collected_total"] and m["n_leaves"] <= 4
        assert m["n_fit_by_source"]["tree_episode"] == sum(x["n_new"] for x in metrics[1:m["round"] + 1])
        assert sum(m["check_tree"][f"{o}_rate"] for o in ("docked", "crashed", "timeout")) == pytest.approx(1)
        assert all(np.isfinite(m["heldout_fidelity"][o]["mae_pct"]) for o in ("f1", "f2", "f3", "alpha1", "alpha2"))
    X2, A2, S2 = d.load_data(2)
    np.testing.assert_allclose(A2, policy(X2), rtol=0, atol=1e-6)
    assert tree.get_n_leaves() == metrics[-1]["n_leaves"]
    again, info = dl.fit_on(tmp_path / "a")  # refit on the run's data: the same tree
    np.testing.assert_array_equal(again.predict(X2), tree.predict(X2))
    small, info = dl.fit_on(tmp_path / "a", 1, {"max_leaves": 2}, max_samples=150)
    assert small.get_n_leaves() <= 2 and info["n_fit"] == 150 and info["n_collected_total"] == metrics[1]["n_fit"]
    with pytest.raises(ValueError, match="rounds 0..2"):
        dl.fit_on(tmp_path / "a", 5)

    # A run killed in round 2 (after writing its data, before listing the round) resumes there only.
    original = dl.Distiller.run_round

    def killed(self, r):
        if r == 2:
            self._save_data(2, *self.collect(2)[:3])
            raise KeyboardInterrupt
        return original(self, r)

    monkeypatch.setattr(dl.Distiller, "run_round", killed)
    with pytest.raises(KeyboardInterrupt):
        dl.distill(cfg, policy, tmp_path / "b", log=None)
    assert len(json.loads((tmp_path / "b" / "metrics.json").read_text())["rounds"]) == 2
    done = []
    monkeypatch.setattr(dl.Distiller, "run_round", lambda self, r: done.append(r) or original(self, r))
    with pytest.raises(ValueError, match="resume"):
        dl.distill(cfg, policy, tmp_path / "b", log=None)
    with pytest.raises(ValueError, match="differs"):
        dl.distill(dl.DistillConfig(**{**TINY, "rounds": 3}), policy, tmp_path / "b", resume=True, log=None)
    tree_b, metrics_b = dl.distill(cfg, policy, tmp_path / "b", resume=True, log=None)
    assert done == [2] and len(metrics_b) == 3
    np.testing.assert_array_equal(tree_b.predict(X2), tree.predict(X2))  # as if never interrupted
    for key in ("n_new", "n_fit", "n_leaves", "check_tree", "heldout_fidelity"):
        assert metrics_b[2][key] == metrics[2][key], key


def test_dagger_rule_and_caps(policy, tmp_path):
    cfg = dl.DistillConfig(**{**TINY, "rounds": 1, "method": "dagger", "beta0": 0.0, "max_new_per_round": 100,
                              "max_samples": 250, "check_starts": 0, "state_stride": 2})
    _, metrics = dl.distill(cfg, policy, tmp_path, log=None)
    m0, m1 = metrics
    assert m0["n_new"] == 100 and m0["collected"] > 100  # per-round cap
    ep = m1["collect_episodes"]
    assert m1["collected"] == sum((s + 1) // 2 for s in ep["steps"])  # every episode, every 2nd step
    assert m1["n_new"] == min(100, m1["collected"])
    assert m1["n_collected_total"] == 100 + m1["n_new"] == m1["n_fit"]  # under the 250 cap
    assert m1["check_tree"] == {} and m1["check_policy"] == {}
    cfg2 = dl.DistillConfig(**{**TINY, "rounds": 0, "max_samples": 250, "check_starts": 0})
    (m,) = dl.distill(cfg2, policy, tmp_path / "cap", log=None)[1]
    assert m["n_collected_total"] > 250 and m["n_fit"] == 250  # fit-set cap


def test_config_is_validated_and_seed_streams_avoid_the_published_starts():
    cfg = dl.DistillConfig()
    assert cfg.tree["max_leaves"] == 681 and cfg.method == "failed" and cfg.family == "lmt"
    c2 = cfg.override(["rounds=3", "tree.max_leaves=32", "method=dagger", "env_kwargs={\"max_episode_steps\": 9}"])
    assert (c2.rounds, c2.tree["max_leaves"], c2.method, c2.env()["max_episode_steps"]) == (3, 32, "dagger", 9)
    assert dl.DistillConfig.from_dict(c2.to_dict()) == c2
    published = range(starts_lib.EVAL_SEED, starts_lib.EVAL_SEED + starts_lib.N_STARTS)
    for seed in (0, 1, 3999):
        c = dl.DistillConfig(seed=seed)
        firsts = [c.stream(s) for s in ("rollout", "heldout", "check", "random")] + \
                 [c.stream("round", r) for r in range(101)]
        assert all(f > published[-1] for f in firsts) and len(set(firsts)) == len(firsts)
    for bad, match in [({"rounds": -1}, "rounds"), ({"method": "some"}, "method"), ({"target": "kN"}, "target"),
                       ({"tree": {"max_leafs": 3}}, "unknown tree"), ({"env_id": "X-v0"}, "env_id"),
                       ({"env_kwargs": {"max_episode_steps": 0}}, "max_episode_steps"),
                       ({"random_max_distance": 800.0}, "random_max_distance"),
                       ({"n_random": 0, "rollout_starts": 0}, "initial data"), ({"seed": 1.5}, "seed")]:
        with pytest.raises(ValueError, match=match):
            dl.DistillConfig(**bad)
    with pytest.raises(ValueError, match="unknown DistillConfig"):
        dl.DistillConfig.from_dict({"roundz": 1})
    with pytest.raises(ValueError, match="key=value"):
        cfg.override(["rounds"])
