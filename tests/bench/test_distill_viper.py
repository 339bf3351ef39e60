"""Method "viper": the one-step advantage and the weights against a hand computation with a stub
critic, the refusals (no critic, a critic of another reward), and a tiny distillation whose
stored weights differ from 1 exactly on the states where the critic's advantage is negative,
alone and as a matrix method."""

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import csv  # noqa: E402
import json  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from bench import distill as dl  # noqa: E402
from bench import rollouts  # noqa: E402
from lmt import LinearModelTree  # noqa: E402

ENV = "AsvDocking-v0"
STEPS = 60
TINY = dict(env_kwargs={"max_episode_steps": STEPS}, n_random=300, rollout_starts=3, rounds=1, starts_per_round=6,
            heldout_starts=2, check_starts=0, cut=50, batch=8, tree={"max_leaves": 4, "min_samples_leaf": 10})


def _ro(steps, outcomes, x0, final_x0, reward):
    """A hand-made Rollouts: observation 0 of each row is x0, of each final observation final_x0."""
    n, e = sum(steps), len(steps)
    obs = np.zeros((n, 9), dtype=np.float32)
    obs[:, 0] = x0
    final = np.zeros((e, 9), dtype=np.float32)
    final[:, 0] = final_x0
    return rollouts.Rollouts(starts=np.zeros((e, 6)), offsets=np.concatenate([[0], np.cumsum(steps)]),
                             outcome=np.array(outcomes, dtype=np.int8), returns=np.zeros(e), obs=obs,
                             pose=np.zeros((n, 3), np.float32), actions=np.zeros((n, 5), np.float32), beside=None,
                             reward=np.asarray(reward, np.float32), final_obs=final,
                             final_pose=np.zeros((e, 3), np.float32), meta={})


def test_advantage_and_weights_equal_a_hand_computation():
    # episode 0 crashes after 3 steps (terminal), episode 1 is cut by the 2-step limit (bootstrapped),
    # episode 2 leaves the area after 1 step (a timeout before the limit: terminal)
    ro = _ro([3, 2, 1], [2, 3, 3], x0=[1.0, 2.0, 4.0, 0.5, 1.5, 3.0], final_x0=[10.0, 6.0, 7.0],
             reward=[0.5, -1.0, -50.0, 0.25, 0.0, -50.0])
    stub = lambda obs: 2.0 * np.asarray(obs, dtype=np.float64)[:, 0]  # V(s) = 2 x0
    g = 0.9
    A = dl.one_step_advantage(ro, stub, ro.reward, g, max_episode_steps=2)
    want = [0.5 + g * 4 - 2, -1.0 + g * 8 - 4, -50.0 + 0 - 8,  # crashed: V = 0 after the last step
            0.25 + g * 3 - 1, 0.0 + g * 12 - 3,  # cut: V(final observation) = 12
            -50.0 + 0 - 6]  # left the area
    assert A.dtype == np.float64
    np.testing.assert_allclose(A, want, rtol=1e-12, atol=0)
    w = dl.viper_weights(A, 4.0)
    cost = np.maximum(0.0, -np.array(want))
    np.testing.assert_allclose(w, 1 + 4.0 * cost / cost.mean(), rtol=1e-12, atol=0)
    assert np.all((w == 1.0) == (np.array(want) >= 0)) and w.mean() == pytest.approx(5.0)  # mean 1 + scale
    assert dl.viper_weights(np.array([0.0, 2.0]), 4.0).tolist() == [1.0, 1.0]  # no negative advantage
    assert dl.viper_weights(A, 0.0).tolist() == [1.0] * 6


def test_viper_scale_is_validated_by_name():
    with pytest.raises(ValueError, match=r"viper_scale must be a number in \[0, 1000\]"):
        dl.DistillConfig(method="viper", viper_scale=-1.0)
    assert "viper" in dl.METHODS and dl.DistillConfig(method="viper").viper_scale == 4.0


def test_viper_refuses_a_teacher_without_a_critic(steering_policy, tmp_path):
    cfg = dl.DistillConfig(**{**TINY, "method": "viper"})
    for teacher in (steering_policy(0), rollouts.load_teacher("scripted", ENV)[0]):
        with pytest.raises(ValueError, match="carries none.*python -m agents.critic POLICY.pt --out"):
            dl.Distiller(cfg, teacher, tmp_path / "run", log=None)
        assert not (tmp_path / "run").exists()  # refused before any file


def test_viper_refuses_a_critic_of_another_reward(critic_policy, tmp_path):
    from agents.policy import attach_critic, load_policy

    policy, path = critic_policy
    info = json.loads(json.dumps(policy.critic.info))
    info["reward"]["task"]["c_progress"] = 0.0  # a training task of its own
    attach_critic(path, tmp_path / "other.pt", _mlp(path), info)
    cfg = dl.DistillConfig(**{**TINY, "method": "viper"})
    with pytest.raises(ValueError, match=r"another env reward.*task\.c_progress 0\.0.*python -m agents.critic"):
        dl.Distiller(cfg, load_policy(tmp_path / "other.pt"), tmp_path / "run", log=None)
    assert not (tmp_path / "run").exists()


def test_viper_weights_differ_from_one_exactly_where_the_advantage_is_negative(critic_policy, tmp_path):
    policy, _ = critic_policy
    cfg = dl.DistillConfig(**{**TINY, "method": "viper"})
    _, metrics = dl.distill(cfg, policy, tmp_path, log=None)
    d = dl.Distiller(cfg, policy, tmp_path, resume=True, log=None)
    with np.load(tmp_path / "data_000.npz") as z:
        assert "W" not in z.files  # round 0: weight 1, its data as the paper's method stores them
        n0 = len(z["X"])
    # by hand: round 0's tree drives from round 1's starts, the policy beside it; the failed episodes
    tree = rollouts.TreeController(d.load_tree(0), cfg.target)
    ro = rollouts.run(ENV, dl.draw_starts(cfg, "round", cfg.starts_per_round, 1), tree, policy, batch=3,
                      env_kwargs=cfg.env())
    gamma = policy.critic.info["gamma"]
    assert policy.critic.info["reward"]["shaping"] is None  # the reward is the rollouts' env reward
    A, X = [], []
    for e in np.flatnonzero(ro.outcome_names() != "docked"):
        rows = ro.rows(e)
        v = [float(policy.value(o)) for o in ro.obs[rows]]
        cut = ro.outcome[e] == 3 and ro.steps[e] == STEPS
        after = float(policy.value(ro.final_obs[e])) if cut else 0.0
        nxt = v[1:] + [after]
        A += [float(r) + gamma * n - c for r, n, c in zip(ro.reward[rows], nxt, v)]
        X.append(ro.obs[rows])
    A = np.array(A)
    with np.load(tmp_path / "data_001.npz") as z:
        np.testing.assert_array_equal(z["X"], np.concatenate(X))
        W = z["W"]
    neg = A < 0
    assert 0 < neg.sum() < len(A)  # both kinds of state, so the test can tell them apart
    assert np.all(W[neg] != 1.0) and np.all(W[~neg] == 1.0)
    np.testing.assert_allclose(W, 1 + cfg.viper_scale * np.maximum(0, -A) / np.maximum(0, -A).mean(), rtol=1e-9)
    adv = metrics[1]["advantage"]
    assert adv["gamma"] == gamma and adv["negative_fraction"] == pytest.approx(neg.mean())
    assert metrics[1]["weight_sum"] == pytest.approx(W.sum())
    # the fit uses them: round 1's tree is the weighted fit of everything collected
    Xf, Af, _ = d.load_data(1)
    Wf = d.load_weights(1)
    assert np.all(Wf[:n0] == 1.0) and np.array_equal(Wf[n0:], W)
    Y = rollouts.targets_from_actions(Af, cfg.target)
    by_hand = LinearModelTree(**cfg.tree_kwargs(1)).fit(Xf.astype(np.float64), Y, sample_weight=Wf)
    assert d.load_tree(1).to_dict() == by_hand.to_dict()


def test_viper_is_a_matrix_method(critic_policy, tmp_path):
    from bench import matrix as mx

    _, path = critic_policy
    distill = [f'env_kwargs={{"max_episode_steps": {STEPS}}}', "n_random=300", "rollout_starts=3",
               "starts_per_round=3", "heldout_starts=2", "check_starts=0", "cut=50", "batch=8",
               'tree={"max_leaves": 4, "min_samples_leaf": 10}', "viper_scale=2"]
    spec = mx.MatrixSpec(name="v", policy=str(path), methods=["viper"], max_leaves=[4], rounds=[1],
                         min_samples_leaf=[10], n=4, cut=50, batch=8, distill=distill, seeds=[0])
    rows = mx.run_matrix(spec, root=tmp_path, workers=1, log=None)
    assert len(rows) == 1 and rows[0]["method"] == "viper"
    with open(tmp_path / "v" / "cells.csv", newline="") as fh:
        assert [r["method"] for r in csv.DictReader(fh)] == ["viper"]
    with np.load(tmp_path / "v" / "data" / f"{ENV}_s0_viper" / "data_001.npz") as z:
        assert np.any(z["W"] != 1.0) and z["W"].mean() == pytest.approx(3.0)  # 1 + viper_scale


def _mlp(path):
    import torch

    from agents.policy import critic_net

    payload = torch.load(path, weights_only=True)
    net = critic_net(int(payload["critic_hidden"]))
    net.load_state_dict(payload["critic_state_dict"])
    return net


@pytest.fixture(scope="module")
def critic_policy(tmp_path_factory):
    """A steering policy (tests/bench/conftest.py's recipe) with a critic fitted on a few short episodes."""
    import torch

    from agents import critic as cr
    from agents.models import make_actor
    from agents.policy import attach_critic, load_policy, save_policy

    torch.manual_seed(5)
    head = make_actor(400).module[0].module
    with torch.no_grad():
        head.mlp[-1].weight.mul_(150.0)
    root = tmp_path_factory.mktemp("critic_policy")
    scale = torch.tensor([100.0, 100.0, 1.0, 1.0, 0.3, 0.05, 1.0, 50.0, 1.0])
    save_policy(root / "policy.pt", head.mlp, torch.zeros(9), scale, env_id=ENV, env_config={},
                train_config={"seed": 0}, frames=0, git_revision="test")
    net, info = cr.fit_critic(load_policy(root / "policy.pt"), starts=4, seed=1, batch=4, hidden=16, epochs=10,
                              env_kwargs={"max_episode_steps": STEPS}, log=None)
    attach_critic(root / "policy.pt", root / "with_critic.pt", net, info)
    return load_policy(root / "with_critic.pt"), root / "with_critic.pt"


def test_matrix_refuses_viper_without_a_critic_before_writing(tmp_path, critic_policy):
    from bench import matrix

    bare = critic_policy[1].parent / "policy.pt"  # the same policy saved without its critic
    spec = matrix.MatrixSpec(name="v", policy=str(bare), methods=["viper"], max_leaves=[8], seeds=[0],
                             rounds=[1], n=4)
    with pytest.raises(ValueError, match="agents.critic"):
        matrix.run_matrix(spec, root=tmp_path, workers=1, log=None)
    assert not (tmp_path / "v").exists()
