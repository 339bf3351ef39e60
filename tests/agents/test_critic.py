"""The critic in the policy file and ``agents.critic``: files with and without a critic round-trip
(a format-1 file loads without one), V equals the TorchRL critic, the trainer exports
its critic with the reward it estimates, returns and the regression are exact on a toy with
known values, the shaped reward is the hand formula, and a small fit end to end."""

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import dataclasses  # noqa: E402
import types  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402
from tensordict import TensorDict  # noqa: E402

import agents  # noqa: E402
from agents import critic as cr  # noqa: E402
from agents.models import make_actor, make_critic  # noqa: E402
from agents.policy import attach_critic, load_policy, save_policy  # noqa: E402

ENV = "AsvDocking-v0"
SPEC = {"task": {"c_time": 0.01}, "berths": [["trondheim", 0]], "dwell_steps": 0, "shaping": None}


def _nets(seed: int, hidden: int = 32, symlog: bool = True):
    torch.manual_seed(seed)
    actor = make_actor(hidden, symlog=symlog)
    critic = make_critic(hidden, symlog=symlog)
    with torch.no_grad():
        for p in critic.parameters():
            p.mul_(3.0)
    loc, scale = torch.randn(9) * 5, torch.rand(9) * 20 + 0.5
    return actor.module[0].module, critic, loc, scale


def _obs(n: int, seed: int = 0) -> np.ndarray:
    return (np.random.default_rng(seed).normal(size=(n, 9)) * 60).astype(np.float32)


def _torch_value(critic, obs, loc, scale) -> np.ndarray:
    with torch.no_grad():
        td = TensorDict({"observation": (torch.from_numpy(obs) - loc) / scale}, [len(obs)])
        return critic(td)["state_value"].squeeze(-1).numpy()


# ----------------------------------------------------------------------------- the file
def test_committed_policy_file_carries_its_critic_and_a_format_1_copy_still_loads(tmp_path):
    policy = load_policy(agents.DEFAULT_POLICY)
    assert policy.info["format"] == "dockbench-policy/2" and policy.critic is not None
    fit = policy.critic.info["fit"]
    assert fit["explained_variance_heldout"] > 0.95 and fit["heldout_episodes"] >= 20
    obs = _obs(16)
    assert np.all(np.isfinite(policy.value(obs)))
    # the same file as format 1 (before critics were stored): it loads, acts the same, has no critic
    payload = torch.load(agents.DEFAULT_POLICY, weights_only=True)
    old = {k: v for k, v in payload.items() if not k.startswith("critic")}
    torch.save({**old, "format": "dockbench-policy/1"}, tmp_path / "v1.pt")
    v1 = load_policy(tmp_path / "v1.pt")
    assert v1.info["format"] == "dockbench-policy/1" and v1.critic is None
    with pytest.raises(ValueError, match="carries no critic.*python -m agents.critic"):
        v1.value(np.zeros(9))
    np.testing.assert_array_equal(v1(obs), policy(obs))


def test_policy_file_round_trips_with_and_without_a_critic(tmp_path):
    head, critic, loc, scale = _nets(0)
    info = {"source": "test", "gamma": 0.97, "reward": SPEC}
    kw = dict(env_id=ENV, env_config={}, train_config={"seed": 0}, frames=7, git_revision="abc", symlog=True)
    save_policy(tmp_path / "with.pt", head.mlp, loc, scale, critic=cr.critic_mlp(critic), critic_info=info, **kw)
    save_policy(tmp_path / "without.pt", head.mlp, loc, scale, **kw)
    with_c, without = load_policy(tmp_path / "with.pt"), load_policy(tmp_path / "without.pt")
    assert with_c.info["format"] == without.info["format"] == "dockbench-policy/2"
    assert without.critic is None and "critic_state_dict" not in with_c.info
    assert with_c.critic.info == info and with_c.info["critic_info"] == info
    obs = _obs(300)
    np.testing.assert_array_equal(with_c(obs), without(obs))  # the actor is the same either way
    v = with_c.value(obs)
    assert v.dtype == np.float64 and v.shape == (300,)
    want = _torch_value(critic, obs, loc, scale)
    assert np.std(want) > 1.0  # a critic with spread, not a constant
    np.testing.assert_allclose(v, want, rtol=1e-5, atol=1e-4)
    np.testing.assert_array_equal(with_c.value(obs), v)  # the same batch, the same values
    assert with_c.value(obs[3]) == pytest.approx(v[3], rel=1e-12, abs=1e-12)
    with pytest.raises(ValueError, match="shape"):
        with_c.value(np.zeros((2, 8)))
    with pytest.raises(ValueError, match="finite"):
        with_c.value(np.full(9, np.nan))


def test_attach_critic_copies_the_committed_file_with_a_critic(tmp_path):
    old = load_policy(agents.DEFAULT_POLICY)
    _, critic, _, _ = _nets(1, hidden=16)
    info = {"source": "agents.critic", "gamma": 0.995, "reward": SPEC}
    attach_critic(agents.DEFAULT_POLICY, tmp_path / "p.pt", cr.critic_mlp(critic), info)
    new = load_policy(tmp_path / "p.pt")
    assert new.info["format"] == "dockbench-policy/2" and new.critic is not None
    for k in ("frames", "git_revision", "env_id", "command", "config"):
        assert new.info[k] == old.info[k]
    obs = _obs(64, seed=3)
    np.testing.assert_array_equal(new(obs), old(obs))
    loc, scale = old.module.loc, old.module.scale  # the critic reads the actor's normalisation (symlog)
    np.testing.assert_allclose(new.value(obs), _torch_value(critic, obs, loc, scale), rtol=1e-5, atol=1e-4)


@pytest.mark.parametrize("info, match", [({"gamma": 1.5, "reward": SPEC}, "gamma must be a number in"),
                                         ({"gamma": 0.9}, "reward must be a dict"), (None, "must be a dict")])
def test_bad_critic_info_is_refused(tmp_path, info, match):
    head, critic, loc, scale = _nets(2)
    with pytest.raises(ValueError, match=match):
        save_policy(tmp_path / "p.pt", head.mlp, loc, scale, env_id=ENV, env_config={}, train_config={}, frames=0,
                    git_revision="x", critic=cr.critic_mlp(critic), critic_info=info)
    assert not (tmp_path / "p.pt").exists()


def test_a_critic_that_does_not_fit_its_hidden_width_is_a_clear_error(tmp_path):
    head, critic, loc, scale = _nets(3)
    path = tmp_path / "p.pt"
    save_policy(path, head.mlp, loc, scale, env_id=ENV, env_config={}, train_config={}, frames=0, git_revision="x",
                critic=cr.critic_mlp(critic), critic_info={"gamma": 0.9, "reward": SPEC})
    payload = torch.load(path, weights_only=True)
    payload["critic_hidden"] = 8
    torch.save(payload, path)
    with pytest.raises(ValueError, match="critic does not load"):
        load_policy(path)


def test_trainer_exports_its_critic_with_the_training_reward(tmp_path):
    import envs
    from agents.config import TrainConfig
    from agents.trainer import Trainer

    cfg = TrainConfig()
    head, critic, loc, scale = _nets(4, hidden=16, symlog=cfg.env.obs_symlog)
    vec = envs.make_vec(2, ENV)
    stub = types.SimpleNamespace(cfg=cfg, base_env=types.SimpleNamespace(vec=vec), head=head, critic=critic,
                                 obs_norm=types.SimpleNamespace(loc=loc, scale=scale), frames=123, command="train",
                                 saved_config=lambda: {"loss": {"gamma": cfg.loss.gamma}})
    try:
        Trainer.export_policy(stub, tmp_path / "policy.pt", {"success": 0.5})
    finally:
        vec.close()
    policy = load_policy(tmp_path / "policy.pt")
    info = policy.critic.info
    assert info["source"] == "training" and info["gamma"] == cfg.loss.gamma and info["lmbda"] == cfg.loss.lmbda
    assert cfg.env.shaping.active and info["reward"]["shaping"] == dataclasses.asdict(cfg.env.shaping)
    assert info["reward"]["dwell_steps"] == cfg.env.train_dwell_steps and info["reward"]["berths"] == [["trondheim", 0]]
    obs = _obs(100, seed=4)
    np.testing.assert_allclose(policy.value(obs), _torch_value(critic, obs, loc, scale), rtol=1e-5, atol=1e-4)


# ----------------------------------------------------------------------------- the fit
def test_discounted_returns_of_a_constant_reward_are_the_geometric_sum():
    gamma, lengths = 0.9, [1, 5, 30]
    offsets = np.concatenate([[0], np.cumsum(lengths)])
    reward = np.ones(offsets[-1])
    k = np.concatenate([np.arange(n, 0, -1) for n in lengths])  # steps left, this one included
    G = cr.discounted_returns(reward, offsets, gamma)
    np.testing.assert_allclose(G, (1 - gamma ** k) / (1 - gamma), rtol=1e-12, atol=0)
    boot = np.array([2.0, 0.0, -3.0])  # the value after the last step, discounted in
    Gb = cr.discounted_returns(reward, offsets, gamma, boot)
    np.testing.assert_allclose(Gb, (1 - gamma ** k) / (1 - gamma) + gamma ** k * np.repeat(boot, lengths),
                               rtol=1e-12, atol=0)
    with pytest.raises(ValueError, match="gamma"):
        cr.discounted_returns(reward, offsets, 1.5)
    with pytest.raises(ValueError, match="offsets"):
        cr.discounted_returns(reward, offsets[:-1], gamma)


def test_fit_value_recovers_known_values_through_the_normalisation():
    """Episodes of a constant reward: V(k steps left) = (1 − γ^k) / (1 − γ) exactly; the steps left
    are observation 0 (raw, 1-80), the other observations small noise the fit must ignore."""
    from agents.policy import ValueFunction

    gamma = 0.95
    lengths = np.arange(1, 81)
    offsets = np.concatenate([[0], np.cumsum(lengths)])
    k = np.concatenate([np.arange(n, 0, -1) for n in lengths]).astype(np.float64)
    G = cr.discounted_returns(np.ones(offsets[-1]), offsets, gamma)
    X = (np.random.default_rng(0).normal(size=(len(k), 9)) * 0.1).astype(np.float32)
    X[:, 0] = k
    loc, scale = torch.zeros(9), torch.tensor([20.0] + [1.0] * 8)
    net = cr.fit_value(X, G, loc=loc, scale=scale, symlog=True, hidden=32, epochs=60, batch_size=64, seed=1)
    V = ValueFunction(net, loc, scale, True, {})(X)
    exact = (1 - gamma ** k) / (1 - gamma)
    assert np.ptp(exact) > 15
    assert cr.explained_variance(exact, V) > 0.999
    assert np.max(np.abs(V - exact)) < 0.03 * np.ptp(exact)
    again = cr.fit_value(X, G, loc=loc, scale=scale, symlog=True, hidden=32, epochs=60, batch_size=64, seed=1)
    for a, b in zip(net.state_dict().values(), again.state_dict().values()):
        assert torch.equal(a, b)  # deterministic for a seed
    with pytest.raises(ValueError, match="epochs must be an integer in"):
        cr.fit_value(X, G, loc=loc, scale=scale, symlog=True, epochs=0)


def test_training_reward_adds_the_shaping_by_hand():
    from agents.shaping import ShapingParams

    p = ShapingParams(k_dist=0.5, k_linger=0.1, linger_length=20.0, scale=2.0)
    rng = np.random.default_rng(5)
    obs, nxt = (rng.normal(size=(50, 9)) * 30).astype(np.float32), (rng.normal(size=(50, 9)) * 30).astype(np.float32)
    env_r = rng.normal(size=50).astype(np.float32)
    d, d2 = np.hypot(obs[:, 0], obs[:, 1]), np.hypot(nxt[:, 0], nxt[:, 1])  # offset 0: the berth point
    want = env_r + 2.0 * ((-0.5 * d2) - (-0.5 * d) - 0.1 * np.minimum(d2, 20.0) / 20.0)
    got = cr.TrainingReward({**SPEC, "shaping": dataclasses.asdict(p)})(env_r, obs, nxt)
    assert got.dtype == np.float64
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-4)
    np.testing.assert_array_equal(cr.TrainingReward(SPEC)(env_r, obs, nxt), env_r.astype(np.float64))


def test_reward_mismatch_names_what_differs():
    have = {"task": {"c_progress": 0.0, "c_time": 0.01}, "berths": [["trondheim", 0]], "dwell_steps": 20}
    want = {"task": {"c_progress": 0.1, "c_time": 0.01}, "berths": [["trondheim", 0]], "dwell_steps": 0}
    diff = cr.reward_mismatch(have, want)
    assert len(diff) == 2 and diff[0].startswith("task.c_progress 0.0") and diff[1].startswith("dwell_steps 20")
    assert cr.reward_mismatch(want, dict(want)) == []


def test_next_observations_end_with_the_final_ones():
    obs = np.arange(5 * 9, dtype=np.float32).reshape(5, 9)
    final = -np.ones((2, 9), dtype=np.float32)
    nxt = cr.next_observations(obs, np.array([0, 3, 5]), final)
    np.testing.assert_array_equal(nxt, np.stack([obs[1], obs[2], final[0], obs[4], final[1]]))


def test_a_small_fit_end_to_end_records_its_quality(steering, tmp_path):
    """A steering policy, short episodes: the stored explained variance is the one of the saved
    critic on the held-out episodes' returns, recomputed here from a fresh run."""
    policy, path = steering
    kw = dict(starts=5, seed=11, batch=3, env_kwargs={"max_episode_steps": 40})
    net, info = cr.fit_critic(policy, hidden=16, epochs=20, log=None, **kw)
    attach_critic(path, tmp_path / "c.pt", net, info)
    loaded = load_policy(tmp_path / "c.pt")
    fit = loaded.critic.info["fit"]
    assert info["gamma"] == 0.99 and info["reward"]["shaping"] is None  # the train config has neither
    assert fit["episodes"] == 5 and fit["heldout_episodes"] == 1 and fit["cpu_s"] > 0
    from envs.starts import draw_starts

    ep = cr.collect(policy, ENV, draw_starts(ENV, 5, 11, kw["env_kwargs"]), batch=5, env_kwargs=kw["env_kwargs"])
    assert len(ep.obs) == fit["states"]
    boot = np.where(ep.terminated, 0.0, loaded.value(ep.final_obs))
    G = cr.discounted_returns(ep.reward, ep.offsets, 0.99, boot)
    held = slice(int(ep.offsets[4]), int(ep.offsets[5]))
    V = loaded.value(ep.obs[held])
    assert fit["explained_variance_heldout"] == pytest.approx(cr.explained_variance(G[held], V), abs=1e-3)
    assert fit["cut_by_step_limit"] == int(np.sum(~ep.terminated))


def test_fit_critic_refuses_bad_arguments_before_running(steering):
    policy, _ = steering
    with pytest.raises(ValueError, match=r"starts must be an integer in \[2, 100000\]"):
        cr.fit_critic(policy, starts=1, log=None)
    with pytest.raises(ValueError, match="env must be one of"):
        cr.fit_critic(policy, env_id="Nope-v0", log=None)


@pytest.fixture(scope="module")
def steering(tmp_path_factory):
    torch.manual_seed(0)
    actor = make_actor(64)
    head = actor.module[0].module
    with torch.no_grad():
        head.mlp[-1].weight.mul_(150.0)
    path = tmp_path_factory.mktemp("steer") / "policy.pt"
    scale = torch.tensor([100.0, 100.0, 1.0, 1.0, 0.3, 0.05, 1.0, 50.0, 1.0])
    save_policy(path, head.mlp, torch.zeros(9), scale, env_id=ENV, env_config={}, train_config={"seed": 0},
                frames=0, git_revision="test")
    return load_policy(path), path
