"""The trainer's LeanCollector against TorchRL's Collector: the same batches, bit for bit."""

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import pytest  # noqa: E402
import torch  # noqa: E402

from agents import trainer as trainer_lib  # noqa: E402
from agents.collect import NEXT_KEYS, ROOT_KEYS, LeanCollector  # noqa: E402
from agents.config import quick_config  # noqa: E402
from agents.curriculum import apply_start_schedule  # noqa: E402

BATCHES = 5  # 5 x 64 steps per vessel: past the quick config's 200-step episodes, so resets happen


def _batches(cfg, tmp_path, oracle: bool):
    if oracle:  # TorchRL's own Collector over the same env and actor, on the compiled-kernel physics
        cfg = cfg.override(["collector.impl=torchrl", "collector.env_physics=kernel"])
    tr = trainer_lib.Trainer(cfg, tmp_path / ("oracle" if oracle else "lean"))
    assert type(tr.collector).__name__ == ("Collector" if oracle else "LeanCollector")
    out = []
    it = iter(tr.collector)
    for k in range(BATCHES):
        # the schedules the run loop applies between batches (near, replay and slip starts)
        apply_start_schedule(cfg, tr.base_env, k * cfg.collector.frames_per_batch, tr.head)
        out.append(next(it))
        with torch.no_grad():  # another policy for the next batch, as after an update
            for p in tr.actor.parameters():
                p.mul_(1.0 + 0.02 * (k + 1))
    tr.close()
    return out


@pytest.mark.parametrize("overrides", [[], ["env.action_map=env"]], ids=["recipe", "env-action-map"])
def test_lean_batches_equal_torchrl_collector(tmp_path, overrides):
    cfg = quick_config().override(["optim.threads=1", "logging.tensorboard=false", *overrides])
    want = _batches(cfg, tmp_path, oracle=True)
    got = _batches(cfg, tmp_path, oracle=False)
    keys = list(ROOT_KEYS) + [("next", k) for k in NEXT_KEYS]
    resets = 0
    for b, (w, g) in enumerate(zip(want, got)):
        assert g.batch_size == w.batch_size == torch.Size([cfg.env.num_envs, 64])
        for k in keys:
            assert g.get(k).dtype == w.get(k).dtype, (b, k)
            assert torch.equal(g.get(k), w.get(k)), (b, k)
        resets += int(w.get(("next", "done")).sum())
    assert resets >= cfg.env.num_envs  # every vessel's episode ended at least once: the reset path ran


def test_refuses_a_stack_it_does_not_reproduce(tmp_path):
    from torchrl.envs import Compose, RewardSum, TransformedEnv

    tr = trainer_lib.Trainer(quick_config().override(["optim.threads=1", "logging.tensorboard=false"]),
                             tmp_path / "run")
    env = TransformedEnv(tr.base_env, Compose(RewardSum()))
    with pytest.raises(ValueError, match="LeanCollector reproduces"):
        LeanCollector(env, tr.actor, 512)
    with pytest.raises(ValueError, match="positive multiple of the 8 vessels"):
        LeanCollector(tr.env, tr.actor, 500)
    tr.close()
