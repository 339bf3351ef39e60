"""PPO learner benchmark: the trainer's flat objective (``agents.clip_ppo``) against TorchRL's
``ClipPPOLoss`` on the same batch, the same weights and the same minibatch order.

One batch of the default recipe is collected once. Each round then runs both learners from
the same network and Adam state, in turn: ``Trainer.optimise`` (GAE, then ``optim.epochs``
passes of minibatches through ``ClipPPOObjective``) and the same loop with ``ClipPPOLoss``
over TensorDict minibatches, as the trainer ran before. The ratio is paired by round, so a
slow spell of a shared machine moves both sides. Both learners train the same networks to
round-off: the mean loss terms of each round are compared too.

    python -m bench.bench_learner [--rounds N] [--seed S] [--out DIR]

Writes ``bench_learner.{json,md}`` (default ``results/ppo/``) with the command, seed, git
revision and CPU.
"""

from __future__ import annotations

from common.threads import learner_wait, passive_wait

learner_wait()  # as dockbench train: both before torch is imported
passive_wait()

import argparse  # noqa: E402
import copy  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import torch  # noqa: E402

from common.paths import output  # noqa: E402

TERMS = ("loss_objective", "loss_critic", "clip_fraction", "kl_approx")


def clipppoloss_optimise(trainer, loss, batch) -> dict:
    """``Trainer.optimise``'s loop with TorchRL's ClipPPOLoss over TensorDict minibatches:
    the five keys it reads, gathered by TensorDict indexing; the same randperm draws,
    gradient clipping and Adam steps. The mean loss terms."""
    from agents.curriculum import learning_rate
    from agents.device import learner_threads

    cfg = trainer.cfg
    with learner_threads(cfg):
        for group in trainer.optim.param_groups:
            group["lr"] = learning_rate(cfg, trainer.frames)
        with torch.no_grad():
            trainer.gae(batch)
        keys = loss.tensor_keys
        data = batch.select("observation", keys.action, keys.sample_log_prob, keys.advantage,
                            keys.value_target).reshape(-1)
        n, sums, steps = data.shape[0], dict.fromkeys(TERMS, 0.0), 0
        for _ in range(cfg.optim.epochs):
            for idx in torch.randperm(n).split(cfg.optim.minibatch_size):
                with torch.autocast("cpu", dtype=torch.bfloat16, enabled=trainer.autocast_bf16):
                    out = loss(data[idx])
                total = out["loss_objective"] + out["loss_critic"]
                trainer.optim.zero_grad(set_to_none=True)
                total.backward()
                torch.nn.utils.clip_grad_norm_(list(trainer.actor.parameters()), cfg.optim.max_grad_norm)
                torch.nn.utils.clip_grad_norm_(list(trainer.critic.parameters()), cfg.optim.max_grad_norm)
                trainer.optim.step()
                for k in TERMS:
                    sums[k] += float(out[k].detach().mean())
                steps += 1
    return {k: v / steps for k, v in sums.items()}


def main(argv: list[str] | None = None) -> int:
    from torchrl.objectives import ClipPPOLoss

    from common.memory import keep_freed_memory

    keep_freed_memory()  # as dockbench train

    from agents.config import TrainConfig
    from agents.trainer import Trainer
    from common.io import markdown_table, write_atomic, write_json
    from common.provenance import provenance

    p = argparse.ArgumentParser(prog="python -m bench.bench_learner", description=__doc__.split("\n")[0])
    p.add_argument("--rounds", type=int, default=8, help="rounds, each timing both learners once (default 8)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=str(output("results", "ppo")))
    args = p.parse_args(argv)
    if args.rounds < 1:
        raise SystemExit(f"--rounds must be >= 1, got {args.rounds}")
    cfg = TrainConfig()
    cfg.seed, cfg.logging.progress_bar, cfg.logging.tensorboard = args.seed, False, False
    with tempfile.TemporaryDirectory() as tmp:
        trainer = Trainer(cfg, Path(tmp))
        batch = next(iter(trainer.collector))
        c = cfg.loss
        if c.entropy_coeff > 0:
            raise SystemExit("the default recipe has an entropy bonus: this benchmark compares the recipe without one")
        reference = ClipPPOLoss(trainer.actor, trainer.critic, clip_epsilon=c.clip_epsilon, entropy_bonus=False,
                                critic_coeff=c.critic_coeff, loss_critic_type=c.loss_critic_type,
                                normalize_advantage=c.normalize_advantage, functional=False)
        start = copy.deepcopy((trainer.loss.state_dict(), trainer.optim.state_dict()))
        samples = batch.numel() * cfg.optim.epochs
        names = {"flat": "agents.clip_ppo.ClipPPOObjective (the trainer)", "torchrl": "torchrl.objectives.ClipPPOLoss"}
        us: dict[str, list[float]] = {k: [] for k in names}
        terms: dict[str, list[dict]] = {k: [] for k in names}
        trainer.optimise(batch.clone())  # untimed: torch's first kernels
        for r in range(args.rounds):
            for k in names:
                trainer.loss.load_state_dict(start[0])
                trainer.optim.load_state_dict(start[1])
                torch.manual_seed(args.seed + r)  # the same minibatch order on both sides
                b = batch.clone()
                t0 = time.perf_counter()
                got = trainer.optimise(b) if k == "flat" else clipppoloss_optimise(trainer, reference, b)
                us[k].append((time.perf_counter() - t0) / samples * 1e6)
                terms[k].append({t: got[t] for t in TERMS})
        bf16 = trainer.autocast_bf16
        trainer.close()
    ratios = [t / f for f, t in zip(us["flat"], us["torchrl"])]
    worst = max(abs(a[t] - b[t]) / max(abs(b[t]), 1e-12) for a, b in zip(terms["flat"], terms["torchrl"])
                for t in ("loss_objective", "loss_critic"))
    prov = provenance(["python", "-m", "bench.bench_learner", *(sys.argv[1:] if argv is None else argv)],
                      seed=args.seed, rounds=args.rounds, samples_per_round=samples)
    cpu = prov["machine"]["cpu"]
    rows = [[names[k], f"{statistics.median(v):.2f}", f"{min(v):.2f}-{max(v):.2f}"] for k, v in us.items()]
    table = markdown_table(["learner", "µs per sample-epoch (median)", "range"], rows)
    md = (f"# PPO learner: the flat objective against ClipPPOLoss\n\n"
          f"CPU: {cpu['model']} ({', '.join(cpu['isa'])}), {prov['machine']['cpus']} cores; "
          f"{cfg.optim.threads} learner threads, bf16 autocast {'on' if bf16 else 'off'}.\n\n{table}\n\n"
          f"ClipPPOLoss / flat, paired by round: **{statistics.median(ratios):.3f}x** "
          f"(rounds {min(ratios):.3f}-{max(ratios):.3f}x; above 1: the flat objective is faster).\n\n"
          f"Each round: `Trainer.optimise` on one collected batch of the default recipe "
          f"({batch.numel()} frames, {cfg.optim.epochs} epochs of {cfg.optim.minibatch_size}-sample minibatches, "
          f"GAE included), from the same weights, Adam state and minibatch order on both sides. "
          f"Their mean loss terms (objective, critic) agree to {worst:.1e} relative "
          f"(round-off, grown over {cfg.optim.epochs * -(-batch.numel() // cfg.optim.minibatch_size)} Adam steps).\n\n"
          f"Command: `{prov['command']}`  \nSeed: {args.seed}  \nGit revision: {prov['git_revision']}  \n"
          f"Date: {prov['date_utc']}\n")
    out = Path(args.out)
    write_json(out / "bench_learner.json", {**prov, "us_per_sample_epoch": us, "ratio_by_round": ratios,
                                            "mean_terms": terms, "max_relative_term_difference": worst,
                                            "bf16": bf16})
    write_atomic(out / "bench_learner.md", md)
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
