"""Training on a mix of variants (domain randomisation): the env, the shaping, the start
groups and the evaluation all follow each vessel's variant."""

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import json  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402

from agents import curriculum, train, trainer as trainer_lib  # noqa: E402
from agents.config import quick_config, training_ids  # noqa: E402
from agents.shaping import potential  # noqa: E402

MIX = ["env.mix=[\"AsvDocking-v0\",\"AsvDockingPir1Slip-v0\"]", "env.num_envs=32",
       "collector.frames_per_batch=1024", "optim.threads=1", "logging.tensorboard=false"]


def test_levels_expand_to_their_training_ids():
    import envs

    cfg = quick_config().override(["env.mix=[\"hard\"]", "env.num_envs=48", "collector.frames_per_batch=960"])
    assert training_ids(cfg.env) == [i for i in envs.LEVELS["hard"] if i not in envs.HELD_OUT]
    assert len(training_ids(cfg.env)) == 3
    with pytest.raises(ValueError, match="a multiple of 16 x 3"):
        quick_config().override(["env.mix=[\"hard\"]", "env.num_envs=32"]).validate()
    with pytest.raises(ValueError, match="each id once"):
        quick_config().override(["env.mix=[\"easy\",\"AsvDocking-v0\"]", "env.num_envs=64"]).validate()


def test_start_groups_are_split_within_every_model():
    cfg = quick_config().override(MIX)
    for group in ("near", "replay", "slip"):
        mask = curriculum._group_mask(cfg, group)
        assert mask.shape == (32,)
        assert np.array_equal(mask[:16], mask[16:]) and mask[:16].any()  # each model (variant) its share
    near, replay, slip = (curriculum._group_mask(cfg, g) for g in ("near", "replay", "slip"))
    assert not (near & replay).any() and not (near & slip).any() and not (replay & slip).any()
    # without a mix the groups stay contiguous over all vessels, as the recipe trained
    plain = quick_config()
    assert curriculum._group_mask(plain, "near").tolist() == [True, True] + [False] * 6


def test_mixed_training_run(tmp_path):
    run = tmp_path / "run"
    assert train.main(["--quick", "--out", str(run), *MIX]) == 0
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["env"]["mix"] == ["AsvDocking-v0", "AsvDockingPir1Slip-v0"]
    ev = json.loads((run / "eval_starts.json").read_text())
    assert ev["mix"] == cfg["env"]["mix"] and sorted(ev["starts"]) == sorted(cfg["env"]["mix"])
    assert all(len(s) == 2 for s in ev["starts"].values())  # quick config's 4 episodes, split evenly
    ckpt = torch.load(sorted((run / "checkpoints").glob("ckpt_*.pt"))[-1], weights_only=False)
    assert set(ckpt["history"][-1]["per_id"]) == set(cfg["env"]["mix"])


def test_shaping_uses_each_vessels_berth(tmp_path):
    tr = trainer_lib.Trainer(quick_config().override(MIX), tmp_path / "run")
    shaping = [t for t in tr.env.transform if type(t).__name__ == "DockingShaping"][0]
    vec = tr.base_env.vec
    assert vec.vessel_harbour(0).berth.name != vec.vessel_harbour(16).berth.name
    obs = torch.from_numpy(vec.reset(seed=3)[0])
    got = shaping.potential(obs)
    fields = {b: shaping.params.field(*b) for b in {(h.name, h.berth_index) for h in map(vec.vessel_harbour, range(32))}}
    for i in (0, 5, 16, 31):
        h = vec.vessel_harbour(i)
        want = potential(obs[i:i + 1], shaping.params, fields[(h.name, h.berth_index)])
        assert torch.equal(got[i:i + 1], want), i
    # the two berths' fields really differ for the same observation
    one = obs[:1]
    a, b = (potential(one, shaping.params, f) for f in fields.values())
    assert not torch.equal(a, b)
    tr.close()
