"""PPO training for AsvDocking with TorchRL: ``agents.train.main(argv)`` (``dockbench train``).

Pipeline (all TorchRL): ``AsvDockingTorchEnv`` (N vessels, one MuJoCo model) →
``TransformedEnv`` [ObservationNorm (initialised from random-action rollouts,
then frozen; saved with the policy), StepCounter, RewardSum] → ``Collector`` →
``GAE`` once per batch → ``ClipPPOLoss`` over shuffled minibatches, Adam.

Threads: ``OMP_WAIT_POLICY=PASSIVE`` is set before torch is imported
(``agents/__init__``: on shared cores torch's busy-waiting threads collapse);
``collector.threads`` (1) torch threads while collecting, ``optim.threads`` (default:
the cores this process may use) while optimising. bf16 autocast of the learner
(``optim.autocast_bf16``) is resolved once per run by ``resolve_autocast_bf16``.

The defaults (``agents.config``) are the shipped policy's recipe.

Usage::

    python -m agents.train [--quick] [--config FILE.json] [--out RUN_DIR] [group.field=value ...]
    python -m agents.train --resume RUN_DIR [--checkpoint FILE] [collector.total_frames=N]

Run dir: ``config.json`` (resolved; its ``resolved`` section holds what the run chose
at start, e.g. whether bf16 autocast ran), ``provenance.json``, ``progress.csv``,
``tb/`` (TensorBoard), ``checkpoints/``, ``eval_starts.json``, ``policy.pt``
(latest evaluated), ``best_policy.pt``, ``curve.png``.
"""

from __future__ import annotations

import os

from common.provenance import parse_cpuinfo
from common.threads import passive_wait, set_threads

passive_wait()  # before torch is imported: it counts only then

import argparse  # noqa: E402
import csv  # noqa: E402
import dataclasses  # noqa: E402
import datetime as _dt  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import random  # noqa: E402
import signal  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

from . import checkpoint as ckpt_lib  # noqa: E402
from .config import TrainConfig, quick_config  # noqa: E402

CSV_FIELDS = ["batch", "frames", "wall_s", "fps", "collect_s", "optim_s", "eval_s", "train_episodes",
              "train_return", "train_success", "train_crash", "train_timeout", "loss_objective", "loss_critic",
              "loss_entropy", "clip_fraction", "kl_approx", "action_std", "lr", "max_start_distance",
              "eval_success", "eval_crash", "eval_timeout", "eval_return", "eval_length"]


# CPU flags of native bf16 matmuls (oneDNN uses them under autocast); without them torch
# emulates bf16 and the learner is ~10x slower (an AVX2 EPYC: 588 vs 6166 frames/s).
NATIVE_BF16_FLAGS = ("avx512_bf16", "amx_bf16")


def cpu_bf16_capabilities() -> dict:
    """{"name", "isa", "native", "flags"}: the CPU's name, torch's vector ISA (e.g. "AVX2"),
    whether it runs bf16 matmuls natively, and which NATIVE_BF16_FLAGS it has.

    From torch's own query (``torch.cpu.get_capabilities``), else /proc/cpuinfo."""
    caps = getattr(torch.cpu, "get_capabilities", None)
    if caps is not None:
        c = caps()
        name = str(c.get("cpu_name", ""))
        flags = {f for f in NATIVE_BF16_FLAGS if c.get(f, False)}
    else:  # older torch: the kernel's flags (same names)
        try:
            text = Path("/proc/cpuinfo").read_text()
        except OSError:
            text = ""
        name, flags = cpuinfo_bf16_flags(text)
    try:
        isa = torch.backends.cpu.get_cpu_capability()
    except AttributeError:
        isa = "unknown ISA"
    import platform

    return {"name": name or platform.processor() or "unknown", "isa": isa, "native": bool(flags),
            "flags": sorted(flags)}


def cpuinfo_bf16_flags(text: str) -> tuple[str, set[str]]:
    """(model name, NATIVE_BF16_FLAGS present) from /proc/cpuinfo's text (first CPU's lines)."""
    name, flags = parse_cpuinfo(text)
    return name, flags & set(NATIVE_BF16_FLAGS)


def resolve_autocast_bf16(requested, caps: dict | None = None) -> tuple[bool, str]:
    """(bf16 autocast on?, one log line saying which and why) for optim.autocast_bf16 =
    "auto" (on only with native bf16), True (forced; the line warns without native bf16),
    False. ``caps``: ``cpu_bf16_capabilities()`` unless given."""
    if not any(type(requested) is type(v) and requested == v for v in ("auto", True, False)):
        raise ValueError(f'optim.autocast_bf16 = {requested!r} is invalid; allowed: "auto", true, false')
    if requested is False:
        return False, "bf16 autocast: off (optim.autocast_bf16=false); fp32 learner"
    caps = cpu_bf16_capabilities() if caps is None else caps
    cpu = f"CPU {caps['name']}"
    if caps["native"]:
        why = f"{cpu} has native bf16: {', '.join(caps['flags'])}"
        how = "auto" if requested == "auto" else "true"
        return True, f"bf16 autocast: on (optim.autocast_bf16={how}; {why}); bf16 learner matmuls"
    lacks = f"{cpu} has no native bf16: {caps['isa']} only, no {' / '.join(NATIVE_BF16_FLAGS)}"
    if requested == "auto":
        return False, f"bf16 autocast: off (optim.autocast_bf16=auto; {lacks}); fp32 learner"
    return True, (f"bf16 autocast: on, forced by optim.autocast_bf16=true; WARNING: {lacks}, so bf16 is "
                  "emulated and the learner runs ~10x slower (optim.autocast_bf16=auto: fp32 here)")


def seed_everything(seed: int) -> None:
    """The one place seeds are set: Python, NumPy, torch (the env's vessels via ``env.set_seed``)."""
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def rng_state(base_env) -> dict:
    return {"python": random.getstate(), "numpy": np.random.get_state(), "torch": torch.get_rng_state(),
            "vessels": base_env.rng_state(), "replay_starts": base_env.replay_state()}


def set_rng_state(base_env, state: dict) -> None:
    random.setstate(state["python"])
    np.random.set_state(state["numpy"])
    torch.set_rng_state(state["torch"])
    base_env.set_rng_state(state["vessels"])
    if "replay_starts" in state:
        base_env.set_replay_state(state["replay_starts"])


def load_init_policy(cfg: TrainConfig):
    """The warm-start policy (``agents.load_policy``: validated, old-file defaults applied),
    checked against the run's config."""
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


def curriculum_distance(cfg: TrainConfig, frames: int) -> float:
    full = float(cfg.env.kwargs.get("max_start_distance", 400.0))
    if cfg.env.curriculum_frames <= 0:
        return full
    frac = min(1.0, frames / cfg.env.curriculum_frames)
    return cfg.env.curriculum_start_distance + frac * (full - cfg.env.curriculum_start_distance)


def berth_start_schedule(cfg: TrainConfig, frames: int) -> tuple[np.ndarray, float, float]:
    """(vessel mask, radius m, heading spread rad) of the reverse curriculum's berth starts:
    the first ``near_start_fraction`` of the vessels start at rest near the berth, the
    radius growing from ``near_start_radius0`` to ``near_start_distance`` and the heading
    spread from ``near_start_heading0`` to ±180° over ``near_curriculum_frames``."""
    e = cfg.env
    mask = np.zeros(e.num_envs, dtype=bool)
    mask[: int(round(e.near_start_fraction * e.num_envs))] = True
    frac = 1.0 if e.near_curriculum_frames <= 0 else min(1.0, frames / e.near_curriculum_frames)
    radius = e.near_start_radius0 + frac * (e.near_start_distance - e.near_start_radius0)
    spread = math.radians(e.near_start_heading0 + frac * (180.0 - e.near_start_heading0))
    return mask, radius, spread


def apply_start_schedule(cfg: TrainConfig, base_env, frames: int, head=None) -> None:
    """Every schedule that depends on frames: start distances, berth starts, the std cap."""
    base_env.set_max_start_distance(start_distances(cfg, frames))
    if head is not None:
        head.max_log_std = log_std_cap(cfg, frames)
    if cfg.env.berth_starts:
        base_env.set_berth_starts(*berth_start_schedule(cfg, frames))
    base_env.set_training_box(training_box(cfg, frames))
    e = cfg.env
    if e.replay_fraction > 0 and frames >= e.replay_after_frames:
        k0 = int(round(e.near_start_fraction * e.num_envs))
        mask = np.zeros(e.num_envs, dtype=bool)
        mask[k0: k0 + int(round(e.replay_fraction * e.num_envs))] = True
        record = np.ones(e.num_envs, dtype=bool)
        record[:k0] = False  # near starts are not the hard ones
        base_env.set_replay_starts(mask, e.replay_capacity, record)
    if e.slip_start_fraction > 0 and frames >= e.slip_after_frames:
        k0 = int(round(e.near_start_fraction * e.num_envs)) + int(round(e.replay_fraction * e.num_envs))
        mask = np.zeros(e.num_envs, dtype=bool)
        mask[k0: k0 + int(round(e.slip_start_fraction * e.num_envs))] = True
        base_env.set_slip_starts(mask)


def training_box(cfg: TrainConfig, frames: int) -> tuple[float, float, float] | None:
    """The docking box of training after ``frames`` (m, rad, m/s): from (box_position0,
    box_heading0, box_speed0) shrinking linearly to the env's own over box_curriculum_frames,
    then None (the env's box alone)."""
    e = cfg.env
    if e.box_curriculum_frames <= 0 or frames >= e.box_curriculum_frames:
        return None
    from envs.task import DockingTask

    t = DockingTask(**e.task)
    frac = frames / e.box_curriculum_frames
    lerp = lambda a, b: a + frac * (b - a)  # noqa: E731
    return (lerp(e.box_position0, t.position_tolerance), lerp(math.radians(e.box_heading0), t.heading_tolerance),
            lerp(e.box_speed0, t.speed_tolerance))


def log_std_cap(cfg: TrainConfig, frames: int) -> float:
    """Upper bound on the actor's log std after ``frames`` (loss.std_anneal_*; 2.0 = no cap)."""
    c = cfg.loss
    if c.std_anneal_frames <= 0:
        return 2.0
    frac = min(1.0, max(0.0, (frames - c.std_anneal_start) / c.std_anneal_frames))
    return c.init_log_std + frac * (c.final_log_std - c.init_log_std)


def start_distances(cfg: TrainConfig, frames: int) -> np.ndarray:
    """Per-vessel max start distance: the curriculum's, except that the first
    ``near_start_fraction`` of the vessels always start within ``near_start_distance``
    (the final approach keeps being practised once the curriculum has moved out)."""
    n = cfg.env.num_envs
    out = np.full(n, curriculum_distance(cfg, frames))
    k = int(round(cfg.env.near_start_fraction * n))
    out[:k] = min(cfg.env.near_start_distance, out[0])
    return out


class Trainer:
    """Everything of one run; ``run()`` trains to ``collector.total_frames``."""

    def __init__(self, cfg: TrainConfig, run_dir: Path, resume_payload: dict | None = None,
                 command: str | None = None):
        from tensordict.nn import set_composite_lp_aggregate
        from torchrl.collectors import Collector
        from torchrl.envs import Compose, ObservationNorm, RewardSum, StepCounter, TransformedEnv
        from torchrl.objectives import ClipPPOLoss
        from torchrl.objectives.value import GAE

        from .evaluate import Evaluator, draw_starts
        from .shaping import DockingShaping, ShapingParams
        from .models import make_actor, make_critic
        from .torchrl_env import AsvDockingTorchEnv

        set_composite_lp_aggregate(False).set()
        torch.distributions.Distribution.set_default_validate_args(False)  # TanhNormal.log_prob fails with validation on
        self.cfg, self.run_dir, self.command = cfg, Path(run_dir), command
        # Once per run (a resumed run resolves again, on the machine it resumes on).
        self.autocast_bf16, line = resolve_autocast_bf16(cfg.optim.autocast_bf16)
        print(line, file=sys.stderr, flush=True)
        self.resolved = {"optim.autocast_bf16": {"requested": cfg.optim.autocast_bf16, "used": self.autocast_bf16,
                                                 "why": line}}
        set_threads(cfg.collector.threads)
        seed_everything(cfg.seed)

        from .config import training_dwell_box, training_task

        # The training env may dock only in a tighter box (env.train_box_*); evaluation uses env.task.
        self.base_env = AsvDockingTorchEnv(cfg.env.num_envs, cfg.env.env_id, kwargs=cfg.env.kwargs,
                                           task=training_task(cfg.env))
        if cfg.env.train_dwell_steps:
            self.base_env.set_dwell(cfg.env.train_dwell_steps, training_dwell_box(cfg.env))
        self.base_env.set_seed(cfg.seed)
        self.obs_norm = ObservationNorm(in_keys=["observation"], standard_normal=True)
        # RewardSum first: logged returns are the env's raw reward (before shaping);
        # DockingShaping before ObservationNorm: it reads raw observations.
        transforms = [RewardSum()]
        shaping = ShapingParams(**cfg.env.shaping)
        if shaping.active:
            harbour = self.base_env.vec.chunks[0].sim.harbour
            transforms.append(DockingShaping(shaping, harbour.name, harbour.berth_index))
        transforms += [self.obs_norm, StepCounter()]
        if cfg.env.action_map != "env":
            from .torchrl_env import ActionMap

            transforms.append(ActionMap(cfg.env.action_map))
        self.env = TransformedEnv(self.base_env, Compose(*transforms))
        warm = None
        if resume_payload is None and cfg.checkpoint.init_policy:
            warm = load_init_policy(cfg)
            self.obs_norm.loc = warm.module.loc.clone()
            self.obs_norm.scale = warm.module.scale.clone()
        elif resume_payload is None:
            self.obs_norm.init_stats(num_iter=cfg.env.obs_norm_steps * cfg.env.num_envs, reduce_dim=(0, 1),
                                     cat_dim=1)
            with torch.no_grad():
                self.obs_norm.scale.clamp_(min=cfg.env.obs_std_floor)
                from envs.episodes import OBS_NAMES
                for name, cap in cfg.env.obs_scale_max.items():
                    if name not in OBS_NAMES:
                        raise ValueError(f"env.obs_scale_max: unknown feature {name!r}; allowed: {list(OBS_NAMES)}")
                    i = OBS_NAMES.index(name)
                    self.obs_norm.scale[i] = min(float(self.obs_norm.scale[i]), float(cap))
                for name, loc in cfg.env.obs_loc_fixed.items():
                    self.obs_norm.loc[OBS_NAMES.index(name)] = float(loc)
        else:
            self.obs_norm.loc = resume_payload["obs_loc"].clone()
            self.obs_norm.scale = resume_payload["obs_scale"].clone()

        self.actor = make_actor(cfg.loss.hidden, cfg.loss.init_log_std, symlog=cfg.env.obs_symlog,
                                state_std=cfg.loss.state_std)
        self.head = self.actor.module[0].module  # GaussianHead
        self.critic = make_critic(cfg.loss.hidden, symlog=cfg.env.obs_symlog)
        if warm is not None:
            self.head.mlp.load_state_dict(warm.module.mlp.state_dict())
        td = self.env.fake_tensordict()  # materialise shapes
        with torch.no_grad():
            self.actor(td)
            self.critic(td)
        self.gae = GAE(gamma=cfg.loss.gamma, lmbda=cfg.loss.lmbda, value_network=self.critic, average_gae=False)
        ent = cfg.loss.entropy_coeff
        self.loss = ClipPPOLoss(self.actor, self.critic, clip_epsilon=cfg.loss.clip_epsilon,
                                entropy_bonus=ent > 0, entropy_coeff=ent if ent > 0 else None,
                                critic_coeff=cfg.loss.critic_coeff, loss_critic_type=cfg.loss.loss_critic_type,
                                normalize_advantage=cfg.loss.normalize_advantage, functional=False)
        self.optim = torch.optim.Adam(self.loss.parameters(), lr=cfg.optim.lr, eps=cfg.optim.eps)
        self._actor_params = list(self.actor.parameters())
        self._critic_params = list(self.critic.parameters())
        self.collector = Collector(self.env, self.actor, frames_per_batch=cfg.collector.frames_per_batch,
                                   total_frames=-1, auto_register_policy_transforms=False)

        self.frames, self.batches, self.wall_prev = (0 if warm is None else int(warm.info["frames"])), 0, 0.0
        self.history: list[dict] = []
        self.best_score = -math.inf
        if resume_payload is not None:
            self.loss.load_state_dict(resume_payload["loss_state"])
            self.optim.load_state_dict(resume_payload["optim_state"])
            self.frames, self.batches = int(resume_payload["frames"]), int(resume_payload["batches"])
            self.wall_prev = float(resume_payload.get("wall_s", 0.0))
            self.history = list(resume_payload.get("history", []))
            self.best_score = float(resume_payload.get("best_score", -math.inf))
            apply_start_schedule(cfg, self.base_env, self.frames, getattr(self, 'head', None))
            set_rng_state(self.base_env, resume_payload["rng"])
            self.collector.reset()  # what the uninterrupted run did right after writing this checkpoint

        # Fixed evaluation starts (the full start distribution, not the curriculum's).
        eval_path = self.run_dir / "eval_starts.json"
        if eval_path.is_file():
            starts = np.array(json.loads(eval_path.read_text())["starts"])
        else:
            starts = draw_starts(cfg.env.env_id, cfg.logging.eval_episodes, cfg.logging.eval_seed,
                                 cfg.env.kwargs, cfg.env.task)
            from common.io import write_json
            write_json(eval_path, {"env_id": cfg.env.env_id, "seed": cfg.logging.eval_seed,
                                   "rule": "start k = gymnasium.make(env_id).reset(seed=seed + k)",
                                   "starts": starts.tolist()})
        self.evaluator = Evaluator(cfg.env.env_id, starts, cfg.env.kwargs, cfg.env.task, batch=64)
        self._stop_signal: int | None = None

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
        cfg = self.cfg
        set_threads(cfg.optim.threads)
        lr = cfg.optim.lr * (max(0.0, 1.0 - self.frames / cfg.collector.total_frames) if cfg.optim.anneal_lr else 1.0)
        for group in self.optim.param_groups:
            group["lr"] = lr
        with torch.no_grad():
            self.gae(batch)
        # Only what ClipPPOLoss reads once advantages exist: minibatch indexing then copies
        # 5 entries instead of the whole rollout (next obs, transforms' keys, collector ids).
        keys = self.loss.tensor_keys
        data = batch.select("observation", keys.action, keys.sample_log_prob, keys.advantage,
                            keys.value_target).reshape(-1)
        n = data.shape[0]
        sums: dict[str, float] = {}
        steps = 0
        for _ in range(cfg.optim.epochs):
            perm = torch.randperm(n)
            for idx in perm.split(cfg.optim.minibatch_size):
                with torch.autocast("cpu", dtype=torch.bfloat16, enabled=self.autocast_bf16):
                    out = self.loss(data[idx])
                total = out["loss_objective"] + out["loss_critic"]
                if "loss_entropy" in out.keys():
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
                    if k in out.keys():
                        sums[k] = sums.get(k, 0.0) + float(out[k].detach().mean())
                steps += 1
        set_threads(cfg.collector.threads)
        stats = {k: v / steps for k, v in sums.items()}
        stats["lr"] = lr
        with torch.no_grad():  # σ averaged over the batch's states (one vector unless loss.state_std)
            _, scale = self.head(data["observation"][:4096])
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
        from common.provenance import git_revision

        from .policy import save_policy

        vec_cfg = dataclasses.asdict(self.base_env.vec.config)
        save_policy(path, self.head.mlp, self.obs_norm.loc, self.obs_norm.scale, env_id=self.cfg.env.env_id,
                    env_config=vec_cfg, train_config=self.saved_config(), frames=self.frames,
                    git_revision=git_revision(), evaluation=evaluation, command=self.command,
                    symlog=self.cfg.env.obs_symlog, action_map=self.cfg.env.action_map)

    def evaluate(self) -> dict:
        res = self.evaluator.run(self.numpy_policy())
        summary = {"frames": self.frames, "success": res["success_rate"], "crash": res["crash_rate"],
                   "timeout": res["timeout_rate"], "return": res["mean_return"], "length": res["mean_length"],
                   "episodes": res["episodes"], "wall_s": res["wall_s"]}
        self.history.append(summary)
        self.export_policy(self.run_dir / "policy.pt", summary)
        # Every evaluated policy is kept (~0.7 MB each): the best by another criterion can be shipped later.
        self.export_policy(self.run_dir / "policies" / f"policy_{self.frames:012d}.pt", summary)
        score = summary["success"] - summary["crash"]
        if score >= self.best_score:
            self.best_score = score
            self.export_policy(self.run_dir / "best_policy.pt", summary)
        return summary

    # ------------------------------------------------------------------- logs
    def _open_logs(self, resumed: bool):
        csv_path = self.run_dir / "progress.csv"
        rows = []
        if resumed and csv_path.is_file():
            with open(csv_path, newline="") as fh:
                rows = [r for r in csv.DictReader(fh) if int(float(r["frames"])) <= self.frames]
        fh = open(csv_path, "w", newline="")
        writer = csv.DictWriter(fh, fieldnames=CSV_FIELDS)
        writer.writeheader()
        writer.writerows(rows)
        fh.flush()
        self._csv_fh, self._csv = fh, writer
        self._tb = None
        if self.cfg.logging.tensorboard:
            from torch.utils.tensorboard import SummaryWriter
            self._tb = SummaryWriter(str(self.run_dir / "tb"), purge_step=self.batches + 1 if resumed else None)

    def _log(self, row: dict) -> None:
        self._csv.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items() if k in CSV_FIELDS})
        self._csv_fh.flush()
        if self._tb is not None:
            for k, v in row.items():
                if k not in ("batch", "frames") and isinstance(v, (int, float)) and math.isfinite(v):
                    self._tb.add_scalar(k, v, self.batches)

    def _on_signal(self, signum, _frame):
        self._stop_signal = signum

    # -------------------------------------------------------------------- run
    def run(self, resumed: bool = False) -> dict:
        from tqdm import tqdm

        cfg = self.cfg
        self._t0 = time.perf_counter()
        self._open_logs(resumed)
        old_handlers = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        bar = tqdm(total=cfg.collector.total_frames, initial=self.frames, unit="fr", dynamic_ncols=True,
                   disable=not cfg.logging.progress_bar, smoothing=0.1)
        fpb = cfg.collector.frames_per_batch
        last = {}
        try:
            apply_start_schedule(cfg, self.base_env, self.frames, getattr(self, 'head', None))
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
                    self._plot()
                row["wall_s"] = self.wall_prev + time.perf_counter() - self._t0
                self._log(row)
                bar.update(fpb)
                post = {"fps": f"{row['fps']:.0f}"}
                if "train_return" in row:
                    post["ret"] = f"{row['train_return']:.1f}"
                if last:
                    post.update(succ=f"{last['success']:.2f}", crash=f"{last['crash']:.2f}")
                bar.set_postfix(post)
                apply_start_schedule(cfg, self.base_env, self.frames, getattr(self, 'head', None))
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
            self._csv_fh.close()
            if self._tb is not None:
                self._tb.close()
        return {"frames": self.frames, "batches": self.batches, "last_eval": last,
                "stopped_by_signal": self._stop_signal}

    def _plot(self) -> None:
        try:
            import matplotlib
            matplotlib.use("Agg")
            import matplotlib.pyplot as plt
        except ImportError:
            return
        if not self.history:
            return
        f = [h["frames"] / 1e6 for h in self.history]
        fig, ax = plt.subplots(1, 2, figsize=(10, 3.6))
        ax[0].plot(f, [h["success"] for h in self.history], label="docked")
        ax[0].plot(f, [h["crash"] for h in self.history], label="crashed")
        ax[0].plot(f, [h["timeout"] for h in self.history], label="timeout")
        ax[0].set_xlabel("frames (M)")
        ax[0].set_ylabel(f"rate, deterministic policy, {self.history[-1]['episodes']} fixed starts")
        ax[0].set_ylim(-0.02, 1.02)
        ax[0].legend()
        ax[1].plot(f, [h["return"] for h in self.history])
        ax[1].set_xlabel("frames (M)")
        ax[1].set_ylabel("mean evaluation return")
        fig.suptitle(f"PPO on {self.cfg.env.env_id} (seed {self.cfg.seed})")
        fig.tight_layout()
        from common.io import atomic_path

        try:
            with atomic_path(self.run_dir / "curve.png") as tmp:
                fig.savefig(tmp, format="png", dpi=100)
        finally:
            plt.close(fig)

    def close(self) -> None:
        self.evaluator.close()
        self.collector.shutdown()


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="dockbench train", description="Train the PPO docking agent (TorchRL).")
    p.add_argument("--quick", action="store_true", help="a few thousand frames end to end (smoke test)")
    p.add_argument("--config", help="JSON config file (TrainConfig.to_dict layout; missing fields = defaults)")
    p.add_argument("--out", help="run directory (default runs/ppo-<UTC time>-seed<seed>)")
    p.add_argument("--resume", metavar="RUN_DIR", help="continue RUN_DIR from its latest checkpoint")
    p.add_argument("--checkpoint", metavar="FILE", help="with --resume: this checkpoint instead of the latest")
    p.add_argument("overrides", nargs="*", help="group.field=value, e.g. optim.lr=1e-4 collector.total_frames=6e6")
    return p


def main(argv: list[str] | None = None) -> int:
    import shlex

    from common.io import write_json
    from common.provenance import provenance

    args = _parser().parse_args(argv)
    command = " ".join(shlex.quote(a) for a in ["dockbench", "train", *(sys.argv[1:] if argv is None else argv)])
    payload = None
    if args.resume:
        run_dir = Path(args.resume)
        if args.quick or args.config:
            raise SystemExit("--resume takes the run's own config.json; only overrides may change it "
                             "(e.g. collector.total_frames=...)")
        if args.checkpoint:
            path, sha = Path(args.checkpoint), None
        else:
            path, sha = ckpt_lib.latest_checkpoint(run_dir)
        try:
            payload = ckpt_lib.load_checkpoint(path, sha)
        except ckpt_lib.CorruptCheckpointError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        cfg = TrainConfig.from_dict(payload["config"])
        changed = cfg.override(args.overrides) if args.overrides else cfg
        # Also the std schedule: a documented continuation with a lower exploration noise.
        allowed = {"collector.total_frames", "logging.progress_bar", "logging.eval_every_frames",
                   "checkpoint.every_frames", "checkpoint.keep", "loss.std_anneal_start",
                   "loss.std_anneal_frames", "loss.final_log_std"}
        for item in args.overrides:
            if item.split("=", 1)[0] not in allowed:
                raise SystemExit(f"on --resume only {sorted(allowed)} may be overridden, got {item!r}")
        cfg = changed.validate()
    else:
        cfg = resolve_config(args.quick, args.config, args.overrides)
        stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%d-%H%M%S")
        run_dir = Path(args.out) if args.out else Path("runs") / f"ppo-{stamp}-seed{cfg.seed}"
        if (run_dir / "checkpoints").exists() and ckpt_lib.list_checkpoints(run_dir):
            raise SystemExit(f"{run_dir} already holds checkpoints; use --resume {run_dir} or another --out")
    run_dir.mkdir(parents=True, exist_ok=True)
    trainer = Trainer(cfg, run_dir, payload, command=command)
    try:
        write_json(run_dir / "config.json", trainer.saved_config())
        prov = provenance(["dockbench", "train", *(sys.argv[1:] if argv is None else argv)],
                          torch_threads={"collect": cfg.collector.threads, "optimise": cfg.optim.threads},
                          autocast_bf16=trainer.autocast_bf16, omp_wait_policy=os.environ.get("OMP_WAIT_POLICY"))
        write_json(run_dir / ("provenance_resume.json" if payload else "provenance.json"), prov)
        result = trainer.run(resumed=payload is not None)
    finally:
        trainer.close()
    print(json.dumps({"run_dir": str(run_dir), **result}, default=float))
    return 0


def resolve_config(quick: bool = False, config_file: str | None = None, overrides: list[str] = ()) -> TrainConfig:
    """Defaults (or ``--quick``'s), then the JSON file's fields, then ``group.field=value`` overrides."""
    cfg = quick_config() if quick else TrainConfig()
    if config_file:
        try:
            given = json.loads(Path(config_file).read_text())
        except json.JSONDecodeError as exc:
            raise ValueError(f"config file {config_file} is not valid JSON: {exc}") from None
        if not isinstance(given, dict):
            raise ValueError(f"config file {config_file} must hold a JSON object")
        cfg = TrainConfig.from_dict(_merge(cfg.to_dict(), given))
    return cfg.override(list(overrides)).validate()


def _merge(base: dict, new: dict) -> dict:
    out = dict(base)
    for k, v in new.items():
        out[k] = _merge(base[k], v) if isinstance(v, dict) and isinstance(base.get(k), dict) and k not in ("kwargs", "task") else v
    return out


if __name__ == "__main__":
    sys.exit(main())
