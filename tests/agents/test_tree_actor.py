"""Leaf fine-tuning (agents.tree_actor): the tree as the PPO actor equals the tree at the start,
its gradients stay in the leaves the states reach, a quick run trains the leaves and keeps the
splits, resumes exactly without the tree file, and bad inputs are refused by name."""

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import hashlib  # noqa: E402
import json  # noqa: E402
import shutil  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402
from tensordict import TensorDict  # noqa: E402
from torchrl.envs.utils import ExplorationType, set_exploration_type  # noqa: E402

import agents  # noqa: E402
from agents import checkpoint as ckpt_lib  # noqa: E402
from agents import train  # noqa: E402
from agents.config import quick_config  # noqa: E402
from agents.models import make_actor, map_action  # noqa: E402
from agents.tree_actor import (SATURATION_MARGIN, TreeGaussianHead, load_tree_inputs, make_tree_actor,  # noqa: E402
                               unmap_action)
from envs.episodes import observation_bounds  # noqa: E402
from lmt import LinearModelTree  # noqa: E402

ACTIONS = ["f1", "f2", "f3", "alpha1", "alpha2"]
QUICK = ["optim.threads=1", "logging.tensorboard=false", "checkpoint.critic_warmup_batches=1"]
STRUCTURE = ("children_left_", "children_right_", "feature_", "threshold_", "node_leaf_", "leaf_node_")


def _norm_stats():
    """The shipped policy's ObservationNorm (scales capped at 5 m: normalised inputs up to ~80)."""
    m = agents.load_policy(agents.DEFAULT_POLICY).module
    return m.loc.clone(), m.scale.clone()


def _normalise(obs, loc, scale):
    return (obs * torch.ones_like(scale) - loc) / scale + torch.zeros_like(loc)  # as agents.collect


def _random_obs(n, seed):
    lo, hi = observation_bounds(400.0, 1000.0)
    return np.random.default_rng(seed).uniform(lo, hi, (n, 9)).astype(np.float32)


@pytest.fixture(scope="module")
def tree16():
    """16 leaves, outputs beyond ±1 on part of the states (clipped) and across 0 (f1, f2's kink)."""
    X = _random_obs(20000, 0).astype(np.float64)
    lo, hi = observation_bounds(400.0, 1000.0)
    W = np.random.default_rng(1).normal(size=(9, 5))
    Y = 1.3 * np.tanh(((X - lo) / (hi - lo) - 0.5) @ W * 2.0)
    tree = LinearModelTree(16, min_samples_leaf=50, random_state=0, output_names=ACTIONS).fit(X, Y)
    assert tree.n_leaves_ == 16
    return tree


def _deterministic(actor, obs_norm):
    td = TensorDict({"observation": obs_norm}, batch_size=[obs_norm.shape[0]])
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        actor(td)
    return td["action"]


@pytest.mark.parametrize("action_map", ["env", "thrust_linear"])
def test_unmap_inverts_the_action_map(action_map):
    a = torch.rand(10000, 5, dtype=torch.float64) * 2 - 1
    a[:5, :2] = torch.tensor([-1.0, 0.0, 1.0, 1e-9, -1e-9])[:, None]  # the ends and thrust's kink
    torch.testing.assert_close(map_action(unmap_action(a, action_map), action_map), a, rtol=0, atol=1e-15)
    assert float(unmap_action(a, action_map).abs().max()) <= 1.0


@pytest.mark.parametrize("action_map", ["env", "thrust_linear"])
def test_initial_deterministic_action_is_the_trees(tree16, action_map):
    """TanhNormal's deterministic action through env.action_map is clip(tree.predict) on 10k random
    states: to float32 round-off where the tree is inside ±(1 - margin), within the margin where
    it saturates."""
    loc, scale = _norm_stats()
    obs = _random_obs(10000, 7)
    actor = make_tree_actor(tree16, loc, scale, action_map)
    head = actor.module[0].module
    got = map_action(_deterministic(actor, _normalise(torch.from_numpy(obs), loc, scale)), action_map).numpy()
    want = np.clip(tree16.predict(obs.astype(np.float64)), -1.0, 1.0)
    # every leaf is reached, as the tree routes the raw states (ObservationNorm undone inside)
    leaves = head.leaf(head.raw_observation(_normalise(torch.from_numpy(obs), loc, scale))).numpy()
    np.testing.assert_array_equal(leaves, tree16.apply(obs.astype(np.float64)))
    assert np.unique(leaves).size == 16
    z = unmap_action(torch.from_numpy(want), action_map).numpy()
    inside = np.abs(z) <= 1 - SATURATION_MARGIN
    assert 0.2 < inside.mean() < 0.95  # both regimes are exercised
    np.testing.assert_allclose(got[inside], want[inside], rtol=0, atol=1e-6)
    gain = 85 / 70 if action_map == "thrust_linear" else 1.0  # d(env action)/dz of full reverse thrust
    np.testing.assert_allclose(got, want, rtol=0, atol=gain * SATURATION_MARGIN + 1e-6)
    # exactly what the module says it is: the clamped z through the map, to round-off everywhere
    lim = 1 - SATURATION_MARGIN
    spec = map_action(torch.from_numpy(z).clamp(-lim, lim), action_map).numpy()
    np.testing.assert_allclose(got, spec, rtol=0, atol=1e-6)


def test_tree_actor_has_the_mlp_actors_distribution(tree16):
    loc, scale = _norm_stats()
    tree_dist, mlp_dist = make_tree_actor(tree16, loc, scale).module[-1], make_actor(hidden=8).module[-1]
    assert tree_dist.distribution_class is mlp_dist.distribution_class
    assert tree_dist.distribution_kwargs == mlp_dist.distribution_kwargs


def test_to_tree_at_start_is_the_tree(tree16):
    loc, scale = _norm_stats()
    out = TreeGaussianHead(tree16, loc, scale).to_tree()
    for name in STRUCTURE:
        np.testing.assert_array_equal(getattr(out, name), getattr(tree16, name))
    np.testing.assert_allclose(out.coef_, tree16.coef_, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(out.intercept_, tree16.intercept_, rtol=1e-12, atol=1e-12)
    X = _random_obs(1000, 3).astype(np.float64)
    np.testing.assert_allclose(out.predict(X), tree16.predict(X), rtol=0, atol=1e-12)
    assert out.output_names_ == tree16.output_names_


@pytest.fixture(scope="module")
def tree3():
    """3 leaves split on x0 near -1 and 1; small outputs (never clipped)."""
    rng = np.random.default_rng(0)
    X = rng.uniform(-3, 3, (3000, 9))
    x0 = X[:, 0]
    base = np.where(x0 < -1, 0.3 + 0.1 * x0, np.where(x0 < 1, -0.2 * x0, 0.1 * x0 - 0.3))
    Y = base[:, None] * np.array([1.0, -1.0, 0.5, 0.8, -0.6]) + 0.01 * X[:, 1:2]
    tree = LinearModelTree(3, min_samples_leaf=50, threshold_jitter=0.0, node_jitter=0.0, random_state=0,
                           output_names=ACTIONS).fit(X, Y)
    assert tree.n_leaves_ == 3 and set(tree.feature_[tree.feature_ >= 0]) == {0}
    return tree, X


@pytest.mark.parametrize("visited", [(0,), (1,), (2,), (0, 2), (0, 1, 2)])
def test_gradients_reach_only_the_leaves_of_the_batch(tree3, visited):
    tree, X = tree3
    loc, scale = torch.zeros(9), torch.ones(9)  # normalised = raw
    leaves = tree.apply(X)
    rows = np.flatnonzero(np.isin(leaves, visited))[:200]
    head = TreeGaussianHead(tree, loc, scale, "thrust_linear")
    obs = torch.from_numpy(X[rows]).float()
    w = torch.randn(len(rows), 5, generator=torch.Generator().manual_seed(0))
    mean, _ = head(obs)
    (mean * w).sum().backward()
    for leaf in range(3):
        g_w, g_b = head.weight.grad[leaf], head.bias.grad[leaf]
        if leaf in visited:
            assert bool((g_b != 0).all()) and bool((g_w != 0).any())
        else:
            assert torch.equal(g_w, torch.zeros_like(g_w)) and torch.equal(g_b, torch.zeros_like(g_b))
    # and a leaf's gradient is that of its own rows alone
    for leaf in visited:
        alone = TreeGaussianHead(tree, loc, scale, "thrust_linear")
        mine = torch.from_numpy(leaves[rows] == leaf)
        mean, _ = alone(obs[mine])
        (mean * w[mine]).sum().backward()
        torch.testing.assert_close(alone.weight.grad[leaf], head.weight.grad[leaf], rtol=1e-12, atol=0)
        torch.testing.assert_close(alone.bias.grad[leaf], head.bias.grad[leaf], rtol=1e-12, atol=0)


# ------------------------------------------------------------------ bad inputs

def _cfg(**checkpoint):
    cfg = quick_config()
    for k, v in checkpoint.items():
        setattr(cfg.checkpoint, k, v)
    return cfg


def test_bad_trees_are_refused_by_name(tree16, tmp_path):
    loc, scale = _norm_stats()
    X = _random_obs(2000, 0).astype(np.float64)
    eight = LinearModelTree(4, random_state=0).fit(X[:, :8], X[:, :5] * 1e-3)
    with pytest.raises(ValueError, match="maps 8 features to 5 outputs; allowed: 9 observations"):
        TreeGaussianHead(eight, loc, scale)
    command = LinearModelTree(4, random_state=0, output_names=["f1_kN", "f2_kN", "f3_kN", "alpha1_deg",
                                                               "alpha2_deg"]).fit(X, X[:, :5])
    with pytest.raises(ValueError, match="physical commands.*target 'command'"):
        TreeGaussianHead(command, loc, scale)
    with pytest.raises(ValueError, match="action_map must be one of"):
        TreeGaussianHead(tree16, loc, scale, "thrust")
    with pytest.raises(ValueError, match="must be a fitted lmt.LinearModelTree"):
        TreeGaussianHead(LinearModelTree(), loc, scale)
    eight.save(tmp_path / "eight.json")
    (tmp_path / "garbage.json").write_text("{not json")
    for path, message in ((tmp_path / "missing.json", "no such file"), (tmp_path / "eight.json", "maps 8 features"),
                          (tmp_path / "garbage.json", "")):
        with pytest.raises(ValueError, match=rf"config checkpoint.init_tree = '{path}'.*{message}"):
            load_tree_inputs(_cfg(init_tree=str(path)))


def test_bad_norm_policy_and_config_are_refused_by_name(tree16, tmp_path):
    tree16.save(tmp_path / "tree.json")
    tree = str(tmp_path / "tree.json")
    with pytest.raises(ValueError, match="checkpoint.obs_norm_policy = .*no policy file"):
        load_tree_inputs(_cfg(init_tree=tree, obs_norm_policy=str(tmp_path / "none.pt")))
    cfg = _cfg(init_tree=tree, obs_norm_policy=str(agents.DEFAULT_POLICY))
    cfg.env.env_id = "AsvDockingWind-v0"
    with pytest.raises(ValueError, match="was trained on 'AsvDocking-v0', env.env_id is 'AsvDockingWind-v0'"):
        load_tree_inputs(cfg)
    with pytest.raises(ValueError, match="checkpoint.init_policy .* with checkpoint.init_tree"):
        _cfg(init_tree=tree, init_policy=str(agents.DEFAULT_POLICY)).validate()
    with pytest.raises(ValueError, match="checkpoint.obs_norm_policy .* without checkpoint.init_tree"):
        _cfg(obs_norm_policy=str(agents.DEFAULT_POLICY)).validate()
    cfg = _cfg(init_tree=tree)
    cfg.loss.state_std = True
    with pytest.raises(ValueError, match="loss.state_std .* with checkpoint.init_tree"):
        cfg.validate()
    with pytest.raises(SystemExit):  # argparse: a new run needs --policy
        train.finetune_tree_main([tree, "--quick", "--out", str(tmp_path / "run")])
    with pytest.raises(SystemExit, match="finetune-tree sets"):
        train.finetune_tree_main([tree, "--policy", str(agents.DEFAULT_POLICY), "checkpoint.init_tree=x.json"])
    assert not (tmp_path / "run").exists()


def test_plain_trainer_refuses_a_tree_config(tree16, tmp_path):
    from agents.trainer import Trainer

    tree16.save(tmp_path / "tree.json")
    with pytest.raises(ValueError, match="checkpoint.init_tree is set.*TreeTrainer"):
        Trainer(_cfg(init_tree=str(tmp_path / "tree.json")).override(QUICK), tmp_path / "run")


# ------------------------------------------------------------------ end to end

@pytest.fixture(scope="module")
def tree_run(tmp_path_factory):
    """A quick fine-tuning run (2048 frames, the first batch trains the critic alone) of an 8-leaf
    tree fitted to the shipped policy's actions, through ``dockbench finetune-tree``."""
    from bench import cli

    d = tmp_path_factory.mktemp("tree_run")
    policy = agents.load_policy(agents.DEFAULT_POLICY)
    lo, hi = observation_bounds(100.0, 200.0)
    X = np.random.default_rng(0).uniform(lo, hi, (4000, 9)).astype(np.float32)
    tree = LinearModelTree(8, min_samples_leaf=50, random_state=0, output_names=ACTIONS).fit(
        X.astype(np.float64), policy(X))
    tree.save(d / "tree.json")
    run = d / "run"
    assert cli.main(["finetune-tree", str(d / "tree.json"), "--policy", str(agents.DEFAULT_POLICY), "--quick",
                     "--out", str(run), *QUICK]) == 0
    return d / "tree.json", tree, run


def test_finetuning_trains_the_leaves_and_keeps_the_splits(tree_run):
    path, init, run = tree_run
    out = LinearModelTree.load(run / "tree.json")
    for name in STRUCTURE:
        np.testing.assert_array_equal(getattr(out, name), getattr(init, name))
    moved = np.abs(out.coef_ - init.coef_).max(axis=(1, 2)) + np.abs(out.intercept_ - init.intercept_).max(axis=1)
    assert (moved > 1e-6).sum() >= 2  # leaves the training states reached
    pred = out.predict(_random_obs(100, 5).astype(np.float64))
    assert pred.shape == (100, 5) and np.all(np.isfinite(pred))
    # the run's files: trees where a PPO run has policy files
    assert not (run / "policy.pt").exists() and (run / "best_tree.json").is_file()
    assert sorted(p.name for p in (run / "trees").iterdir()) == ["tree_000000001024.json", "tree_000000002048.json"]
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["checkpoint"]["init_tree"] == str(path)
    assert cfg["checkpoint"]["obs_norm_policy"] == str(agents.DEFAULT_POLICY)
    assert cfg["env"]["env_id"] == "AsvDocking-v0"
    # the exported tree is the checkpoint's actor, and the normaliser is the policy's
    ck = ckpt_lib.load_checkpoint(*ckpt_lib.latest_checkpoint(run))
    assert LinearModelTree.from_dict(ck["init_tree"]).to_dict() == init.to_dict()
    policy = agents.load_policy(agents.DEFAULT_POLICY).module
    assert torch.equal(ck["obs_loc"], policy.loc) and torch.equal(ck["obs_scale"], policy.scale)
    head = TreeGaussianHead(init, ck["obs_loc"], ck["obs_scale"], cfg["env"]["action_map"])
    prefix = "actor_network.module.0.module."
    head.load_state_dict({k[len(prefix):]: v for k, v in ck["loss_state"].items() if k.startswith(prefix)})
    assert head.to_tree().to_dict() == out.to_dict()


def test_unchanged_weights_give_ppo_ratio_one(tree_run):
    """In the critic's warm-up batch the actor does not move, so PPO's ratio must be 1: it is not
    if the actor's mean sits where float32 tanh cannot be inverted (SATURATION_MARGIN)."""
    import csv

    with open(tree_run[2] / "progress.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert float(rows[0]["clip_fraction"]) == 0.0 and abs(float(rows[0]["kl_approx"])) < 1e-4
    assert float(rows[1]["kl_approx"]) > 1e-4  # ... and the actor does move afterwards


def test_evaluation_runs_the_exported_tree(tree_run):
    from agents.outcome_rates import Evaluator

    _, init, run = tree_run
    cfg = quick_config()
    starts = np.array(json.loads((run / "eval_starts.json").read_text())["starts"])
    history = ckpt_lib.load_checkpoint(*ckpt_lib.latest_checkpoint(run))["history"]
    ev = Evaluator(cfg.env.env_id, starts, cfg.env.kwargs.overrides(), cfg.env.task.overrides(), batch=64)
    try:
        returns = [ev.run(lambda obs, t=tree: np.clip(t.predict(np.asarray(obs, np.float64)), -1, 1)
                          .astype(np.float32))["mean_return"]
                   for tree in (LinearModelTree.load(run / "tree.json"), init)]
    finally:
        ev.close()
    assert history[-1]["frames"] == 2048
    assert returns[0] == history[-1]["return"] != returns[1]


def test_resume_is_exact_without_the_tree_file(tree_run, tmp_path):
    """Killed after the 1024-frame checkpoint, resumed with the tree file gone: the same weights
    and tree as the uninterrupted run (the checkpoint holds the initial tree)."""
    path, _, full = tree_run
    run = tmp_path / "killed"
    shutil.copytree(full, run)
    (run / "checkpoints" / "ckpt_000000002048.pt").unlink()
    p = run / "checkpoints" / "ckpt_000000001024.pt"
    (run / "checkpoints" / "latest.json").write_text(json.dumps(
        {"file": p.name, "frames": 1024, "sha256": hashlib.sha256(p.read_bytes()).hexdigest()}))
    hidden = path.rename(path.with_suffix(".hidden"))
    try:
        assert train.finetune_tree_main(["--resume", str(run)]) == 0
    finally:
        hidden.rename(path)
    a, b = (ckpt_lib.load_checkpoint(r / "checkpoints" / "ckpt_000000002048.pt")["loss_state"] for r in (full, run))
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert (run / "tree.json").read_bytes() == (full / "tree.json").read_bytes()
