"""PPO speed benchmark: TorchRL agent end to end (collection / optimisation split) vs Stable-Baselines3.

Same env (AsvDocking-v0 batched, ``num_envs`` vessels in one process), same
network (9 → 400 → 400 → 5 actor, 400 × 400 critic, ReLU), same PPO settings
(frames per batch, epochs, minibatch, γ, λ, clip, lr): TorchRL with the
chosen thread settings (``collector.threads`` / ``optim.threads``) and
variants, then SB3 PPO (observation normalisation by VecNormalize; its policy is
a clipped, not tanh-squashed, Gaussian: SB3's ``squash_output`` needs gSDE).
Success after equal frames: both deterministic policies on the same fixed
starts. SB3 gets the same env and reward (incl. the config's DockingTask overrides) but
not the TorchRL-side shaping transform nor the curriculum (speed, not learning, is compared).

    python -m bench.bench_ppo [--quick] [--frames N] [--eval-episodes N] [--seed S]

Writes ``results/ppo/bench_ppo.{json,md}`` with the command, seed and git revision.
"""

from __future__ import annotations

import os

from common.threads import compute_threads, passive_wait, set_threads

passive_wait()

import argparse  # noqa: E402
import csv  # noqa: E402
import json  # noqa: E402
import shutil  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

from common.paths import output  # noqa: E402


def torchrl_run(frames: int, overrides: list[str], eval_episodes: int, seed: int, warmup_batches: int = 1) -> dict:
    from agents.config import TrainConfig
    from agents.train import Trainer

    cfg = TrainConfig().override([f"collector.total_frames={frames}", f"seed={seed}", "logging.progress_bar=false",
                                  "logging.tensorboard=false", f"logging.eval_episodes={eval_episodes}",
                                  f"logging.eval_every_frames={frames}", f"checkpoint.every_frames={frames}",
                                  *overrides]).validate()
    tmp = Path(tempfile.mkdtemp(prefix="bench_ppo_"))
    try:
        t0 = time.perf_counter()
        tr = Trainer(cfg, tmp)
        setup = time.perf_counter() - t0
        res = tr.run()
        tr.close()
        with open(tmp / "progress.csv", newline="") as fh:
            rows = list(csv.DictReader(fh))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    rows = rows[warmup_batches:]  # first batch carries one-off costs (allocation, first kernels)
    coll = sum(float(r["collect_s"]) for r in rows)
    opt = sum(float(r["optim_s"]) for r in rows)
    n = sum(cfg.collector.frames_per_batch for _ in rows)
    ev = res["last_eval"]
    return {"frames": frames, "timed_frames": n, "fps": n / (coll + opt), "collect_fps": n / coll,
            "collect_share": coll / (coll + opt), "optim_us_per_sample_epoch": opt / (n * cfg.optim.epochs) * 1e6,
            "setup_s": setup, "success": ev["success"], "crash": ev["crash"], "timeout": ev["timeout"],
            "eval_return": ev["return"]}


def learner_floor(repeats: int = 60) -> dict:
    """µs per sample-epoch of the bare learner arithmetic: the recipe's actor and critic as plain
    torch MLPs (same shapes, ReLU), forward, backward and Adam on one minibatch, on the
    learner's threads. No PPO loss, no TensorDict: what no PPO implementation can go below."""
    from torch import nn

    from agents.config import TrainConfig

    c = TrainConfig()
    set_threads(c.optim.threads)
    torch.manual_seed(0)
    h, d = c.loss.hidden, 9

    def mlp(out):
        return nn.Sequential(nn.Linear(d, h), nn.ReLU(), nn.Linear(h, h), nn.ReLU(), nn.Linear(h, out))

    actor, critic = mlp(5), mlp(1)
    opt = torch.optim.Adam([*actor.parameters(), *critic.parameters()], lr=1e-4)
    x = torch.randn(c.optim.minibatch_size, d)

    def step():
        loss = actor(x).square().mean() + critic(x).square().mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    for _ in range(5):
        step()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        step()
        times.append(time.perf_counter() - t0)
    per = float(np.min(times)) / c.optim.minibatch_size  # a floor: the fastest of the repeats
    flops = 6 * sum(p.numel() for p in [*actor.parameters(), *critic.parameters()] if p.dim() == 2)
    return {"us_per_sample_epoch": per * 1e6, "gflops": flops / per / 1e9, "threads": c.optim.threads,
            "minibatch": c.optim.minibatch_size, "epochs": c.optim.epochs,
            "max_fps_if_collection_free": 1.0 / (per * c.optim.epochs)}


def sb3_run(frames: int, eval_episodes: int, seed: int, threads: int) -> dict:
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import VecNormalize
    from torch import nn

    from agents.config import TrainConfig
    from agents.outcome_rates import Evaluator, draw_starts
    from agents.sb3_adapter import AsvDockingSB3VecEnv

    c = TrainConfig()
    set_threads(threads)
    torch.manual_seed(seed)
    n_envs = c.env.num_envs
    venv = VecNormalize(AsvDockingSB3VecEnv(n_envs, c.env.env_id, c.env.kwargs.overrides(), c.env.task.overrides(),
                                            seed=seed),
                        norm_obs=True, norm_reward=False, clip_obs=1e6, gamma=c.loss.gamma)

    class Split(BaseCallback):
        """Wall time of rollouts vs the rest (SB3's train())."""

        def __init__(self):
            super().__init__()
            self.collect = 0.0
            self.total0 = None

        def _on_rollout_start(self):
            self._t = time.perf_counter()
            if self.total0 is None:
                self.total0 = self._t

        def _on_rollout_end(self):
            self.collect += time.perf_counter() - self._t

        def _on_step(self):
            return True

    lr0 = c.optim.lr
    model = PPO("MlpPolicy", venv, n_steps=c.collector.frames_per_batch // n_envs, batch_size=c.optim.minibatch_size,
                n_epochs=c.optim.epochs, gamma=c.loss.gamma, gae_lambda=c.loss.lmbda, clip_range=c.loss.clip_epsilon,
                ent_coef=c.loss.entropy_coeff, vf_coef=c.loss.critic_coeff, max_grad_norm=c.optim.max_grad_norm,
                learning_rate=lambda progress: lr0 * progress, seed=seed, device="cpu", verbose=0,
                policy_kwargs=dict(net_arch=dict(pi=[c.loss.hidden] * 2, vf=[c.loss.hidden] * 2),
                                   activation_fn=nn.ReLU, log_std_init=c.loss.init_log_std,
                                   optimizer_kwargs=dict(eps=c.optim.eps)))
    cb = Split()
    t0 = time.perf_counter()
    model.learn(total_timesteps=frames, callback=cb)
    wall = time.perf_counter() - t0
    starts = draw_starts(c.env.env_id, eval_episodes, c.logging.eval_seed, c.env.kwargs.overrides(),
                         c.env.task.overrides())
    ev = Evaluator(c.env.env_id, starts, c.env.kwargs.overrides(), c.env.task.overrides())

    def act(obs):
        a, _ = model.predict(venv.normalize_obs(obs), deterministic=True)
        return np.clip(a, -1, 1)

    r = ev.run(act)
    ev.close()
    venv.close()
    done = model.num_timesteps
    return {"frames": done, "timed_frames": done, "fps": done / wall, "collect_fps": done / cb.collect,
            "collect_share": cb.collect / wall, "optim_us_per_sample_epoch": (wall - cb.collect) / (done * c.optim.epochs) * 1e6,
            "setup_s": 0.0, "success": r["success_rate"], "crash": r["crash_rate"], "timeout": r["timeout_rate"],
            "eval_return": r["mean_return"]}


def main(argv: list[str] | None = None) -> int:
    from common.io import markdown_table, write_atomic, write_json
    from common.provenance import provenance

    p = argparse.ArgumentParser(prog="python -m bench.bench_ppo", description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="few frames, one variant (smoke)")
    p.add_argument("--frames", type=int, default=None, help="frames per configuration (default 10 batches: 163840)")
    p.add_argument("--eval-episodes", type=int, default=64)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-sb3", action="store_true")
    p.add_argument("--out", default=str(output("results", "ppo")))
    args = p.parse_args(argv)
    from agents.config import TrainConfig

    fpb = TrainConfig().collector.frames_per_batch
    frames = args.frames or (2 * fpb if args.quick else 10 * fpb)
    if frames < 2 * fpb:
        raise SystemExit(f"--frames must be >= 2 batches ({2 * fpb}): the first batch is not timed")
    ev_n = 8 if args.quick else args.eval_episodes
    from agents.train import cpu_bf16_capabilities, resolve_autocast_bf16

    cfg0 = TrainConfig()
    bf16, bf16_line = resolve_autocast_bf16(cfg0.optim.autocast_bf16, cpu_bf16_capabilities())
    learner = f"learn {cfg0.optim.threads} thread{'s' if cfg0.optim.threads != 1 else ''}"
    variants = [(f"TorchRL (defaults: 128 vessels x 128 steps, env on {min(-(-cfg0.env.num_envs // 16), compute_threads())} threads, "
                 f"policy 1 thread, {learner}, bf16 {'on' if bf16 else 'off'})", []),
                ("TorchRL, env on 1 thread (as before the thread pool)", ["collector.env_threads=1"]),
                ("TorchRL, learn 1 thread", ["optim.threads=1"]),
                ("TorchRL, bf16 off (fp32 learner)" if bf16 else None, ["optim.autocast_bf16=false"]),
                ("TorchRL, 64 vessels x 128 steps (minibatch 1024)",
                 ["env.num_envs=64", "collector.frames_per_batch=8192", "optim.minibatch_size=1024"])]
    # A forced bf16 row only where the CPU runs bf16 natively: elsewhere it is emulated, ~10x
    # slower, and the default already says which path it took.
    variants = [(name, ov) for name, ov in variants if name is not None]
    if args.quick:
        variants = variants[:1]
    results = []
    # Untimed warm-up: numba kernels of the env, MuJoCo model compilation and torch's first
    # kernels otherwise land in whichever configuration runs first.
    torchrl_run(2 * fpb, ["logging.eval_episodes=2"], 2, args.seed)
    for name, ov in variants:
        r = torchrl_run(frames, ov, ev_n, args.seed)
        results.append({"name": name, "overrides": ov, **r})
        print(json.dumps(results[-1]), flush=True)
    if not args.no_sb3:
        r = sb3_run(frames, ev_n, args.seed, threads=2)
        results.append({"name": "Stable-Baselines3 PPO (same env/net/settings, 2 threads)", "overrides": [], **r})
        print(json.dumps(results[-1]), flush=True)
    floor = learner_floor()
    print(json.dumps({"learner_floor": floor}), flush=True)
    header = ["configuration", "frames/s end to end", "collection frames/s", "collection share",
              "learner µs/sample-epoch", f"success ({ev_n} starts)", "crash", "timeout"]
    rows = [[r["name"], f"{r['fps']:.0f}", f"{r['collect_fps']:.0f}", f"{100 * r['collect_share']:.0f} %",
             f"{r['optim_us_per_sample_epoch']:.1f}", f"{r['success']:.2f}", f"{r['crash']:.2f}", f"{r['timeout']:.2f}"]
            for r in results]
    table = markdown_table(header, rows)
    prov = provenance(["python", "-m", "bench.bench_ppo", *(sys.argv[1:] if argv is None else argv)], seed=args.seed,
                      frames_per_configuration=frames, load_average=os.getloadavg())
    out = Path(args.out)
    stem = "bench_ppo_quick" if args.quick else "bench_ppo"
    write_json(out / f"{stem}.json", {**prov, "results": results, "learner_floor": floor})
    cpu = prov["machine"]["cpu"]
    sb3 = next((r for r in results if r["name"].startswith("Stable-Baselines3")), None)
    ratio = (f"TorchRL (defaults) / SB3, end to end: {results[0]['fps'] / sb3['fps']:.2f}x "
             f"(goal ≥ 1.5x: {'met' if results[0]['fps'] >= 1.5 * sb3['fps'] else 'not met'}).\n\n") if sb3 else ""
    md = (f"# PPO speed: TorchRL vs Stable-Baselines3\n\n"
          f"CPU: {cpu['model']} ({', '.join(cpu['isa'])}), {prov['machine']['cpus']} cores. {bf16_line}.\n\n"
          f"{table}\n\n{ratio}"
          f"What bounds it: the bare learner arithmetic (the same actor and critic as plain torch MLPs, "
          f"forward + backward + Adam on a {floor['minibatch']}-sample minibatch, {floor['threads']} threads, "
          f"no PPO loss) takes {floor['us_per_sample_epoch']:.1f} µs per sample-epoch "
          f"({floor['gflops']:.0f} GFLOP/s in the 6·params·samples count of a dense MLP's matmuls). With "
          f"{floor['epochs']} epochs, even free collection would cap end to end at "
          f"{floor['max_fps_if_collection_free']:.0f} frames/s"
          + (f" = {floor['max_fps_if_collection_free'] / sb3['fps']:.2f}x SB3" if sb3 else "") + ".\n\n"
          f"Each configuration trains {frames} frames from scratch after an untimed warm-up run "
          f"(first batch excluded from timing); configurations run one after another, so load from "
          f"other processes on the 2 shared cores differs between rows; "
          f"success = deterministic policy on {ev_n} fixed starts after those frames.\n"
          f"Load average at the end (other helpers share the 2 cores): {os.getloadavg()[0]:.1f}.\n\n"
          f"Command: `{prov['command']}`  \nSeed: {args.seed}  \nGit revision: {prov['git_revision']}  \n"
          f"Date: {prov['date_utc']}\n")
    write_atomic(out / f"{stem}.md", md)
    print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
