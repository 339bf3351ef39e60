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

from common.threads import compute_threads, learner_wait, passive_wait, set_threads

learner_wait()  # as dockbench train: both before torch is imported
passive_wait()

import argparse  # noqa: E402
import csv  # noqa: E402
import json  # noqa: E402
import shutil  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

from common.paths import output  # noqa: E402


# The collection path before the engine plugin, the env's thread pool and the lean collector,
# measured in the same run: the denominator of the collection factor.
BASELINE = ("TorchRL, the collection before the engine plugin (TorchRL's Collector, compiled kernel, "
            "env on 1 thread)")
COLLECTION_GOAL = 1.7  # x the baseline's collection frames/s: the batched env's own gain from the plugin's threads


def paired_ratio(runs: dict[str, list[dict]], num: str, den: str, key: str, label: str, goal: float) -> str:
    """A goal line for num / den of ``key``, paired by round (the two ran minutes apart): the
    median of the rounds' ratios with their range; met when every round meets the goal,
    within noise when only the median does ("" when either row is absent)."""
    if num not in runs or den not in runs:
        return ""
    ratios = sorted(a[key] / b[key] for a, b in zip(runs[num], runs[den]))
    med = statistics.median(ratios)
    verdict = "met" if ratios[0] >= goal else "within noise" if med >= goal else "not met"
    return (f"{label}: {med:.2f}x (rounds {ratios[0]:.2f}-{ratios[-1]:.2f}x; goal ≥ {goal}x: {verdict}).\n\n")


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


# The defaults again in a child process whose idle OpenMP threads sleep at once (no spin
# before they sleep): what common.threads.learner_wait changes, in the same run.
NO_SPIN = ("TorchRL defaults, idle OpenMP threads sleeping at once (GOMP_SPINCOUNT=0: "
           "OMP_WAIT_POLICY=PASSIVE alone)")
# The defaults again in a child process on glibc's heap defaults, which hand freed memory back
# to the kernel (common.memory): what keep_freed_memory changes, in the same run.
HEAP_DEFAULT = "TorchRL defaults, glibc's heap defaults (freed memory handed back to the kernel)"


def torchrl_run_child(frames: int, overrides: list[str], eval_episodes: int, seed: int, env: dict,
                      keep_memory: bool = True) -> dict:
    """``torchrl_run`` in a fresh interpreter with ``env`` added to its environment (thread
    settings count only before torch loads); ``keep_memory=False``: glibc's heap defaults, not
    ``common.memory.keep_freed_memory`` as dockbench train sets."""
    code = ("import json, sys; from bench.bench_ppo import torchrl_run; from common.memory import keep_freed_memory; "
            f"{'keep_freed_memory(); ' if keep_memory else ''}"
            "print('RESULT ' + json.dumps(torchrl_run(*json.loads(sys.argv[1]))))")
    out = subprocess.run([sys.executable, "-c", code, json.dumps([frames, overrides, eval_episodes, seed])],
                         env={**os.environ, **env}, capture_output=True, text=True, check=True)
    return json.loads(next(line for line in out.stdout.splitlines() if line.startswith("RESULT "))[7:])


def median_of(runs: list[dict]) -> dict:
    """One row from repeats of a configuration: the median of each timing (with the end-to-end
    range), the first run's outcomes (a configuration trains the same bits every time)."""
    row = dict(runs[0])
    for k in ("fps", "collect_fps", "collect_share", "optim_us_per_sample_epoch"):
        row[k] = statistics.median(r[k] for r in runs)
    row["fps_range"] = [min(r["fps"] for r in runs), max(r["fps"] for r in runs)]
    row["repeats"] = [{k: r[k] for k in ("fps", "collect_fps", "optim_us_per_sample_epoch")} for r in runs]
    return row


def learner_floor(bf16: bool, repeats: int = 60) -> dict:
    """µs per sample-epoch of the bare learner arithmetic: the recipe's actor and critic as plain
    torch MLPs (same shapes, ReLU), forward, backward and Adam on one minibatch, on the
    learner's threads, with the defaults' precision (``bf16``: the matmuls under bf16
    autocast). No PPO loss, no TensorDict: what no PPO implementation can go below."""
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
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            a, v = actor(x).float(), critic(x).float()
        loss = a.square().mean() + v.square().mean()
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
    return {"us_per_sample_epoch": per * 1e6, "gflops": flops / per / 1e9, "threads": c.optim.threads, "bf16": bf16,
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
    from common.memory import keep_freed_memory
    from common.provenance import provenance

    keep_freed_memory()  # as dockbench train, for every configuration and SB3 alike

    p = argparse.ArgumentParser(prog="python -m bench.bench_ppo", description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="few frames, one variant (smoke)")
    p.add_argument("--frames", type=int, default=None, help="frames per configuration (default 10 batches: 163840)")
    p.add_argument("--eval-episodes", type=int, default=64)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--repeats", type=int, default=3,
                   help="runs of every configuration, interleaved; rows give medians (default 3)")
    p.add_argument("--no-sb3", action="store_true")
    p.add_argument("--out", default=str(output("results", "ppo")))
    args = p.parse_args(argv)
    from agents.config import TrainConfig

    fpb = TrainConfig().collector.frames_per_batch
    frames = args.frames or (2 * fpb if args.quick else 10 * fpb)
    if frames < 2 * fpb:
        raise SystemExit(f"--frames must be >= 2 batches ({2 * fpb}): the first batch is not timed")
    if args.repeats < 1:
        raise SystemExit(f"--repeats must be >= 1, got {args.repeats}")
    ev_n = 8 if args.quick else args.eval_episodes
    from agents.train import cpu_bf16_capabilities, resolve_autocast_bf16

    cfg0 = TrainConfig()
    bf16, bf16_line = resolve_autocast_bf16(cfg0.optim.autocast_bf16, cpu_bf16_capabilities())
    learner = f"learn {cfg0.optim.threads} thread{'s' if cfg0.optim.threads != 1 else ''}"
    variants = [(f"TorchRL (defaults: 128 vessels x 128 steps, env on {min(-(-cfg0.env.num_envs // 16), compute_threads())} threads, "
                 f"policy 1 thread, {learner}, bf16 {'on' if bf16 else 'off'})", []),
                ("TorchRL, env on 1 thread (as before the thread pool)", ["collector.env_threads=1"]),
                (BASELINE, ["collector.impl=torchrl", "collector.env_physics=kernel", "collector.env_threads=1"]),
                ("TorchRL, learn 1 thread", ["optim.threads=1"]),
                ("TorchRL, bf16 off (fp32 learner)" if bf16 else None, ["optim.autocast_bf16=false"]),
                ("TorchRL, 64 vessels x 128 steps (minibatch 1024)",
                 ["env.num_envs=64", "collector.frames_per_batch=8192", "optim.minibatch_size=1024"])]
    # A forced bf16 row only where the CPU runs bf16 natively: elsewhere it is emulated, ~10x
    # slower, and the default already says which path it took.
    variants = [(name, ov) for name, ov in variants if name is not None]
    if args.quick:
        variants = variants[:1]
    sb3_name = "Stable-Baselines3 PPO (same env/net/settings, 2 threads)"
    runs: dict[str, list[dict]] = {}
    overrides = dict(variants)
    # Untimed warm-up: numba kernels of the env, MuJoCo model compilation and torch's first
    # kernels otherwise land in whichever configuration runs first.
    torchrl_run(2 * fpb, ["logging.eval_episodes=2"], 2, args.seed)
    # Round-robin repeats: a slow spell of a shared machine lands in every configuration's
    # spread instead of in one configuration's row.
    for rep in range(args.repeats):
        for name, ov in variants:
            runs.setdefault(name, []).append(torchrl_run(frames, ov, ev_n, args.seed))
            print(json.dumps({"name": name, "repeat": rep, **runs[name][-1]}), flush=True)
        if not args.quick:
            runs.setdefault(NO_SPIN, []).append(torchrl_run_child(frames, [], ev_n, args.seed, {"GOMP_SPINCOUNT": "0"}))
            overrides[NO_SPIN] = []
            print(json.dumps({"name": NO_SPIN, "repeat": rep, **runs[NO_SPIN][-1]}), flush=True)
            runs.setdefault(HEAP_DEFAULT, []).append(torchrl_run_child(frames, [], ev_n, args.seed, {},
                                                                       keep_memory=False))
            overrides[HEAP_DEFAULT] = []
            print(json.dumps({"name": HEAP_DEFAULT, "repeat": rep, **runs[HEAP_DEFAULT][-1]}), flush=True)
        if not args.no_sb3:
            runs.setdefault(sb3_name, []).append(sb3_run(frames, ev_n, args.seed, threads=2))
            overrides[sb3_name] = []
            print(json.dumps({"name": sb3_name, "repeat": rep, **runs[sb3_name][-1]}), flush=True)
    results = [{"name": name, "overrides": overrides[name], **median_of(rs)} for name, rs in runs.items()]
    floor = learner_floor(bf16)
    print(json.dumps({"learner_floor": floor}), flush=True)
    header = ["configuration", "frames/s end to end (range)", "collection frames/s", "collection share",
              "learner µs/sample-epoch", f"success ({ev_n} starts)", "crash", "timeout"]
    rows = [[r["name"], f"{r['fps']:.0f} ({r['fps_range'][0]:.0f}-{r['fps_range'][1]:.0f})", f"{r['collect_fps']:.0f}", f"{100 * r['collect_share']:.0f} %",
             f"{r['optim_us_per_sample_epoch']:.1f}", f"{r['success']:.2f}", f"{r['crash']:.2f}", f"{r['timeout']:.2f}"]
            for r in results]
    table = markdown_table(header, rows)
    prov = provenance(["python", "-m", "bench.bench_ppo", *(sys.argv[1:] if argv is None else argv)], seed=args.seed,
                      frames_per_configuration=frames, repeats=args.repeats, load_average=os.getloadavg())
    out = Path(args.out)
    stem = "bench_ppo_quick" if args.quick else "bench_ppo"
    write_json(out / f"{stem}.json", {**prov, "results": results, "learner_floor": floor})
    cpu = prov["machine"]["cpu"]
    sb3 = next((r for r in results if r["name"] == sb3_name), None)
    default = variants[0][0]
    ratio = paired_ratio(runs, default, sb3_name, "fps", "TorchRL (defaults) / SB3, end to end", 1.5)
    ratio += paired_ratio(runs, default, BASELINE, "collect_fps",
                          "Collection, defaults / the collection before the engine plugin", COLLECTION_GOAL)
    ratio += paired_ratio(runs, NO_SPIN, default, "optim_us_per_sample_epoch",
                          "Learner µs per sample-epoch, threads sleeping at once / the defaults' short spin "
                          "(above 1: the spin is faster)", 1.0)
    ratio += paired_ratio(runs, HEAP_DEFAULT, default, "optim_us_per_sample_epoch",
                          "Learner µs per sample-epoch, glibc's heap defaults / freed memory kept "
                          "(above 1: keeping it is faster)", 1.0)
    md = (f"# PPO speed: TorchRL vs Stable-Baselines3\n\n"
          f"CPU: {cpu['model']} ({', '.join(cpu['isa'])}), {prov['machine']['cpus']} cores. {bf16_line}.\n\n"
          f"{table}\n\n{ratio}"
          f"What bounds it: the bare learner arithmetic (the same actor and critic as plain torch MLPs, "
          f"forward + backward + Adam on a {floor['minibatch']}-sample minibatch, {floor['threads']} threads, "
          f"{'bf16 autocast' if floor['bf16'] else 'fp32'} as the defaults, no PPO loss) takes {floor['us_per_sample_epoch']:.1f} µs per sample-epoch "
          f"({floor['gflops']:.0f} GFLOP/s in the 6·params·samples count of a dense MLP's matmuls). With "
          f"{floor['epochs']} epochs, even free collection would cap end to end at "
          f"{floor['max_fps_if_collection_free']:.0f} frames/s"
          + (f" = {floor['max_fps_if_collection_free'] / sb3['fps']:.2f}x SB3" if sb3 else "") + ".\n\n"
          f"Each configuration trains {frames} frames from scratch after an untimed warm-up run "
          f"(first batch excluded from timing), {args.repeats} time{'s' if args.repeats != 1 else ''}, "
          f"the configurations taking turns; each row is the median of its runs (end to end: with "
          f"their range), so a slow spell of the shared machine widens every row's range instead of "
          f"moving one row; success = deterministic policy on {ev_n} fixed starts after those frames "
          f"(the same in every run of a configuration).\n"
          f"Load average at the end: {os.getloadavg()[0]:.1f}.\n\n"
          f"Command: `{prov['command']}`  \nSeed: {args.seed}  \nGit revision: {prov['git_revision']}  \n"
          f"Date: {prov['date_utc']}\n")
    write_atomic(out / f"{stem}.md", md)
    print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
