"""One PPO training run: ``Trainer(cfg, run_dir).run()`` trains to ``collector.total_frames``.

Pipeline: ``AsvDockingTorchEnv`` (N vessels, one MuJoCo model) →
``TransformedEnv`` [RewardSum, (DockingShaping), ObservationNorm (initialised from
random-action rollouts, then frozen; saved with the policy), StepCounter, (ActionMap)] →
``LeanCollector`` (``agents.collect``) → ``GAE`` once per batch → ClipPPOLoss's objective
(``agents.clip_ppo``) over shuffled minibatches, Adam.

``Trainer.__init__`` builds the pieces in a fixed order after ``seed_everything``: training
env, observation normaliser, networks, loss and optimiser, collector, then the restored
state of a resumed run and the evaluator. The order is part of a seeded run's result
(``agents.seeding``). The command line around it is ``agents.train``.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import json
import math
import signal
import sys
import time
from pathlib import Path

import numpy as np
import torch

from common.threads import set_threads

from . import checkpoint as ckpt_lib
from .clip_ppo import ClipPPOObjective, FlatBatch
from .config import TrainConfig
from .curriculum import apply_start_schedule, curriculum_distance, learning_rate
from .device import learner_threads, resolve_autocast_bf16
from .run_log import RunLog, plot_curve
from .seeding import rng_state, seed_everything, set_rng_state

# Vessels per evaluation batch: an evaluation runs until its slowest vessel ends, so the
# recipe's 128 starts in one batch take ~0.8x the time of two batches of 64 (AMD EPYC Zen 3).
EVAL_BATCH = 128


def load_init_policy(cfg: TrainConfig):
    """The warm-start policy of ``checkpoint.init_policy`` (``agents.load_policy``: validated,
    defaults applied for fields the file lacks), checked against the run's config."""
    from .policy import load_policy

    path = cfg.checkpoint.init_policy
    policy = load_policy(path)
    m = policy.module
    for key, got, want in (("env_id", policy.info["env_id"], cfg.env.env_id),
                           ("hidden", m.mlp[0].out_features, cfg.loss.hidden),
                           ("obs_symlog", m.symlog, cfg.env.obs_symlog), ("action_map", m.action_map, cfg.env.action_map)):
        if got != want:
            raise ValueError(f"checkpoint.init_policy {path}: {key} = {got!r}, the config has {want!r}")
    if not 0 <= int(policy.info["frames"]) < cfg.collector.total_frames:
        raise ValueError(f"checkpoint.init_policy {path} has {policy.info['frames']} frames, not fewer than "
                         f"collector.total_frames = {cfg.collector.total_frames}")
    return policy


class Trainer:
    """Everything of one run; ``run()`` trains to ``collector.total_frames``.

    ``resume_payload``: a checkpoint (``agents.checkpoint.load_checkpoint``) to continue from.
    ``command``: the command line recorded in the exported policy files."""

    def __init__(self, cfg: TrainConfig, run_dir: Path, resume_payload: dict | None = None,
                 command: str | None = None):
        from tensordict.nn import set_composite_lp_aggregate

        set_composite_lp_aggregate(False).set()
        torch.distributions.Distribution.set_default_validate_args(False)  # TanhNormal.log_prob fails with validation on
        self.cfg, self.run_dir, self.command = cfg, Path(run_dir), command
        self.autocast_bf16 = self._resolve_precision()
        set_threads(cfg.collector.threads)
        # Everything random is built after seeding, in this order: changing the order changes
        # a seeded run (env, rollouts of the normaliser, network weights, the actor's first sample).
        seed_everything(cfg.seed)
        self._build_env()
        warm = self._init_observation_norm(resume_payload)
        self._build_networks(warm)
        self._build_loss_and_optimiser()
        self._build_collector()
        self._init_progress(warm)
        if resume_payload is not None:
            self._resume(resume_payload)
        self._build_evaluator()
        self._stop_signal: int | None = None

    # --------------------------------------------------------------- builders
    def _resolve_precision(self) -> bool:
        """bf16 autocast on or off, recorded in ``self.resolved`` (the run's config.json).

        Once per run: a resumed run resolves again, on the machine it resumes on."""
        requested = self.cfg.optim.autocast_bf16
        used, line = resolve_autocast_bf16(requested)
        print(line, file=sys.stderr, flush=True)
        self.resolved = {"optim.autocast_bf16": {"requested": requested, "used": used, "why": line}}
        return used

    def _build_env(self) -> None:
        """``self.base_env`` (the batched training env), ``self.obs_norm`` (not yet initialised)
        and ``self.env``, the transformed env the collector steps."""
        from torchrl.envs import Compose, ObservationNorm, RewardSum, StepCounter, TransformedEnv

        from .config import training_dwell_box, training_ids, training_task
        from .shaping import DockingShaping
        from .torchrl_env import ActionMap, AsvDockingTorchEnv

        cfg = self.cfg
        # The training env may dock only in a tighter box (env.train_box_*); evaluation uses env.task.
        self.base_env = AsvDockingTorchEnv(cfg.env.num_envs, cfg.env.env_id, kwargs=cfg.env.kwargs.overrides(),
                                           task=training_task(cfg.env), threads=cfg.collector.env_threads,
                                           physics=cfg.collector.env_physics,
                                           mix=training_ids(cfg.env) if cfg.env.mix else None)
        if cfg.env.train_dwell_steps:
            self.base_env.set_dwell(cfg.env.train_dwell_steps, training_dwell_box(cfg.env))
        self.base_env.set_seed(cfg.seed)
        self.obs_norm = ObservationNorm(in_keys=["observation"], standard_normal=True)
        # RewardSum first: logged returns are the env's raw reward (before shaping);
        # DockingShaping before ObservationNorm: it reads raw observations.
        transforms = [RewardSum()]
        shaping = cfg.env.shaping
        if shaping.active:
            vec = self.base_env.vec
            berths = [(h.name, h.berth_index) for h in map(vec.vessel_harbour, range(vec.num_envs))]
            transforms.append(DockingShaping(shaping, *berths[0], berths=berths))
        transforms += [self.obs_norm, StepCounter()]
        if cfg.env.action_map != "env":
            transforms.append(ActionMap(cfg.env.action_map))
        self.env = TransformedEnv(self.base_env, Compose(*transforms))

    def _init_observation_norm(self, resume_payload: dict | None):
        """Set ObservationNorm's loc and scale: from the checkpoint on resume, from the
        warm-start policy file, or from random-action rollouts (then floored, capped and
        pinned as ``env.obs_*`` say). Returns the warm-start policy, or None."""
        cfg, norm = self.cfg, self.obs_norm
        if resume_payload is not None:
            norm.loc = resume_payload["obs_loc"].clone()
            norm.scale = resume_payload["obs_scale"].clone()
            return None
        if cfg.checkpoint.init_policy:
            warm = load_init_policy(cfg)
            norm.loc = warm.module.loc.clone()
            norm.scale = warm.module.scale.clone()
            return warm
        from envs.episodes import OBS_NAMES

        norm.init_stats(num_iter=cfg.env.obs_norm_steps * cfg.env.num_envs, reduce_dim=(0, 1), cat_dim=1)
        with torch.no_grad():
            norm.scale.clamp_(min=cfg.env.obs_std_floor)
            for name, cap in cfg.env.obs_scale_max.items():
                if name not in OBS_NAMES:
                    raise ValueError(f"env.obs_scale_max: unknown feature {name!r}; allowed: {list(OBS_NAMES)}")
                i = OBS_NAMES.index(name)
                norm.scale[i] = min(float(norm.scale[i]), float(cap))
            for name, loc in cfg.env.obs_loc_fixed.items():
                norm.loc[OBS_NAMES.index(name)] = float(loc)
        return None

    def _build_networks(self, warm) -> None:
        """``self.actor`` (``self.head``: its GaussianHead) and ``self.critic``, the actor's mean
        network from the warm-start policy if there is one; a forward pass fixes their shapes."""
        from .models import make_actor, make_critic

        cfg = self.cfg
        if cfg.checkpoint.init_tree:  # never an MLP in the tree's place
            raise ValueError("checkpoint.init_tree is set: a tree's actor trains in agents.tree_actor.TreeTrainer")
        self.actor = make_actor(cfg.loss.hidden, cfg.loss.init_log_std, symlog=cfg.env.obs_symlog,
                                state_std=cfg.loss.state_std)
        self.head = self.actor.module[0].module
        self.critic = make_critic(cfg.loss.hidden, symlog=cfg.env.obs_symlog)
        if warm is not None:
            self.head.mlp.load_state_dict(warm.module.mlp.state_dict())
        td = self.env.fake_tensordict()
        with torch.no_grad():
            self.actor(td)
            self.critic(td)

    def _build_loss_and_optimiser(self) -> None:
        """``self.gae``, ``self.loss`` (``agents.clip_ppo.ClipPPOObjective``: ClipPPOLoss's
        terms over flat tensors) and ``self.optim`` (Adam over both networks)."""
        from torchrl.objectives.value import GAE

        c = self.cfg.loss
        self.gae = GAE(gamma=c.gamma, lmbda=c.lmbda, value_network=self.critic, average_gae=False)
        self.loss = ClipPPOObjective(self.actor, self.critic, clip_epsilon=c.clip_epsilon,
                                     critic_coeff=c.critic_coeff, loss_critic_type=c.loss_critic_type,
                                     normalize_advantage=c.normalize_advantage, entropy_coeff=c.entropy_coeff)
        self.optim = torch.optim.Adam(self.loss.parameters(), lr=self.cfg.optim.lr, eps=self.cfg.optim.eps)
        self._actor_params = list(self.actor.parameters())
        self._critic_params = list(self.critic.parameters())

    def _build_collector(self) -> None:
        """``self.collector``: endless batches of ``frames_per_batch`` (the run loop stops it).
        ``agents.collect.LeanCollector`` gives TorchRL ``Collector``'s batches, bit for bit, with
        one TensorDict per batch instead of several per step."""
        fpb = self.cfg.collector.frames_per_batch
        if self.cfg.collector.impl == "torchrl":
            from torchrl.collectors import Collector

            self.collector = Collector(self.env, self.actor, frames_per_batch=fpb, total_frames=-1,
                                       auto_register_policy_transforms=False)
            return
        from .collect import LeanCollector

        self.collector = LeanCollector(self.env, self.actor, fpb)

    def _init_progress(self, warm) -> None:
        """Frame and batch counts, wall time, evaluation history of a new run (a warm start
        counts the policy file's frames)."""
        self.frames = 0 if warm is None else int(warm.info["frames"])
        self.batches, self.wall_prev = 0, 0.0
        self.history: list[dict] = []
        self.best_score = -math.inf

    def _resume(self, payload: dict) -> None:
        """Continue from a checkpoint: learner state, progress, schedules, then every random state."""
        # Checkpoints written with TorchRL's ClipPPOLoss also hold its three coefficient buffers:
        # the same networks under the same names; the coefficients come from the config.
        state = {k: v for k, v in payload["loss_state"].items() if k not in ("entropy_coeff", "critic_coeff", "clip_epsilon")}
        self.loss.load_state_dict(state)
        self.optim.load_state_dict(payload["optim_state"])
        self.frames, self.batches = int(payload["frames"]), int(payload["batches"])
        self.wall_prev = float(payload.get("wall_s", 0.0))
        self.history = list(payload.get("history", []))
        self.best_score = float(payload.get("best_score", -math.inf))
        apply_start_schedule(self.cfg, self.base_env, self.frames, self.head)
        set_rng_state(self.base_env, payload["rng"])
        self.collector.reset()  # what the uninterrupted run did right after writing this checkpoint

    def _build_evaluator(self) -> None:
        """``self.evaluator`` on the run's fixed evaluation starts (``eval_starts.json``, drawn on
        the first start from the full start distribution, not the curriculum's)."""
        from common.io import write_json

        from .config import training_ids
        from .outcome_rates import Evaluator, MixEvaluator, draw_starts

        cfg = self.cfg
        kwargs, task = cfg.env.kwargs.overrides(), cfg.env.task.overrides()
        eval_path = self.run_dir / "eval_starts.json"
        rule = "start k = gymnasium.make(env_id).reset(seed=seed + k)"
        if not cfg.env.mix:
            if eval_path.is_file():
                starts = np.array(json.loads(eval_path.read_text())["starts"])
            else:
                starts = draw_starts(cfg.env.env_id, cfg.logging.eval_episodes, cfg.logging.eval_seed, kwargs, task)
                write_json(eval_path, {"env_id": cfg.env.env_id, "seed": cfg.logging.eval_seed, "rule": rule,
                                       "starts": starts.tolist()})
            self.evaluator = Evaluator(cfg.env.env_id, starts, kwargs, task, batch=EVAL_BATCH)
            return
        # A mix: the episodes split evenly across its ids (at least one each), each id's starts its own.
        ids = training_ids(cfg.env)
        if eval_path.is_file():
            per_id = {k: np.array(v) for k, v in json.loads(eval_path.read_text())["starts"].items()}
        else:
            k = max(1, -(-cfg.logging.eval_episodes // len(ids)))
            per_id = {i: draw_starts(i, k, cfg.logging.eval_seed, kwargs, task) for i in ids}
            write_json(eval_path, {"mix": ids, "seed": cfg.logging.eval_seed, "rule": rule,
                                   "starts": {i: s.tolist() for i, s in per_id.items()}})
        self.evaluator = MixEvaluator({i: Evaluator(i, s, kwargs, task, batch=EVAL_BATCH) for i, s in per_id.items()})

    # ------------------------------------------------------------------ pieces
    def deterministic_policy(self):
        from .models import DeterministicPolicy

        return DeterministicPolicy(self.head.mlp, self.obs_norm.loc, self.obs_norm.scale, symlog=self.cfg.env.obs_symlog,
                                   action_map=self.cfg.env.action_map)

    def numpy_policy(self):
        module = self.deterministic_policy()

        def act(obs: np.ndarray) -> np.ndarray:
            with torch.no_grad():
                return module(torch.from_numpy(np.ascontiguousarray(obs, dtype=np.float32))).numpy()
        return act

    def optimise(self, batch) -> dict:
        """GAE on the batch, then ``optim.epochs`` passes of PPO minibatches; the mean losses."""
        cfg = self.cfg
        with learner_threads(cfg):
            lr = learning_rate(cfg, self.frames)
            for group in self.optim.param_groups:
                group["lr"] = lr
            with torch.no_grad():
                self.gae(batch)
            # The five flat tensors the objective reads, with the batch's constants computed once.
            data = FlatBatch.from_batch(batch)
            n = len(data)
            sums: dict[str, float] = {}
            steps = 0
            for _ in range(cfg.optim.epochs):
                perm = torch.randperm(n)
                for idx in perm.split(cfg.optim.minibatch_size):
                    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=self.autocast_bf16):
                        out = self.loss(data[idx])
                    total = out["loss_objective"] + out["loss_critic"]
                    if "loss_entropy" in out:
                        total = total + out["loss_entropy"]
                    if self.batches < cfg.checkpoint.critic_warmup_batches:  # warm start: critic first
                        total = out["loss_critic"]
                    self.optim.zero_grad(set_to_none=True)
                    total.backward()
                    # Separately: a large critic gradient must not shrink the actor's step.
                    torch.nn.utils.clip_grad_norm_(self._actor_params, cfg.optim.max_grad_norm)
                    torch.nn.utils.clip_grad_norm_(self._critic_params, cfg.optim.max_grad_norm)
                    self.optim.step()
                    for k in ("loss_objective", "loss_critic", "loss_entropy", "clip_fraction", "kl_approx"):
                        if k in out:
                            sums[k] = sums.get(k, 0.0) + float(out[k].detach())
                    steps += 1
        stats = {k: v / steps for k, v in sums.items()}
        stats["lr"] = lr
        with torch.no_grad():  # σ averaged over the batch's states (one vector unless loss.state_std)
            _, scale = self.head(data.observation[:4096])
        stats["action_std"] = float(scale.mean())
        return stats

    @staticmethod
    def episode_stats(batch) -> dict:
        done = batch.get(("next", "done")).squeeze(-1)
        n = int(done.sum())
        if n == 0:
            return {"train_episodes": 0}
        outcome = batch.get(("next", "outcome")).squeeze(-1)[done]
        ret = batch.get(("next", "episode_reward")).squeeze(-1)[done]
        return {"train_episodes": n, "train_return": float(ret.mean()),
                "train_success": float((outcome == 1).float().mean()),
                "train_crash": float((outcome == 2).float().mean()),
                "train_timeout": float((outcome == 3).float().mean())}

    def saved_config(self) -> dict:
        """The run's config as requested, plus ``resolved``: what was chosen at start."""
        return {**self.cfg.to_dict(), "resolved": self.resolved}

    def payload(self, episodes_cut: bool) -> dict:
        return {"config": self.cfg.to_dict(), "frames": self.frames, "batches": self.batches,
                "wall_s": self.wall_prev + (time.perf_counter() - self._t0),
                "loss_state": self.loss.state_dict(), "optim_state": self.optim.state_dict(),
                "obs_loc": self.obs_norm.loc.detach().clone(), "obs_scale": self.obs_norm.scale.detach().clone(),
                "collector_state": self.collector.state_dict(), "rng": rng_state(self.base_env),
                "history": self.history, "best_score": self.best_score, "episodes_cut": episodes_cut,
                "date_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")}

    def export_policy(self, path: Path, evaluation: dict | None) -> None:
        """The policy file, with the critic: V of the training reward (the training env's, with
        its task, dwell docking and shaping), discounted by ``loss.gamma``."""
        from common.provenance import git_revision

        from .critic import critic_mlp, reward_spec
        from .policy import save_policy

        cfg = self.cfg
        vec_cfg = dataclasses.asdict(self.base_env.vec.config)
        spec = reward_spec(self.base_env.vec, cfg.env.shaping if cfg.env.shaping.active else None,
                           dwell_steps=cfg.env.train_dwell_steps)
        critic_info = {"source": "training", "gamma": float(cfg.loss.gamma), "lmbda": float(cfg.loss.lmbda),
                       "reward": spec}
        save_policy(path, self.head.mlp, self.obs_norm.loc, self.obs_norm.scale, env_id=cfg.env.env_id,
                    env_config=vec_cfg, train_config=self.saved_config(), frames=self.frames,
                    git_revision=git_revision(), evaluation=evaluation, command=self.command,
                    symlog=cfg.env.obs_symlog, action_map=cfg.env.action_map,
                    critic=critic_mlp(self.critic), critic_info=critic_info)

    def evaluate(self) -> dict:
        res = self.evaluator.run(self.numpy_policy())
        summary = {"frames": self.frames, "success": res["success_rate"], "crash": res["crash_rate"],
                   "timeout": res["timeout_rate"], "return": res["mean_return"], "length": res["mean_length"],
                   "episodes": res["episodes"], "wall_s": res["wall_s"]}
        if "per_id" in res:  # a mix: each id's own rates
            summary["per_id"] = res["per_id"]
        self.history.append(summary)
        self.export_policy(self.run_dir / "policy.pt", summary)
        # Every evaluated policy is kept (~0.7 MB each): the best by another criterion can be shipped later.
        self.export_policy(self.run_dir / "policies" / f"policy_{self.frames:012d}.pt", summary)
        score = summary["success"] - summary["crash"]
        if score >= self.best_score:
            self.best_score = score
            self.export_policy(self.run_dir / "best_policy.pt", summary)
        return summary

    def _on_signal(self, signum, _frame):
        self._stop_signal = signum

    # -------------------------------------------------------------------- run
    def run(self, resumed: bool = False) -> dict:
        from tqdm import tqdm

        cfg = self.cfg
        self._t0 = time.perf_counter()
        log = RunLog(self.run_dir, resumed=resumed, frames=self.frames, batches=self.batches,
                     tensorboard=cfg.logging.tensorboard)
        old_handlers = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        bar = tqdm(total=cfg.collector.total_frames, initial=self.frames, unit="fr", dynamic_ncols=True,
                   disable=not cfg.logging.progress_bar, smoothing=0.1)
        fpb = cfg.collector.frames_per_batch
        last = {}
        try:
            apply_start_schedule(cfg, self.base_env, self.frames, self.head)
            t_prev = time.perf_counter()
            for batch in self.collector:
                t_got = time.perf_counter()
                stats = self.optimise(batch)
                t_opt = time.perf_counter()
                self.frames += fpb
                self.batches += 1
                row = {"batch": self.batches, "frames": self.frames, "collect_s": t_got - t_prev,
                       "optim_s": t_opt - t_got, "max_start_distance": curriculum_distance(cfg, self.frames - fpb),
                       **stats, **self.episode_stats(batch)}
                row["fps"] = fpb / max(1e-9, t_opt - t_prev)
                eval_due = self.frames // cfg.logging.eval_every_frames > (self.frames - fpb) // cfg.logging.eval_every_frames
                done = self.frames >= cfg.collector.total_frames
                if eval_due or done:
                    te = time.perf_counter()
                    ev = self.evaluate()
                    row.update(eval_success=ev["success"], eval_crash=ev["crash"], eval_timeout=ev["timeout"],
                               eval_return=ev["return"], eval_length=ev["length"], eval_s=time.perf_counter() - te)
                    last = ev
                    plot_curve(self.history, self.run_dir / "curve.png",
                               f"PPO on {cfg.env.env_id} (seed {cfg.seed})")
                row["wall_s"] = self.wall_prev + time.perf_counter() - self._t0
                log.write(row, self.batches)
                bar.update(fpb)
                post = {"fps": f"{row['fps']:.0f}"}
                if "train_return" in row:
                    post["ret"] = f"{row['train_return']:.1f}"
                if last:
                    post.update(succ=f"{last['success']:.2f}", crash=f"{last['crash']:.2f}")
                bar.set_postfix(post)
                apply_start_schedule(cfg, self.base_env, self.frames, self.head)
                ckpt_due = self.frames // cfg.checkpoint.every_frames > (self.frames - fpb) // cfg.checkpoint.every_frames
                if ckpt_due or done:
                    ckpt_lib.save_checkpoint(self.run_dir, self.payload(episodes_cut=True), keep=cfg.checkpoint.keep)
                    if not done:
                        self.collector.reset()  # periodic reset: makes resume exact (agents.checkpoint)
                elif self._stop_signal is not None:
                    ckpt_lib.save_checkpoint(self.run_dir, self.payload(episodes_cut=False), keep=cfg.checkpoint.keep)
                if done or self._stop_signal is not None:
                    break
                t_prev = time.perf_counter()
        finally:
            bar.close()
            for s, h in old_handlers.items():
                signal.signal(s, h)
            log.close()
        return {"frames": self.frames, "batches": self.batches, "last_eval": last,
                "stopped_by_signal": self._stop_signal}

    def close(self) -> None:
        self.evaluator.close()
        self.collector.shutdown()
