"""Agent pieces: TorchRL env specs and resets, config, policy export equivalence, corrupt files."""

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import dataclasses  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402
from tensordict import TensorDict  # noqa: E402
from torchrl.envs import Compose, ObservationNorm, RewardSum, StepCounter, TransformedEnv  # noqa: E402
from torchrl.envs.utils import ExplorationType, check_env_specs, set_exploration_type  # noqa: E402

import envs  # noqa: E402,F401
from agents import checkpoint as ckpt_lib  # noqa: E402
from agents.config import TrainConfig, quick_config  # noqa: E402
from agents.models import make_actor  # noqa: E402
from agents.policy import load_policy, save_policy  # noqa: E402
from agents.torchrl_env import AsvDockingTorchEnv  # noqa: E402

torch.distributions.Distribution.set_default_validate_args(False)


@pytest.fixture(scope="module")
def env():
    e = AsvDockingTorchEnv(3, kwargs={"max_episode_steps": 4})
    yield e
    e.close()


def test_check_env_specs_base_and_transformed(env):
    env.set_seed(0)
    check_env_specs(env)
    t = TransformedEnv(env, Compose(ObservationNorm(loc=torch.zeros(9), scale=torch.ones(9), in_keys=["observation"],
                                                    standard_normal=True), StepCounter(), RewardSum()))
    check_env_specs(t)


def test_reset_matches_single_env_seeding(env):
    """Vessel i after set_seed(s) starts where gymnasium's single env starts with seed s + i."""
    env.set_seed(11)
    td = env.reset()
    single = gym.make("envs:AsvDocking-v0", max_episode_steps=4)
    for i in range(3):
        obs, _ = single.reset(seed=11 + i)
        np.testing.assert_allclose(td["observation"][i].numpy(), obs, rtol=0, atol=0)
    single.close()


def test_partial_reset_touches_only_masked_vessels(env):
    env.set_seed(3)
    td = env.reset()
    for _ in range(4):  # max_episode_steps = 4: every vessel is truncated now
        td = env.step(td.set("action", torch.zeros(3, 5)))["next"]
    assert td["truncated"].all() and td["done"].all() and not td["terminated"].any()
    assert (td["outcome"] == 3).all()  # timeout
    before = td["observation"].clone()
    mask = torch.tensor([[False], [True], [False]])
    out = env.reset(td.clone().set("_reset", mask))
    after = out["observation"]
    assert torch.equal(after[0], before[0]) and torch.equal(after[2], before[2])
    assert not torch.equal(after[1], before[1])
    assert not out["done"][1].any()


def test_rollout_across_episode_ends(env):
    """step_and_maybe_reset resets finished vessels through "_reset" (the collector's path)."""
    env.set_seed(0)
    ro = env.rollout(10, policy=lambda td: td.set("action", torch.zeros(3, 5)), break_when_any_done=False)
    assert ro.batch_size == torch.Size([3, 10])
    done = ro["next", "done"].squeeze(-1)
    assert done[:, 3].all() and done[:, 7].all() and done.sum() == 6


def test_config_roundtrip_and_errors(tmp_path):
    c = quick_config()
    assert TrainConfig.from_dict(c.to_dict()) == c
    c2 = c.override(["optim.lr=1e-4", "env.kwargs={\"max_start_distance\": 150}", "seed=5"])
    assert c2.optim.lr == 1e-4 and c2.env.kwargs.overrides() == {"max_episode_steps": 200, "max_start_distance": 150}
    assert c2.seed == 5
    with pytest.raises(ValueError, match="unknown field"):
        c.override(["optim.lrr=1"])
    with pytest.raises(ValueError, match="unknown fields"):
        TrainConfig.from_dict({"optim": {"nope": 1}})
    with pytest.raises(ValueError, match="optim.minibatch_size"):
        c.override(["optim.minibatch_size=100000"]).validate()
    with pytest.raises(ValueError, match="must be an integer"):
        TrainConfig.from_dict({"env": {"num_envs": "many"}})


# Fields where plain `dockbench train` legitimately differs from the shipped run's config.json:
# the run's seed (the recipe was run with seed 43 only), its thread count (two runs shared 2
# cores), its bf16 request (true on the CPU it ran on; the default "auto" picks per CPU) and
# the progress bar (display only). Every other field must be the recipe's.
NOT_RECIPE = {"seed": 43, "optim.threads": 1, "optim.autocast_bf16": True, "logging.progress_bar": False}


def _flat(d, prefix=""):
    out = {}
    for k, v in d.items():
        if isinstance(v, dict) and prefix.count(".") < 1 and k in TrainConfig().to_dict():
            out.update(_flat(v, f"{k}."))
        else:
            out[prefix + k] = v
    return out


def test_defaults_are_the_shipped_recipe(repo):
    """Loading the shipped agents/trained/config.json gives the defaults, apart from NOT_RECIPE."""
    shipped_path = str(repo / "agents" / "trained" / "config.json")
    shipped = TrainConfig.load(shipped_path)
    a, b = _flat(TrainConfig().to_dict()), _flat(shipped.to_dict())
    assert a.keys() == b.keys()
    assert {k: b[k] for k in NOT_RECIPE} == NOT_RECIPE
    recipe = {k: v for k, v in b.items() if k not in NOT_RECIPE}
    assert {k: v for k, v in a.items() if k not in NOT_RECIPE} == recipe
    assert len(recipe) > 50  # the comparison covers the recipe's fields, not an empty set
    assert (TrainConfig().seed, TrainConfig().optim.autocast_bf16, TrainConfig().logging.progress_bar) == (0, "auto", True)
    # Nothing in the file was silently dropped but the removed options, each at its neutral value.
    from agents.config import RETIRED

    raw = _flat(json.loads(open(shipped_path).read()))
    retired = {f"{g}.{k}": v for g, fields in RETIRED.items() for k, v in fields.items()}
    assert set(raw) - set(a) == set(retired) and all(raw[k] == v for k, v in retired.items())
    # Plain `dockbench train` and `--config agents/trained/config.json` resolve to the same recipe.
    from agents.train import resolve_config

    assert resolve_config(False, shipped_path) == shipped
    assert resolve_config(False, None, [f"{k}={json.dumps(v)}" for k, v in NOT_RECIPE.items()]) == shipped


def test_removed_options_load_only_at_their_neutral_value():
    c = TrainConfig.from_dict({"env": {"reward_scale": 1.0, "train_box_heading": 0, "train_box_speed": 0.0}})
    assert c == TrainConfig()
    for name, bad in (("reward_scale", 2.0), ("train_box_heading", 5.0), ("train_box_speed", 0.3)):
        with pytest.raises(ValueError, match=f"env.{name} = {bad}: this option was removed; only its neutral"):
            TrainConfig.from_dict({"env": {name: bad}})
        with pytest.raises(ValueError, match="unknown field"):
            TrainConfig().override([f"env.{name}={bad}"])


def test_autocast_bf16_is_auto_true_or_false():
    """Old configs' true/false still load; "auto" is the default; anything else names the allowed values."""
    for v in ("auto", True, False):
        c = TrainConfig.from_dict({"optim": {"autocast_bf16": v}})
        assert c.optim.autocast_bf16 is v or c.optim.autocast_bf16 == v == "auto"
        assert TrainConfig.from_dict(c.to_dict()) == c
    assert TrainConfig().override(["optim.autocast_bf16=true"]).optim.autocast_bf16 is True
    assert TrainConfig().override(["optim.autocast_bf16=auto"]).optim.autocast_bf16 == "auto"
    for bad in ("yes", 1, 0, "True", None):
        with pytest.raises(ValueError, match='optim.autocast_bf16 must be one of "auto", true, false'):
            TrainConfig.from_dict({"optim": {"autocast_bf16": bad}})
    c = TrainConfig()
    c.optim.autocast_bf16 = 1  # set in code, not loaded: validate() catches it
    with pytest.raises(ValueError, match='optim.autocast_bf16 = 1 is invalid; allowed: "auto", true, false'):
        c.validate()
    # A run's saved config.json carries a "resolved" section (what ran); loading it drops that.
    saved = {**TrainConfig().to_dict(), "resolved": {"optim.autocast_bf16": {"requested": "auto", "used": False}}}
    assert TrainConfig.from_dict(saved) == TrainConfig()


def test_optim_threads_default_follows_the_machine(monkeypatch):
    import os

    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 2, 5}, raising=False)
    assert TrainConfig().optim.threads == 3
    monkeypatch.delattr(os, "sched_getaffinity", raising=False)
    monkeypatch.setattr(os, "cpu_count", lambda: None)
    assert TrainConfig().optim.threads == 1


def test_quick_config_is_the_recipe_smaller_and_shorter():
    """--quick differs from the defaults only in size and length, with the frame schedules scaled
    so that failure replay and slip starts switch on inside its 2048 frames."""
    from agents.curriculum import apply_start_schedule

    q, d = _flat(quick_config().to_dict()), _flat(TrainConfig().to_dict())
    assert {k for k in q if q[k] != d[k]} == {
        "env.num_envs", "env.kwargs", "env.obs_norm_steps", "env.curriculum_frames", "env.replay_after_frames",
        "env.slip_after_frames", "collector.frames_per_batch", "collector.total_frames", "optim.epochs",
        "optim.minibatch_size", "logging.eval_every_frames", "logging.eval_episodes", "logging.progress_bar",
        "checkpoint.every_frames"}
    c = quick_config()

    class Recorder:
        def __getattr__(self, name):
            return lambda *args: calls.setdefault(name, args)
    for frames, switched_on in ((512, False), (1024, True)):
        calls = {}
        apply_start_schedule(c, Recorder(), frames)
        assert ("set_replay_starts" in calls) is switched_on and ("set_slip_starts" in calls) is switched_on
    assert calls["set_slip_starts"][0].tolist() == [False] * 3 + [True] * 4 + [False]
    assert calls["set_replay_starts"][0].tolist() == [False, False, True] + [False] * 5


def _random_actor_and_norm(seed: int):
    torch.manual_seed(seed)
    actor = make_actor(64, init_log_std=-1.0)
    head = actor.module[0].module
    with torch.no_grad():
        for p in head.mlp.parameters():  # larger weights so that some actions saturate near ±1
            p.mul_(30.0)
    loc = torch.randn(9) * 10
    scale = torch.rand(9) * 50 + 0.1
    return actor, head, loc, scale


@pytest.mark.parametrize("state_std", [False, True])
def test_tanh_normal_sample_is_the_actors_draw_bit_for_bit(state_std):
    """The collector's sampling path against the ProbabilisticActor: the same random state gives
    the same loc, scale, action and log-prob bits, saturated and tiny-scale rows included."""
    from tensordict.nn import set_composite_lp_aggregate, set_interaction_type

    from agents.models import sampling_head, tanh_normal_sample

    torch.manual_seed(0)
    actor = make_actor(hidden=64, state_std=state_std)
    with torch.no_grad():
        for p in actor.parameters():
            p.add_(torch.randn_like(p) * 0.5)  # spread the outputs: loc up to ±10 (tanh saturates)
    head = sampling_head(actor)
    assert head is actor.module[0].module
    obs = torch.randn(300, 9) * torch.logspace(-2, 2, 300).unsqueeze(1)
    with torch.no_grad(), set_interaction_type(ExplorationType.RANDOM), set_composite_lp_aggregate(False):
        for seed in range(3):
            torch.manual_seed(seed)
            want = actor(TensorDict({"observation": obs}, batch_size=[300]))
            torch.manual_seed(seed)
            loc, scale = head(obs)
            action, log_prob = tanh_normal_sample(loc, scale)
            got = {"loc": loc, "scale": scale, "action": action, "action_log_prob": log_prob}
            for k, v in got.items():
                assert v.dtype == want[k].dtype and torch.equal(v, want[k]), (seed, k)
            lim = torch.tensor(1.0 - torch.finfo(torch.float32).resolution)
            assert action.abs().max() == lim  # saturated rows: the clamp ran
    # anything else keeps the actor's own path
    other = make_actor(hidden=8)
    other.module[1].distribution_kwargs = {"low": -2.0, "high": 2.0, "tanh_loc": False}
    assert sampling_head(other) is None and sampling_head(actor.module[0]) is None


def test_load_policy_matches_torchrl_actor(tmp_path):
    actor, head, loc, scale = _random_actor_and_norm(0)
    path = tmp_path / "p.pt"
    save_policy(path, head.mlp, loc, scale, env_id="AsvDocking-v0", env_config={"frame_skip": 5},
                train_config={"seed": 0}, frames=1234, git_revision="abc")
    policy = load_policy(path)
    rng = np.random.default_rng(0)
    obs = (rng.normal(size=(256, 9)) * 200).astype(np.float32)
    normed = (torch.from_numpy(obs) - loc) / scale
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        expected = actor(TensorDict({"observation": normed}, [256]))["action"].numpy()
    got = policy(obs)
    assert got.dtype == np.float32 and got.shape == (256, 5)
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-6)
    assert np.all(np.abs(got) <= 1.0) and np.mean(np.abs(got) > 0.99) > 0.05  # bounded, and saturating
    with torch.no_grad():
        np.testing.assert_array_equal(policy.module(torch.from_numpy(obs)).numpy(), got)
    np.testing.assert_array_equal(policy(obs[0]), got[0])
    assert np.all(np.abs(policy(obs * 1e4)) <= 1.0)
    info = policy.info
    assert info["env_id"] == "AsvDocking-v0" and info["env_version"] == 0 and info["frames"] == 1234
    assert info["git_revision"] == "abc" and info["config"] == {"seed": 0}
    with pytest.raises(ValueError, match="shape"):
        policy(np.zeros((2, 8)))


def test_load_policy_with_symlog_inputs_matches_torchrl_actor(tmp_path):
    """With obs_symlog the actor reads symlog((obs - loc) / scale); the file says so and
    load_policy reproduces it (files without the key load as before)."""
    from agents.models import symlog

    torch.manual_seed(1)
    actor = make_actor(64, init_log_std=-1.0, symlog=True)
    head = actor.module[0].module
    loc, scale = torch.randn(9), torch.rand(9) * 5 + 0.1
    path = tmp_path / "p.pt"
    save_policy(path, head.mlp, loc, scale, env_id="AsvDocking-v0", env_config={}, train_config={},
                frames=1, git_revision="abc", symlog=True)
    policy = load_policy(path)
    assert policy.info["obs_symlog"] is True and policy.module.symlog
    obs = (np.random.default_rng(1).normal(size=(64, 9)) * 100).astype(np.float32)
    normed = (torch.from_numpy(obs) - loc) / scale
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        expected = actor(TensorDict({"observation": normed}, [64]))["action"].numpy()
        plain = head.mlp(normed).tanh().numpy()
        via_symlog = head.mlp(symlog(normed)).tanh().numpy()
    np.testing.assert_allclose(policy(obs), expected, rtol=0, atol=1e-6)
    np.testing.assert_allclose(via_symlog, expected, rtol=0, atol=1e-6)
    assert np.abs(plain - expected).max() > 1e-2  # symlog really changes the function
    assert symlog(torch.tensor([-(np.e - 1), 0.0, np.e - 1])).tolist() == pytest.approx([-1.0, 0.0, 1.0])


def test_corrupt_policy_file_is_a_clear_error(tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a torch file")
    with pytest.raises(ValueError, match="not a readable policy file"):
        load_policy(bad)


def _tiny_payload(frames: int) -> dict:
    return {"config": quick_config().to_dict(), "frames": frames, "batches": 1, "loss_state": {"w": torch.ones(3)},
            "optim_state": {}, "obs_loc": torch.zeros(9), "obs_scale": torch.ones(9), "rng": {},
            "collector_state": {}}


def test_corrupt_checkpoint_is_a_clear_error(tmp_path, capsys):
    from agents.train import main

    ckpt_lib.save_checkpoint(tmp_path, _tiny_payload(512))
    path = ckpt_lib.save_checkpoint(tmp_path, _tiny_payload(1024))
    p, sha = ckpt_lib.latest_checkpoint(tmp_path)
    assert p == path and ckpt_lib.load_checkpoint(p, sha)["frames"] == 1024
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])  # truncated, as by a crash mid-copy
    with pytest.raises(ckpt_lib.CorruptCheckpointError, match="SHA-256 differs"):
        ckpt_lib.load_checkpoint(p, sha)
    with pytest.raises(ckpt_lib.CorruptCheckpointError, match="corrupt or truncated.*ckpt_000000000512"):
        ckpt_lib.load_checkpoint(p)
    assert main(["--resume", str(tmp_path)]) == 2
    assert "corrupt" in capsys.readouterr().err


def _raw_and_shaped_rollouts(env, shaping, seed: int, steps: int = 4):
    """The same 4 steps (constant action 0.3) with and without ``shaping``, both with RewardSum."""
    raw_t = TransformedEnv(env, RewardSum())
    shaped_t = TransformedEnv(env, Compose(RewardSum(), shaping))
    check_env_specs(shaped_t)
    act = lambda td: td.set("action", torch.full((env.num_envs, 5), 0.3))  # noqa: E731
    env.set_seed(seed)
    raw = raw_t.rollout(steps, policy=act, break_when_any_done=False)
    env.set_seed(seed)
    return raw, shaped_t.rollout(steps, policy=act, break_when_any_done=False)


def test_shaping_is_potential_based_and_keeps_raw_returns(env):
    """Shaped rewards telescope to Φ(s_T) - Φ(s_0) per episode; RewardSum logs the raw return."""
    from agents.shaping import DockingShaping, ShapingParams, potential

    p = ShapingParams(offset=1.5, k_dist=0.1, k_heading=2.0, k_speed=1.0, length=20.0, k_geodesic=0.05)
    shaping = DockingShaping(p, "trondheim", 0)
    raw, shaped = _raw_and_shaped_rollouts(env, shaping, seed=5)
    obs0 = shaped["observation"][:, 0]
    obs_t = shaped["next", "observation"][:, -1]
    extra = (shaped["next", "reward"] - raw["next", "reward"]).sum(1)
    f = shaping.field
    torch.testing.assert_close(extra, potential(obs_t, p, f) - potential(obs0, p, f), rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(shaped["next", "episode_reward"], raw["next", "episode_reward"])
    # Φ is 0 at the target pose (offset metres towards open water, aligned, at rest) and < 0 elsewhere.
    p = dataclasses.replace(p, k_geodesic=0.0)
    at_target = torch.tensor([[0.0, -1.5, 0, 0, 0, 0, 0, 0, 0]])
    assert potential(at_target, p).item() == 0.0
    assert potential(torch.tensor([[0.0, -1.5, 0.5, 1.0, 0, 0, 0, 0, 0]]), p).item() < 0


def test_linger_cost_is_a_per_step_cost_on_the_distance_after_each_step(env):
    """k_linger: shaped - raw = Φ(s_T) - Φ(s_0) - Σ_t k·min(d_t, ℓ)/ℓ, d_t recomputed here from (x̃, ỹ, ψ̃)."""
    from agents.shaping import DockingShaping, ShapingParams, linger_cost, potential

    p = ShapingParams(offset=1.5, k_dist=0.1, k_linger=0.05, linger_length=300.0)
    raw, shaped = _raw_and_shaped_rollouts(env, DockingShaping(p), seed=7)
    nxt = shaped["next", "observation"].double().numpy()  # (3, 4, 9)
    d = np.hypot(nxt[..., 0] - 1.5 * np.sin(nxt[..., 2]), nxt[..., 1] + 1.5 * np.cos(nxt[..., 2]))
    linger = (0.05 * np.minimum(d, 300.0) / 300.0).sum(1)
    extra = (shaped["next", "reward"] - raw["next", "reward"]).sum(1).squeeze(-1).double()
    phi = (potential(shaped["next", "observation"][:, -1], p) - potential(shaped["observation"][:, 0], p)).squeeze(-1)
    torch.testing.assert_close(extra, phi.double() - torch.from_numpy(linger), rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(shaped["next", "episode_reward"], raw["next", "episode_reward"])
    at = lambda dist: linger_cost(torch.tensor([[0.0, -1.5 - dist, 0, 0, 0, 0, 0, 0, 0]], dtype=torch.float64), p).item()  # noqa: E731
    assert at(0.0) == 0.0 and at(150.0) == pytest.approx(0.025) and at(300.0) == at(1000.0) == pytest.approx(0.05)
    assert ShapingParams(k_linger=0.05).active
    with pytest.raises(ValueError, match="k_linger must be >= 0"):
        ShapingParams(k_linger=-0.1)
    with pytest.raises(ValueError, match="linger_length must be > 0"):
        ShapingParams(k_linger=0.1, linger_length=0.0)
    with pytest.raises(ValueError, match="k_near must be a finite number"):
        ShapingParams(k_near=float("nan"))


def test_closing_cost_uses_the_world_velocity_towards_mujocos_nearest_obstacle_point(env):
    """w from (u, v, ψ̃_o) equals R(ψ)ν · (p_o - p)/|p_o - p| with p_o from mj_geomDistance; the
    shaped reward is the potential's change minus k·max(0, w - d_o/T) after each step."""
    from agents.shaping import DockingShaping, ShapingParams, closing_cost, closing_speed, potential
    from envs.docking import AsvDockingEnv

    single = AsvDockingEnv()
    rng = np.random.default_rng(3)
    single.reset(seed=3)
    for start in single.episodes.starts[:12]:
        start = np.array(start, dtype=float)
        start[3:5] = rng.uniform(-3.0, 3.0, 2)  # u, v (m/s) in the body frame
        obs, _ = single.reset(options={"start": start})
        x, y, psi, u, v = start[:5]
        _, point = single.sim.nearest_obstacle_python([0])
        to_point = point[0] - np.array([x, y])
        velocity = np.array([math.cos(psi) * u - math.sin(psi) * v, math.sin(psi) * u + math.cos(psi) * v])
        expected = velocity @ to_point / np.linalg.norm(to_point)
        assert closing_speed(torch.from_numpy(obs).double()).item() == pytest.approx(expected, abs=1e-4)
    single.close()

    p = ShapingParams(k_dist=0.1, k_closing=0.2, closing_time=500.0)  # long: the 4 steps pay some cost
    raw, shaped = _raw_and_shaped_rollouts(env, DockingShaping(p), seed=9)
    nxt = shaped["next", "observation"].double()
    w = (nxt[..., 3] * torch.cos(nxt[..., 8]) + nxt[..., 4] * torch.sin(nxt[..., 8]))
    cost = (0.2 * (w - nxt[..., 7].clamp(min=0) / 500.0).clamp(min=0)).sum(1)
    assert (cost > 1e-3).any()
    extra = (shaped["next", "reward"] - raw["next", "reward"]).sum(1).squeeze(-1).double()
    phi = (potential(shaped["next", "observation"][:, -1], p) - potential(shaped["observation"][:, 0], p)).squeeze(-1)
    torch.testing.assert_close(extra, phi.double() - cost, rtol=1e-4, atol=1e-4)
    p = dataclasses.replace(p, closing_time=5.0)
    at = lambda w, d_o: closing_cost(torch.tensor([[0, 0, 0, w, 0, 0, 0, d_o, 0.0]]), p).item()  # noqa: E731
    assert at(3.0, 10.0) == pytest.approx(0.2) and at(1.9, 10.0) == 0.0 and at(-3.0, 1.0) == 0.0
    assert ShapingParams(k_closing=0.1).active
    with pytest.raises(ValueError, match="k_closing must be >= 0"):
        ShapingParams(k_closing=-0.1)
    with pytest.raises(ValueError, match="closing_time must be > 0"):
        ShapingParams(k_closing=0.1, closing_time=0.0)


def test_near_field_potential_term():
    """k_near adds -k_near·ℓ·(1 - exp(-d/ℓ)): slope k_near at the berth, the same total for far points."""
    from agents.shaping import ShapingParams, potential

    p = ShapingParams(k_near=0.4, near_length=15.0)
    at = lambda d: potential(torch.tensor([[0.0, -float(d), 0, 0, 0, 0, 0, 0, 0]], dtype=torch.float64), p).item()  # noqa: E731
    assert at(0.0) == 0.0
    assert (at(0.0) - at(0.1)) / 0.1 == pytest.approx(0.4, rel=1e-2)
    assert at(1e4) == pytest.approx(-0.4 * 15.0)
    assert at(40.0) - at(41.0) < 0.1 * (at(0.0) - at(1.0))  # fades beyond ℓ_near
    assert ShapingParams(k_near=0.4).active and not ShapingParams().active
    q = ShapingParams(k_obstacle=2.0, obstacle_length=5.0)
    wall = lambda d_o: potential(torch.tensor([[0.0, -50.0, 0, 0, 0, 0, 0, d_o, 0]], dtype=torch.float64), q).item()  # noqa: E731
    assert wall(0.0) == pytest.approx(-2.0) and wall(-1.0) == wall(0.0)  # penetration counts as contact
    assert wall(7.2) == pytest.approx(-2.0 * np.exp(-7.2 / 5.0)) and wall(1000.0) == pytest.approx(0.0, abs=1e-12)


def test_compiled_potential_is_the_tensor_formula():
    """agents.shaping.potential (one compiled loop in float64) against the tensor formula
    potential_torch: to 1e-12 in float64, and in float32 closer to the float64 values than the
    float32 tensor formula is, with every term of the recipe on, the geodesic pull read off
    and beyond the grid's edge, and penetration (d_o < 0)."""
    from agents.shaping import potential, potential_torch

    p = TrainConfig().env.shaping
    assert p.k_geodesic and p.k_near and p.k_obstacle and p.k_heading and p.k_speed
    field = p.field("trondheim", 0)
    g = torch.Generator().manual_seed(0)
    obs = torch.randn(4096, 9, generator=g, dtype=torch.float64) * torch.tensor(
        [300, 300, 2, 3, 1, 0.2, 1, 50, 2], dtype=torch.float64)
    obs[:8, :2] = torch.tensor([[1e4, 0], [-1e4, 0], [0, 1e4], [0, -1e4], [1e4, 1e4], [0, 0], [3, -12], [-3, 12]])
    exact = potential_torch(obs, p, field)
    got = potential(obs, p, field)
    assert got.dtype == torch.float64 and got.shape == (4096, 1)
    torch.testing.assert_close(got, exact, rtol=1e-12, atol=1e-10)
    o32 = obs.float()
    exact32 = potential_torch(o32.double(), p, field)  # the float32 inputs' exact values
    fast, tensor = potential(o32, p, field), potential_torch(o32, p, field)
    assert fast.dtype == torch.float32
    assert (fast.double() - exact32).abs().max() <= (tensor.double() - exact32).abs().max()
    torch.testing.assert_close(fast.double(), exact32, rtol=2e-7, atol=1e-5)
    assert potential(o32.reshape(64, 64, 9), p, field).shape == (64, 64, 1)
    with pytest.raises(ValueError, match="geodesic field"):
        potential(o32, p)


def test_start_distances_keep_a_share_of_near_starts():
    from agents.config import TrainConfig
    from agents.curriculum import curriculum_distance, start_distances

    cfg = TrainConfig()
    cfg.env.num_envs, cfg.env.near_start_fraction, cfg.env.near_start_distance = 8, 0.25, 60.0
    late = start_distances(cfg, 10 * cfg.env.curriculum_frames)
    assert late.tolist() == [60.0, 60.0] + [400.0] * 6
    early = start_distances(cfg, 0)
    assert early.tolist() == [60.0] * 2 + [curriculum_distance(cfg, 0)] * 6 == [60.0] * 2 + [80.0] * 6
    cfg.env.near_start_fraction = 0.0
    assert (start_distances(cfg, 0) == 80.0).all()
    cfg.env.near_start_fraction = 1.5
    with pytest.raises(ValueError, match="near_start_fraction"):
        cfg.validate()


def test_draw_starts_rule_and_evaluator_outcomes():
    """Start k is the single env's reset(seed + k); the evaluator records each vessel's first outcome."""
    from agents.outcome_rates import Evaluator, draw_starts

    starts = draw_starts("AsvDocking-v0", 5, 77, chunk=3, kwargs={"max_episode_steps": 6})
    single = gym.make("envs:AsvDocking-v0", max_episode_steps=6)
    for k in range(5):
        _, info = single.reset(seed=77 + k)
        np.testing.assert_array_equal(starts[k], info["start"])
    single.close()
    ev = Evaluator("AsvDocking-v0", starts, kwargs={"max_episode_steps": 6}, batch=5)
    res = ev.run(lambda obs: np.zeros((len(obs), 5), dtype=np.float32))
    ev.close()
    assert res["episodes"] == 5 and res["lengths"] == [6] * 5 and res["outcomes"] == ["timeout"] * 5
    assert res["timeout_rate"] == 1.0 and res["success_rate"] == 0.0
    # The recorded last observation is the single env's after its 6th (and last) step.
    single = gym.make("envs:AsvDocking-v0", max_episode_steps=6)
    for k in (0, 4):
        single.reset(seed=77 + k)
        for _ in range(6):
            last, *_ = single.step(np.zeros(5, dtype=np.float32))
        np.testing.assert_allclose(res["final_observations"][k], last, atol=2e-4)
    single.close()


def test_start_regions_and_region_table():
    """Starts behind Pir 1 / Pir 2 (straight line to the berth through the pier) vs open water."""
    from agents.outcome_rates import region_table, start_regions

    starts = np.array([[300.0, 50.0], [-350.0, 50.0], [0.0, 200.0], [300.0, 150.0], [300.0, 200.0], [-100.0, 60.0]])
    regions = start_regions(np.hstack([starts, np.zeros((6, 4))]))
    assert regions.tolist() == ["slip pir2", "slip pir1", "open water", "slip pir2", "open water", "open water"]
    outcomes = ["crashed", "timeout", "docked", "docked", "docked", "timeout"]
    final = np.zeros((6, 9))
    final[1, :2], final[5, :2] = (200.0, 0.0), (3.0, 4.0)  # one timeout far away, one 5 m from the berth
    rows = {r["region"]: r for r in region_table(np.hstack([starts, np.zeros((6, 4))]), outcomes, final)}
    assert rows["open water"] == {"region": "open water", "starts": 3, "docked": 2 / 3, "crashed": 0.0,
                                  "timeout": 1 / 3}
    assert rows["slip pir2"]["starts"] == 2 and rows["slip pir2"]["crashed"] == 0.5
    near = rows["timeouts ending < 30 m from the berth"]
    assert near["starts"] == 1
    assert near["median_rest"] == {"x_tilde_m": 3.0, "y_tilde_m": 4.0, "abs_psi_tilde_deg": 0.0, "speed_m_s": 0.0}
    from agents.outcome_rates import resting_actions

    seen = []

    def policy(obs):
        seen.append(obs.copy())
        return np.tile([0.5, -0.25, 0.0, 1.0, -1.0], (len(obs), 1))
    acts = resting_actions(policy, outcomes, final)
    assert len(seen[0]) == 1 and seen[0][0, 0] == 3.0  # asked only at the near timeout's last observation
    assert acts == {"f1": 0.5, "f2": 0.25, "f3": 0.0, "alpha1": 1.0, "alpha2": 1.0}
    assert resting_actions(policy, ["docked"] * 6, final) is None


def test_config_file_then_overrides(tmp_path):
    from agents.train import resolve_config

    f = tmp_path / "c.json"
    f.write_text(json.dumps({"optim": {"lr": 1e-4}, "env": {"num_envs": 16}, "seed": 3}))
    c = resolve_config(False, str(f), ["seed=4"])
    assert c.optim.lr == 1e-4 and c.env.num_envs == 16 and c.seed == 4 and c.optim.epochs == TrainConfig().optim.epochs
    f.write_text(json.dumps({"optim": {"lr_typo": 1}}))
    with pytest.raises(ValueError, match="lr_typo"):
        resolve_config(False, str(f))


def test_berth_starts_reverse_curriculum():
    """Berth-start vessels start at rest within the radius and heading spread, clear of the
    quay; the others draw from the env's sampler; the same seed gives the same starts."""
    import math

    from agents.config import TrainConfig
    from agents.torchrl_env import AsvDockingTorchEnv
    from agents.curriculum import berth_start_schedule

    cfg = TrainConfig()
    cfg.env.num_envs, cfg.env.near_start_fraction = 4, 0.5
    mask, radius, spread = berth_start_schedule(cfg, 0)
    assert mask.tolist() == [True, True, False, False] and radius == 15.0 and spread == pytest.approx(math.radians(30))
    assert berth_start_schedule(cfg, 10**9)[1:] == (60.0, pytest.approx(math.pi))
    env = AsvDockingTorchEnv(4)
    env.set_berth_starts(mask, radius, spread)
    firsts = []
    for rep in range(2):
        env.set_seed(3)
        td = env.reset()
        starts = env.vec.starts.copy()
        firsts.append(starts)
        for _ in range(3):
            d = np.hypot(starts[:2, 0], starts[:2, 1])
            assert np.all((d >= 4.0) & (d <= 15.0)) and np.all(np.abs(starts[:2, 2]) <= spread)
            assert np.all(starts[:2, 3:] == 0.0)
            assert np.all(np.hypot(starts[2:, 0], starts[2:, 1]) >= 30.0)  # the env's own sampler
            assert np.all(td["observation"][:2, 7].numpy() > 2.0)  # d_o: clear of the quay
            td = env.reset()
            starts = env.vec.starts.copy()
    np.testing.assert_array_equal(firsts[0], firsts[1])
    with pytest.raises(ValueError, match="radius"):
        env.set_berth_starts(mask, 3.0, 0.1)
    env.close()


def test_log_std_cap_schedule_bounds_the_exploration_noise():
    from agents.config import TrainConfig
    from agents.models import GaussianHead
    from agents.curriculum import log_std_cap

    cfg = TrainConfig()
    assert log_std_cap(cfg, 10**7) == 2.0  # off by default: the std is learned freely
    cfg.loss.std_anneal_start, cfg.loss.std_anneal_frames, cfg.loss.final_log_std = 1000, 2000, -2.0
    assert log_std_cap(cfg, 0) == log_std_cap(cfg, 1000) == cfg.loss.init_log_std == -1.0
    assert log_std_cap(cfg, 2000) == pytest.approx(-1.5) and log_std_cap(cfg, 10**6) == -2.0
    head = GaussianHead(8, init_log_std=-0.5)
    head.max_log_std = log_std_cap(cfg, 2000)
    _, scale = head(torch.zeros(3, 9))
    assert torch.allclose(scale, torch.full_like(scale, float(np.exp(-1.5))))
    cfg.loss.final_log_std = -9.0
    with pytest.raises(ValueError, match="final_log_std"):
        cfg.validate()


def test_learning_rate_anneals_linearly_to_zero():
    from agents.config import TrainConfig
    from agents.curriculum import learning_rate

    cfg = TrainConfig()
    total = cfg.collector.total_frames
    assert learning_rate(cfg, 0) == cfg.optim.lr and learning_rate(cfg, total) == 0.0
    assert learning_rate(cfg, total // 2) == pytest.approx(cfg.optim.lr / 2) and learning_rate(cfg, 2 * total) == 0.0
    cfg.optim.anneal_lr = False
    assert learning_rate(cfg, total // 2) == cfg.optim.lr


def test_resume_takes_only_length_logging_and_std_schedule_overrides():
    from agents.train import RESUME_OVERRIDES, resume_config

    saved = quick_config().to_dict()
    assert resume_config(saved, []) == quick_config()
    assert resume_config(saved, ["collector.total_frames=4096"]).collector.total_frames == 4096
    assert "collector.total_frames" in RESUME_OVERRIDES and "optim.lr" not in RESUME_OVERRIDES
    with pytest.raises(SystemExit, match="on --resume only"):
        resume_config(saved, ["optim.lr=1e-4"])


def test_names_other_packages_import_from_agents_train():
    """bench.bench_ppo and dockbench train import these from agents.train."""
    from agents import device, train, trainer

    assert train.Trainer is trainer.Trainer and callable(train.main)
    assert train.cpu_bf16_capabilities is device.cpu_bf16_capabilities
    assert train.resolve_autocast_bf16 is device.resolve_autocast_bf16


def test_state_dependent_std_starts_flat_learns_per_state_and_leaves_the_mean_alone(tmp_path):
    """loss.state_std: σ comes from a layer on the last hidden layer. It starts at
    exp(init_log_std) in every state with the same μ as the plain head, PPO's gradient then
    makes it differ between states, and the policy file (μ only) still matches the actor."""
    from agents.models import GaussianHead

    torch.manual_seed(3)
    plain, head = GaussianHead(32, init_log_std=-1.0), GaussianHead(32, init_log_std=-1.0, state_std=True)
    head.mlp.load_state_dict(plain.mlp.state_dict())
    obs = torch.randn(64, 9) * 3
    loc, scale = head(obs)
    np.testing.assert_array_equal(loc.detach().numpy(), plain(obs)[0].detach().numpy())
    np.testing.assert_allclose(scale.detach().numpy(), np.exp(-1.0), rtol=1e-6)
    # Hand-computed μ and log σ from the layers' weights.
    h = torch.relu(head.mlp[2](torch.relu(head.mlp[0](obs))))
    with torch.no_grad():
        head.log_std_layer.weight.normal_(0.0, 0.1)
        np.testing.assert_allclose(head(obs)[1].numpy(),
                                   (h @ head.log_std_layer.weight.T + head.log_std_layer.bias).exp().numpy(), rtol=1e-5)
        head.log_std_layer.weight.zero_()
    # Log-likelihood ascent on samples that are wide for some states and narrow for others.
    wide = obs[:, 0] > 0
    target = torch.where(wide[:, None], torch.randn(64, 5), 0.01 * torch.randn(64, 5))
    opt = torch.optim.Adam([head.log_std_layer.weight, head.log_std_layer.bias], lr=0.05)
    for _ in range(200):
        mu, s = head(obs)
        nll = (((target - mu.detach()) / s) ** 2 / 2 + s.log()).mean()
        opt.zero_grad()
        nll.backward()
        opt.step()
    _, s = head(obs)
    assert s[wide].mean() > 3 * s[~wide].mean()
    # The policy file holds μ's MLP alone: load_policy still equals the actor's tanh(μ).
    actor = make_actor(32, init_log_std=-1.0, state_std=True)
    actor.module[0].module.load_state_dict(head.state_dict())
    path = tmp_path / "p.pt"
    save_policy(path, head.mlp, torch.zeros(9), torch.ones(9), env_id="AsvDocking-v0", env_config={},
                train_config={}, frames=1, git_revision="abc")
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        expected = actor(TensorDict({"observation": obs}, [64]))["action"].numpy()
    np.testing.assert_allclose(load_policy(path)(obs.numpy()), expected, rtol=0, atol=1e-6)


def test_failure_replay_restarts_from_failed_starts():
    """Replay vessels restart from starts of episodes that failed on the recording vessels."""
    from agents.torchrl_env import AsvDockingTorchEnv

    env = AsvDockingTorchEnv(4, kwargs={"max_episode_steps": 3})
    env.set_replay_starts(np.array([False, False, True, True]), capacity=8,
                          record=np.array([True, True, False, False]))
    env.set_seed(0)
    td = env.reset()
    assert len(env.replay_state()) == 0
    first = env.vec.starts.copy()
    for _ in range(3):  # every episode times out after 3 steps
        td = env.step(td.set("action", torch.zeros(4, 5)))["next"]
    assert td["done"].all()
    buf = env.replay_state()
    np.testing.assert_array_equal(buf, first[:2])  # only the recording vessels' failed starts
    td = env.reset(td.set("_reset", td["done"].clone()))
    now = env.vec.starts
    for i in (2, 3):
        assert any(np.array_equal(now[i], b) for b in buf)
    assert not any(np.array_equal(now[0], b) for b in buf)  # vessel 0 drew a fresh start
    env.set_replay_state(np.zeros((0, 6)))
    assert env.replay_state().shape == (0, 6)
    with pytest.raises(ValueError, match="capacity"):
        env.set_replay_starts(np.ones(4, bool), capacity=0)
    env.close()


def test_thrust_linear_action_map():
    """z ↦ env action: f1, f2 linear in thrust over [-70, 100] kN (zero-mean noise in z is
    zero-mean thrust), the rest untouched; the policy file and the training transform apply it."""
    from envs import vessel
    from agents.models import DeterministicPolicy, map_action, thrust_linear
    from agents.torchrl_env import ActionMap

    z = torch.tensor([[-1.0, 1.0, 0.3, -0.4, 0.9], [0.0, -15 / 85, -1.0, 1.0, 0.0]], dtype=torch.float64)
    a = thrust_linear(z)
    expected = 15.0 + 85.0 * z[:, :2].numpy()  # kN
    np.testing.assert_allclose(vessel.action_to_command(a.numpy())[:, :2] / 1e3, expected, atol=1e-9)
    np.testing.assert_allclose(a[:, :2].numpy(), np.where(expected >= 0, expected / 100, expected / 70))
    assert torch.equal(a[:, 2:], z[:, 2:]) and torch.equal(map_action(z, "env"), z)
    eps = torch.randn(200_000, 5, dtype=torch.float64) * 0.3
    mean_thrust = 15.0 + 85.0 * eps[:, 0].mean()  # the map is linear in thrust: noise averages out
    assert abs(float(mean_thrust) - 15.0) < 0.5
    with pytest.raises(ValueError, match="action_map"):
        map_action(z, "cubic")
    td = TensorDict({"action": z.float()}, [2])
    np.testing.assert_allclose(ActionMap("thrust_linear").inv(td)["action"].numpy(), a.numpy(), atol=1e-6)
    mlp = torch.nn.Linear(9, 5)
    pol = DeterministicPolicy(mlp, torch.zeros(9), torch.ones(9), action_map="thrust_linear")
    x = torch.randn(4, 9)
    with torch.no_grad():
        np.testing.assert_allclose(pol(x).numpy(), thrust_linear(mlp(x).tanh()).numpy(), atol=1e-6)


def test_training_box_curriculum_ends_episodes_as_docked():
    """Inside the training box a running vessel is docked (+r_docked, terminated); outside it, or with
    the box off, the env's own outcome stands; the schedule shrinks to the env's box, then stops."""
    from agents.torchrl_env import AsvDockingTorchEnv
    from agents.curriculum import training_box

    env = AsvDockingTorchEnv(2)
    starts = [[-8.0, 0.0, 0.05, 0.3, 0.0, 0.0], [-100.0, 60.0, 0.0, 0.0, 0.0, 0.0]]
    out = {}
    for box in (None, (12.0, math.radians(30.0), 1.0)):
        env.set_training_box(box)
        env.reset()
        env.vec.reset(options={"starts": starts})
        td = env.step(TensorDict({"action": torch.zeros(2, 5)}, batch_size=[2]))["next"]
        out[box is None] = td
    off, on = out[True], out[False]
    assert off["outcome"].tolist() == [[0], [0]] and not off["done"].any()
    assert on["outcome"].tolist() == [[1], [0]] and on["terminated"].tolist() == [[True], [False]]
    assert on["done"].tolist() == [[True], [False]]
    torch.testing.assert_close(on["reward"] - off["reward"], torch.tensor([[50.0], [0.0]]))
    with pytest.raises(ValueError, match="must contain the env's"):
        env.set_training_box((2.0, 1.0, 1.0))
    cfg = TrainConfig()
    cfg.env.box_curriculum_frames = 1000
    assert training_box(cfg, 0) == pytest.approx((12.0, math.radians(30.0), 1.0))
    assert training_box(cfg, 500) == pytest.approx((7.5, math.radians(20.0), 0.75))
    assert training_box(cfg, 1000) is None and training_box(TrainConfig(), 0) is None
    cfg.env.box_position0 = 1.0
    with pytest.raises(ValueError, match="env.box_position0"):
        cfg.validate()


def test_tighter_training_box_docks_only_inside_it():
    """env.train_box_*: the training env docks a vessel 2 m off the berth only if the box is ≥ 2 m;
    env.task (what evaluation uses) is left as it was, and boxes larger than the env's are refused."""
    from agents.config import training_task
    from agents.torchrl_env import AsvDockingTorchEnv

    cfg = TrainConfig()
    cfg.env.train_box_position, cfg.env.train_dwell_steps = 1.5, 0
    tight = training_task(cfg.env)
    assert tight == {**cfg.env.task.overrides(), "position_tolerance": 1.5}
    cfg.env.train_box_position = 0.0
    assert training_task(cfg.env) == cfg.env.task.overrides()
    cfg.env.train_box_position = 1.5
    starts = [[-2.0, 0.0, 0.0, 0.0, 0.0, 0.0], [-1.0, 0.0, 0.0, 0.0, 0.0, 0.0]]
    outcomes = {}
    for name, task in (("env", cfg.env.task.overrides()), ("train", tight)):
        env = AsvDockingTorchEnv(2, task=task)
        env.reset()
        env.vec.reset(options={"starts": starts})
        outcomes[name] = env.step(TensorDict({"action": torch.zeros(2, 5)}, batch_size=[2]))["next", "outcome"]
        env.close()
    assert outcomes["env"].tolist() == [[1], [1]]  # both inside the env's 3 m box
    assert outcomes["train"].tolist() == [[0], [1]]  # 2 m is outside the 1.5 m training box
    cfg.validate()
    for bad in (3.5, -0.1):
        c = TrainConfig()
        c.env.train_box_position = bad
        with pytest.raises(ValueError, match="env.train_box_position.*at most the env's"):
            c.validate()


def test_dwell_docking_needs_consecutive_steps_in_the_box():
    """env.train_dwell_steps = 3: a vessel at rest 1 m off the berth docks on its 3rd step (+r_docked
    then, not before); one 8 m off never docks; the env's own box no longer ends episodes."""
    from agents.config import training_dwell_box, training_task
    from agents.torchrl_env import AsvDockingTorchEnv

    cfg = TrainConfig()
    cfg.env.train_dwell_steps, cfg.env.train_box_position = 3, 0.0  # the env's 3 m box
    task = training_task(cfg.env)
    assert task["position_tolerance"] == 1e-6
    assert training_dwell_box(cfg.env) == pytest.approx((3.0, math.radians(10.0), 0.5))
    env = AsvDockingTorchEnv(2, task=task)
    env.set_dwell(3, training_dwell_box(cfg.env))
    env.reset()
    env.vec.reset(options={"starts": [[-1.0, 0.0, 0.0, 0.0, 0.0, 0.0], [-8.0, 0.0, 0.0, 0.0, 0.0, 0.0]]})
    steps = [env.step(TensorDict({"action": torch.zeros(2, 5)}, batch_size=[2]))["next"] for _ in range(3)]
    env.close()
    assert [td["outcome"].tolist() for td in steps] == [[[0], [0]], [[0], [0]], [[1], [0]]]
    assert [td["terminated"].tolist() for td in steps] == [[[False], [False]]] * 2 + [[[True], [False]]]
    # the +50 comes on the step that completes the dwell, on top of that step's env reward
    assert steps[2]["reward"][0].item() - steps[1]["reward"][0].item() == pytest.approx(50.0, abs=0.5)
    with pytest.raises(ValueError, match="dwell steps must be >= 0"):
        env.set_dwell(-1, (3.0, 0.1, 0.5))
    cfg.env.train_dwell_steps = -2
    with pytest.raises(ValueError, match="env.train_dwell_steps"):
        cfg.validate()


def test_slip_starts_lie_behind_the_piers():
    """Slip starts: beside Pir 1 / Pir 2 on their far side from the berth and below their tips, with the
    env's clearance and start-velocity ranges; the straight line to the berth crosses the pier."""
    from agents.torchrl_env import AsvDockingTorchEnv, slip_regions

    env = AsvDockingTorchEnv(6)
    harbour = env.vec.chunks[0].sim.harbour
    regions = slip_regions(harbour)
    assert regions == [(-450.0, -12.0, -290.0, 114.5), (240.0, -12.0, 400.0, 124.5)]
    env.set_slip_starts(np.array([False, True, True, True, True, False]))
    env.set_seed(3)
    env.reset()
    starts = env.vec.starts
    cfg = env.vec.config
    for i in range(1, 5):
        x, y, psi, u, v, r = starts[i]
        assert any(x0 <= x <= x1 and y0 <= y <= y1 for x0, y0, x1, y1 in regions)
        assert harbour.footprint_clear(x, y, psi, clearance=cfg.start_clearance)
        assert 0 <= u <= cfg.max_start_surge and abs(v) <= cfg.max_start_sway and abs(r) <= cfg.max_start_yaw_rate
        line = np.linspace([x, y], [0.0, 0.0], 200)
        assert (harbour.signed_distance(line) < 0).any()  # through a pier
    plain = AsvDockingTorchEnv(6)
    plain.set_seed(3)
    plain.reset()
    np.testing.assert_array_equal(plain.vec.starts[[0, 5]], starts[[0, 5]])  # the others: the env's own sampler
    with pytest.raises(ValueError, match="bool mask of shape"):
        env.set_slip_starts(np.ones(3, dtype=bool))


def test_training_on_a_held_out_id_is_refused():
    import envs

    assert envs.HELD_OUT
    for env_id in envs.HELD_OUT:
        with pytest.raises(ValueError, match="held out"):
            TrainConfig().override([f"env.env_id={env_id}"]).validate()
    assert TrainConfig().override(["env.env_id=AsvDockingWeather-v0"]).validate().env.env_id == "AsvDockingWeather-v0"


def test_training_in_a_held_out_harbour_through_kwargs_is_refused():
    with pytest.raises(ValueError, match="env.kwargs.harbour.*held out"):
        TrainConfig().override(["env.kwargs.harbour=vagen"]).validate()
    assert TrainConfig().override(["env.kwargs.harbour=trondheim"]).validate().env.kwargs.harbour == "trondheim"
