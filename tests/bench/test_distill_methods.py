"""The distillation methods and surrogate families, each checked on its defining behaviour:
dagger's β-mixture (which episodes the policy drives, batch-invariant, β = 1 and β = 0), the
crash weights against a hand computation, prune's tree against ``lmt.prune`` by hand, groups'
split order by depth, every family through ``bench.surrogates``, and configs with ``rule``."""

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import json  # noqa: E402
import math  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from bench import distill as dl  # noqa: E402
from bench import rollouts  # noqa: E402
from bench import surrogates  # noqa: E402
from envs.episodes import OBS_NAMES  # noqa: E402
from lmt import LinearModelTree, prune  # noqa: E402

TINY = dict(env_kwargs={"max_episode_steps": 60}, n_random=300, rollout_starts=3, rounds=1, starts_per_round=6,
            heldout_starts=2, check_starts=0, cut=50, batch=8, tree={"max_leaves": 4, "min_samples_leaf": 10})


@pytest.fixture(scope="module")
def teacher():
    return rollouts.load_teacher("scripted", "AsvDocking-v0")[0]


def _data(run_dir, r):
    with np.load(run_dir / f"data_{r:03d}.npz") as z:
        return {k: z[k] for k in z.files}


def _fit_set(d: dl.Distiller, r: int):
    X, A, _ = d.load_data(r)
    return X.astype(np.float64), rollouts.targets_from_actions(A, d.cfg.target), d.load_weights(r)


# ----------------------------------------------------------------------------- dagger
def test_mixture_draws_are_per_start_and_follow_beta():
    cfg = dl.DistillConfig(method="dagger", beta0=0.6, beta_decay=0.5, seed=3)
    for r in (1, 2, 3):
        beta = 0.6 * 0.5 ** (r - 1)
        want = [np.random.default_rng([3, 17, r, k]).random() < beta for k in range(40)]
        assert dl.policy_driven(cfg, r, 40).tolist() == want
        assert np.array_equal(dl.policy_driven(cfg, r, 7), dl.policy_driven(cfg, r, 40)[:7])  # per start
    assert 0 < dl.policy_driven(cfg, 1, 40).sum() < 40
    assert dl.policy_driven(dl.DistillConfig(method="dagger", beta0=1.0), 1, 30).all()
    assert not dl.policy_driven(dl.DistillConfig(method="dagger", beta0=0.0), 1, 30).any()
    assert not dl.policy_driven(dl.DistillConfig(method="failed", beta0=1.0), 1, 30).any()


def test_dagger_round_is_the_policy_on_its_starts_and_the_tree_on_the_rest(teacher, tmp_path):
    cfg = dl.DistillConfig(**{**TINY, "method": "dagger", "beta0": 0.5})
    mask = dl.policy_driven(cfg, 1, cfg.starts_per_round)
    assert 0 < mask.sum() < len(mask)  # a real mixture for this seed
    _, metrics = dl.distill(cfg, teacher, tmp_path / "b8", log=None)
    m1 = metrics[1]
    assert m1["beta"] == 0.5 and m1["policy_driven_starts"] == np.flatnonzero(mask).tolist()
    # by hand: the policy alone from its starts, round 0's tree (policy beside) from the others, in start order
    d = dl.Distiller(cfg, teacher, tmp_path / "b8", resume=True, log=None)
    starts = dl.draw_starts(cfg, "round", cfg.starts_per_round, 1)
    tree = rollouts.TreeController(d.load_tree(0), cfg.target)
    ro_p = rollouts.run(cfg.env_id, starts[mask], teacher, batch=8, env_kwargs=cfg.env())
    ro_t = rollouts.run(cfg.env_id, starts[~mask], tree, teacher, batch=8, env_kwargs=cfg.env())
    X, A = [], []
    ip = it = 0
    for k in range(len(starts)):
        ro, e = (ro_p, ip) if mask[k] else (ro_t, it)
        rows = ro.rows(e)
        X.append(ro.obs[rows])
        A.append((ro.actions if mask[k] else ro.beside)[rows])
        ip, it = ip + mask[k], it + (not mask[k])
    got = _data(tmp_path / "b8", 1)
    assert np.array_equal(got["X"], np.concatenate(X)) and np.array_equal(got["A"], np.concatenate(A))
    assert m1["n_new"] == sum(ro_p.steps) + sum(ro_t.steps)  # every state of every episode
    # another batch size: the same episodes, the same data, the same trees
    dl.distill(dl.DistillConfig(**{**TINY, "method": "dagger", "beta0": 0.5, "batch": 2}), teacher,
               tmp_path / "b2", log=None)
    for name in ("data_001.npz", "tree_001.json"):
        assert (tmp_path / "b2" / name).read_bytes() == (tmp_path / "b8" / name).read_bytes(), name


def test_dagger_beta_one_is_all_policy_and_beta_zero_all_tree(teacher, tmp_path):
    one = dl.DistillConfig(**{**TINY, "method": "dagger", "beta0": 1.0})
    _, metrics = dl.distill(one, teacher, tmp_path / "one", log=None)
    starts = dl.draw_starts(one, "round", one.starts_per_round, 1)
    ro = rollouts.run(one.env_id, starts, teacher, batch=8, env_kwargs=one.env())
    got = _data(tmp_path / "one", 1)
    assert np.array_equal(got["X"], ro.obs) and np.array_equal(got["A"], ro.actions)
    assert metrics[1]["policy_driven_starts"] == list(range(6)) and "collect_outcomes" not in metrics[1]
    # β = 0: every episode tree-driven, every state kept (DAgger without the mixture, rule "all")
    zero = dl.DistillConfig(**{**TINY, "method": "dagger", "beta0": 0.0})
    _, metrics = dl.distill(zero, teacher, tmp_path / "zero", log=None)
    d = dl.Distiller(zero, teacher, tmp_path / "zero", resume=True, log=None)
    ro = rollouts.run(zero.env_id, starts, rollouts.TreeController(d.load_tree(0)), teacher, batch=8,
                      env_kwargs=zero.env())
    got = _data(tmp_path / "zero", 1)
    assert np.array_equal(got["X"], ro.obs) and np.array_equal(got["A"], ro.beside)
    assert metrics[1]["policy_driven_starts"] == [] and metrics[1]["collect_episodes_used"] == 6
    assert dl.DistillConfig.from_dict({**zero.to_dict(), "rule": "all"}) == dl.DistillConfig.from_dict(zero.to_dict())


# ----------------------------------------------------------------------------- crash
def _episodes(steps, outcomes, d_o):
    """A hand-made Rollouts: episodes of the given lengths and outcome codes, d_o per row."""
    n = sum(steps)
    obs = np.zeros((n, 9), dtype=np.float32)
    obs[:, OBS_NAMES.index("d_o")] = d_o
    e = len(steps)
    return rollouts.Rollouts(starts=np.zeros((e, 6)), offsets=np.concatenate([[0], np.cumsum(steps)]),
                             outcome=np.array(outcomes, dtype=np.int8), returns=np.zeros(e), obs=obs,
                             pose=np.zeros((n, 3), np.float32), actions=np.zeros((n, 5), np.float32), beside=None,
                             reward=np.zeros(n, np.float32), final_obs=np.zeros((e, 9), np.float32),
                             final_pose=np.zeros((e, 3), np.float32), meta={})


def test_crash_weights_equal_a_hand_computation():
    # episode 0 crashes after 5 states, episode 1 docks after 3 (codes: 1 docked, 2 crashed)
    d_o = np.array([40.0, 20.0, 10.0, 2.0, -0.5, 30.0, 5.0, 0.0], dtype=np.float32)
    ro = _episodes([5, 3], [2, 1], d_o)
    rows = np.arange(8)
    to_crash = dl._steps_to_crash(ro, rows)
    assert to_crash.tolist() == [5, 4, 3, 2, 1, math.inf, math.inf, math.inf]
    w = dl.crash_weights(ro.obs, to_crash, crash_weight=3.0, crash_horizon=2, near_weight=0.5, near_length=10.0)
    near = [math.exp(-4.0), math.exp(-2.0), math.exp(-1.0), math.exp(-0.2), 1.0, math.exp(-3.0), math.exp(-0.5), 1.0]
    crash = [0, 0, 0, 3.0, 3.0, 0, 0, 0]  # the last 2 states before the crash
    assert w.dtype == np.float64
    np.testing.assert_allclose(w, [1 + c + 0.5 * m for c, m in zip(crash, near)], rtol=1e-12, atol=0)
    assert dl._steps_to_crash(ro, np.array([3, 6])).tolist() == [2, math.inf]  # a subset of rows (stride)


def test_crash_weights_are_stored_with_the_data_and_fitted(teacher, tmp_path):
    # 400-step episodes from 10 starts: long enough for round 0's 4-leaf tree to crash from some
    cfg = dl.DistillConfig(**{**TINY, "method": "crash", "near_weight": 2.0, "near_length": 30.0,
                              "env_kwargs": {"max_episode_steps": 400}, "starts_per_round": 10})
    _, metrics = dl.distill(cfg, teacher, tmp_path, log=None)
    d = dl.Distiller(cfg, teacher, tmp_path, resume=True, log=None)
    for r in (0, 1):
        z = _data(tmp_path, r)
        assert z["W"].dtype == np.float64 and len(z["W"]) == len(z["X"])
        near = 2.0 * np.exp(-np.maximum(z["X"][:, OBS_NAMES.index("d_o")].astype(np.float64), 0) / 30.0)
        if r == 0:  # the random states have no episode: the obstacle term only
            rnd = z["source"] == 0
            np.testing.assert_allclose(z["W"][rnd], 1 + near[rnd], rtol=1e-12, atol=0)
        else:  # the failed episodes' states, in order: the crash term from their outcomes and lengths
            ep = metrics[1]["collect_episodes"]
            assert "crashed" in ep["outcome"]
            crash = np.concatenate([(np.arange(t)[::-1] + 1 <= cfg.crash_horizon) * (o == "crashed")
                                    for o, t in zip(ep["outcome"], ep["steps"]) if o != "docked"])
            np.testing.assert_allclose(z["W"], 1 + cfg.crash_weight * crash + near, rtol=1e-12, atol=0)
        assert metrics[r]["weight_sum"] == pytest.approx(float(z["W"].sum()))
    X, Y, W = _fit_set(d, 1)
    by_hand = LinearModelTree(**cfg.tree_kwargs(1)).fit(X, Y, sample_weight=W)
    assert d.load_tree(1).to_dict() == by_hand.to_dict()
    unweighted = LinearModelTree(**cfg.tree_kwargs(1)).fit(X, Y)
    assert unweighted.to_dict() != by_hand.to_dict()  # the weights do change the fit
    refit, _ = dl.fit_on(tmp_path, 1)  # a refit sees the stored weights
    assert refit.to_dict() == by_hand.to_dict()
    # the paper's method stores no weights: its data files are as they were
    plain = dl.DistillConfig(**{**TINY, "rounds": 0})
    dl.distill(plain, teacher, tmp_path / "plain", log=None)
    assert sorted(_data(tmp_path / "plain", 0)) == ["A", "X", "source"]


# ----------------------------------------------------------------------------- prune
def test_prune_grows_big_then_prunes_to_the_budget(teacher, tmp_path):
    cfg = dl.DistillConfig(**{**TINY, "method": "prune", "prune_from_leaves": 16})
    _, metrics = dl.distill(cfg, teacher, tmp_path, log=None)
    d = dl.Distiller(cfg, teacher, tmp_path, resume=True, log=None)
    for r in (0, 1):
        X, Y, _ = _fit_set(d, r)
        big = LinearModelTree(**{**cfg.tree_kwargs(r), "max_leaves": 16}).fit(X, Y)
        by_hand = prune(big, X, Y, 4)
        tree = d.load_tree(r)
        assert tree.get_n_leaves() <= 4 and metrics[r]["n_leaves"] == tree.get_n_leaves()
        assert metrics[r]["n_leaves_before_prune"] == big.get_n_leaves() > 4
        assert tree.to_dict() == by_hand.to_dict()
    with pytest.raises(ValueError, match="prune_from_leaves must be >= tree.max_leaves = 4"):
        dl.DistillConfig(**{**TINY, "method": "prune", "prune_from_leaves": 3})


# ----------------------------------------------------------------------------- groups
def test_groups_split_position_then_obstacle_then_velocity(teacher, tmp_path):
    groups = [[["x_tilde", "y_tilde", "psi_tilde"], 1], [["d_o", "psi_tilde_o"], 2], [["u", "v", "r"], None]]
    cfg = dl.DistillConfig(**{**TINY, "method": "groups", "feature_groups": groups,
                              "tree": {"max_leaves": 12, "min_samples_leaf": 10}})
    assert cfg.group_indices() == [[[0, 1, 2], 1], [[7, 8], 2], [[3, 4, 5], None]]
    dl.distill(cfg, teacher, tmp_path, log=None)
    d = dl.Distiller(cfg, teacher, tmp_path, resume=True, log=None)
    group_of = {f: g for g, (fs, _) in enumerate(cfg.group_indices()) for f in fs}
    cover = lambda depth: 0 if depth < 1 else 1 if depth < 2 else 2  # noqa: E731
    for r in (0, 1):
        tree = d.load_tree(r)
        assert tree.feature_groups == cfg.group_indices()
        parent = {int(c): n for n in range(len(tree.feature_)) for c in (tree.children_left_[n],
                                                                          tree.children_right_[n]) if c >= 0}
        used = set()
        for n in np.flatnonzero(tree.feature_ >= 0):
            g = group_of[int(tree.feature_[n])]  # KeyError: a feature of no group (l) was split on
            used.add(g)
            assert g >= cover(int(tree.depth_[n]))  # never a group before the one covering its depth
            if n in parent:
                assert g >= group_of[int(tree.feature_[parent[n]])]  # never back to an earlier group
        assert used == {0, 1, 2}, used  # all three groups at work in a 12-leaf tree
        X, Y, _ = _fit_set(d, r)
        assert tree.to_dict() == LinearModelTree(**cfg.tree_kwargs(r)).fit(X, Y).to_dict()
        plain = LinearModelTree(**{**cfg.tree_kwargs(r), "feature_groups": None}).fit(X, Y)
        assert plain.to_dict() != tree.to_dict()  # the groups do change the tree


@pytest.mark.parametrize("groups, match", [
    ([[["x"], 4]], "unknown or repeated features"), ([[["u"], 4], [["u"], None]], "unknown or repeated"),
    ([[["u"], None], [["v"], 3]], "not the last"), ([[["u"], 4], [["v"], 4]], "until_depth 4"), ([], "non-empty"),
])
def test_bad_feature_groups_are_refused_by_name(groups, match):
    with pytest.raises(ValueError, match=match):
        dl.DistillConfig(feature_groups=groups)


# ----------------------------------------------------------------------------- families
@pytest.fixture(scope="module")
def plain_run(teacher, tmp_path_factory):
    out = tmp_path_factory.mktemp("plain")
    cfg = dl.DistillConfig(**TINY)
    dl.distill(cfg, teacher, out, log=None)
    return cfg, out


def test_lmt_family_is_todays_tree(plain_run, teacher, tmp_path):
    """Family "lmt" through bench.surrogates: the LinearModelTree of tree_kwargs, saved as LinearModelTree.save."""
    cfg, out = plain_run
    d = dl.Distiller(cfg, teacher, out, resume=True, log=None)
    for r in (0, 1):
        X, Y, W = _fit_set(d, r)
        assert W is None
        want = LinearModelTree(**cfg.tree_kwargs(r)).fit(X, Y)
        want.save(tmp_path / f"want_{r}.json")
        assert (out / f"tree_{r:03d}.json").read_bytes() == (tmp_path / f"want_{r}.json").read_bytes()
        assert isinstance(d.load_tree(r), LinearModelTree)


@pytest.mark.parametrize("family", [f for f in surrogates.FAMILIES if f != "lmt"])
def test_other_families_fit_save_and_record_na(family, teacher, plain_run, tmp_path):
    cfg0, out = plain_run
    refit, info = dl.fit_on(out, 1, family=family)  # refit on an LMT run's data
    X = _data(out, 1)["X"].astype(np.float64)
    assert refit.predict(X).shape == (len(X), 5) and info["n_fit"] > 0
    cfg = dl.DistillConfig(**{**TINY, "family": family, "method": "crash"})
    _, metrics = dl.distill(cfg, teacher, tmp_path, log=None)
    d = dl.Distiller(cfg, teacher, tmp_path, resume=True, log=None)
    for r, m in enumerate(metrics):
        path = tmp_path / f"model_{r:03d}.{family}"
        assert path.exists() and not (tmp_path / f"tree_{r:03d}.json").exists()
        assert m["depth_min"] == m["depth_max"] == "n/a" and m["family"] == family
        assert m["n_params"] == surrogates.n_params(d.load_tree(r)) > 0
        leaves = surrogates.n_leaves(d.load_tree(r))
        assert m["n_leaves"] == ("n/a" if leaves is None else leaves)
    ctl = rollouts.TreeController(d.load_tree(1), cfg.target)
    np.testing.assert_array_equal(ctl(X[:7]), np.clip(d.load_tree(1).predict(X[:7]), -1, 1).astype(np.float32))
    assert all(line.split(" | ")[4] == "n/a" for line in dl.markdown_summary(metrics).splitlines()[2:])
    for method in dl.LMT_ONLY:
        with pytest.raises(ValueError, match=f"method '{method}' .* needs family 'lmt', got family '{family}'"):
            dl.DistillConfig(method=method, family=family)


# ----------------------------------------------------------------------------- configs
@pytest.mark.parametrize("bad, match", [
    ({"beta0": 1.5}, "beta0 must be a number in \\[0, 1\\]"), ({"beta_decay": -0.1}, "beta_decay"),
    ({"crash_weight": -1.0}, "crash_weight"), ({"near_length": 0.0}, "near_length must be a number in \\(0, 1000\\]"),
    ({"crash_horizon": 0}, "crash_horizon must be an integer"), ({"family": "svm"}, "family must be one of"),
    ({"method": "groups", "tree": {"feature_groups": [[[0], None]]}}, "tree.feature_groups must not"),
])
def test_method_parameters_are_validated_by_name(bad, match):
    with pytest.raises(ValueError, match=match):
        dl.DistillConfig(**bad)


def test_a_config_with_rule_loads_and_resumes(plain_run, teacher, tmp_path):
    """A run whose config.json names ``rule`` (and none of the method fields) resumes as method "failed"."""
    import shutil

    cfg, out = plain_run
    run = tmp_path / "run"
    shutil.copytree(out, run)
    saved = json.loads((run / "config.json").read_text())
    fields = {k: v for k, v in saved["config"].items() if k not in (
        "method", "family", "beta0", "beta_decay", "crash_weight", "crash_horizon", "near_weight", "near_length",
        "prune_from_leaves", "feature_groups")}
    saved["config"] = {**fields, "rule": "failed"}
    (run / "config.json").write_text(json.dumps(saved))
    assert dl.DistillConfig.from_dict(saved["config"]) == dl.DistillConfig.from_dict(cfg.to_dict())
    stamp = (run / "tree_001.json").stat().st_mtime_ns
    tree, metrics = dl.distill(cfg, teacher, run, resume=True, log=None)
    assert len(metrics) == 2 and (run / "tree_001.json").stat().st_mtime_ns == stamp  # nothing recomputed
    grown = dl.DistillConfig(**{**TINY, "rounds": 2})
    with pytest.raises(ValueError, match="differs from this one in \\['rounds'\\]"):
        dl.distill(grown, teacher, run, resume=True, log=None)
    assert dl.DistillConfig.from_dict({"rule": "all"}).beta0 == 0.0
    assert dl.DistillConfig().override(["rule=all"]).method == "dagger"
    with pytest.raises(ValueError, match="rule='all' means beta0=0.0"):
        dl.DistillConfig.from_dict({"rule": "all", "beta0": 0.5})
    with pytest.raises(ValueError, match="rule must be one of \\['failed', 'all'\\]"):
        dl.DistillConfig.from_dict({"rule": "some"})
