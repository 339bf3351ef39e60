"""bench.bench_learner's baseline loop: ClipPPOLoss over TensorDict minibatches trains what
``Trainer.optimise`` with the flat objective trains, from the same state and minibatch order."""

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import copy  # noqa: E402

import pytest  # noqa: E402
import torch  # noqa: E402

from agents.config import quick_config  # noqa: E402
from agents.trainer import Trainer  # noqa: E402
from bench.bench_learner import TERMS, clipppoloss_optimise  # noqa: E402


def test_both_learners_take_the_same_steps(tmp_path):
    from torchrl.objectives import ClipPPOLoss

    cfg = quick_config()
    cfg.optim.threads, cfg.logging.tensorboard = 1, False
    trainer = Trainer(cfg, tmp_path)
    try:
        batch = next(iter(trainer.collector))
        c = cfg.loss
        reference = ClipPPOLoss(trainer.actor, trainer.critic, clip_epsilon=c.clip_epsilon, entropy_bonus=False,
                                critic_coeff=c.critic_coeff, loss_critic_type=c.loss_critic_type,
                                normalize_advantage=c.normalize_advantage, functional=False)
        start = copy.deepcopy((trainer.loss.state_dict(), trainer.optim.state_dict()))
        got, weights = {}, {}
        for name in ("flat", "torchrl"):
            trainer.loss.load_state_dict(start[0])
            trainer.optim.load_state_dict(start[1])
            torch.manual_seed(7)
            b = batch.clone()
            got[name] = trainer.optimise(b) if name == "flat" else clipppoloss_optimise(trainer, reference, b)
            weights[name] = [p.detach().clone() for p in trainer.loss.parameters()]
    finally:
        trainer.close()
    moved = max(float((w - s).abs().max()) for w, s in zip(weights["flat"], start[0].values()))
    assert moved > 1e-5  # the learners did train
    for k in TERMS:
        assert got["flat"][k] == pytest.approx(got["torchrl"][k], rel=1e-4, abs=1e-6), k
    for a, b in zip(weights["flat"], weights["torchrl"]):
        assert float((a - b).abs().max()) <= 1e-5 * max(1.0, float(b.abs().max()))
