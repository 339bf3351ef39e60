"""The training schedules: pure functions of the config and the frames trained so far.

Training calls ``apply_start_schedule`` at every batch boundary (and when a run resumes),
so every schedule is a function of the frame count alone and a resumed run picks up
exactly where the uninterrupted one was. Evaluation never sees any of them: it uses the
env's full start distribution and docking box.

The vessels of the batched env are split by index into groups, in this order:
``[near starts | failure replay | slip starts | the env's own sampler]``, each group's size
its fraction of ``env.num_envs``, rounded; with ``env.mix``, the same split is made within
each model of 16 vessels, so that every variant gets each kind of start.

======================  =============================================================================
schedule                over training (config; the shipped recipe's values)
======================  =============================================================================
curriculum_distance     the maximum start distance grows linearly from env.curriculum_start_distance
                        (80 m) to the env's (400 m) over env.curriculum_frames (1.5 M), then stays
start_distances         per vessel: the near starts (env.near_start_fraction 0.25) stay within
                        env.near_start_distance (60 m), the others follow curriculum_distance
berth_start_schedule    off (env.berth_starts); when on, the near starts start at rest near the
                        berth, radius env.near_start_radius0 (15 m) → 60 m and heading spread
                        ±env.near_start_heading0 (30°) → ±180° over env.near_curriculum_frames
replay_starts           from env.replay_after_frames (1.5 M) on, the replay group
                        (env.replay_fraction 0.15) restarts from recent failed episodes' starts
slip_starts             from env.slip_after_frames (1.5 M) on, the slip group
                        (env.slip_start_fraction 0.5) starts behind the piers
training_box            off (env.box_curriculum_frames 0); when on, a docking box of
                        env.box_position0 / box_heading0 / box_speed0 shrinks linearly to the
                        env's over env.box_curriculum_frames, then None (the env's box alone)
log_std_cap             off (loss.std_anneal_frames 0: 2.0, no cap); when on, the cap on the
                        actor's log σ falls from loss.init_log_std to loss.final_log_std
learning_rate           optim.lr (3e-4), with optim.anneal_lr linear to 0 over total_frames (6 M)
======================  =============================================================================
"""

from __future__ import annotations

import math

import numpy as np

from .config import MIX_HULLS, TrainConfig


def _groups(cfg: TrainConfig, n: int) -> dict[str, slice]:
    """The indices of the near-start, replay and slip groups among ``n`` vessels."""
    e = cfg.env
    near = int(round(e.near_start_fraction * n))
    replay = near + int(round(e.replay_fraction * n))
    slip = replay + int(round(e.slip_start_fraction * n))
    return {"near": slice(0, near), "replay": slice(near, replay), "slip": slice(replay, slip)}


def _group_mask(cfg: TrainConfig, group: str) -> np.ndarray:
    """The group's vessels. With ``env.mix`` the split is made within every model, so each
    variant gets its share of near, replay and slip starts."""
    n = MIX_HULLS if cfg.env.mix else cfg.env.num_envs
    mask = np.zeros(n, dtype=bool)
    mask[_groups(cfg, n)[group]] = True
    return np.tile(mask, cfg.env.num_envs // n)


def curriculum_distance(cfg: TrainConfig, frames: int) -> float:
    """The curriculum's maximum start distance (m) after ``frames``."""
    full = float(cfg.env.kwargs.overrides().get("max_start_distance", 400.0))
    if cfg.env.curriculum_frames <= 0:
        return full
    frac = min(1.0, frames / cfg.env.curriculum_frames)
    return cfg.env.curriculum_start_distance + frac * (full - cfg.env.curriculum_start_distance)


def start_distances(cfg: TrainConfig, frames: int) -> np.ndarray:
    """Per-vessel max start distance: the curriculum's, except that the near-start group
    always starts within ``near_start_distance`` (the final approach keeps being practised
    once the curriculum has moved out)."""
    out = np.full(cfg.env.num_envs, curriculum_distance(cfg, frames))
    out[_group_mask(cfg, "near")] = min(cfg.env.near_start_distance, out[0])
    return out


def berth_start_schedule(cfg: TrainConfig, frames: int) -> tuple[np.ndarray, float, float]:
    """(vessel mask, radius m, heading spread rad) of the reverse curriculum's berth starts:
    the near-start group starts at rest near the berth, the radius growing from
    ``near_start_radius0`` to ``near_start_distance`` and the heading spread from
    ``near_start_heading0`` to ±180° over ``near_curriculum_frames``."""
    e = cfg.env
    mask = _group_mask(cfg, "near")
    frac = 1.0 if e.near_curriculum_frames <= 0 else min(1.0, frames / e.near_curriculum_frames)
    radius = e.near_start_radius0 + frac * (e.near_start_distance - e.near_start_radius0)
    spread = math.radians(e.near_start_heading0 + frac * (180.0 - e.near_start_heading0))
    return mask, radius, spread


def replay_starts(cfg: TrainConfig, frames: int) -> tuple[np.ndarray, np.ndarray] | None:
    """(replaying vessels, recorded vessels) of failure replay after ``frames``, or None while
    it is off. Every vessel but the near starts records its failures: the hard starts are
    the far ones."""
    e = cfg.env
    if not (e.replay_fraction > 0 and frames >= e.replay_after_frames):
        return None
    return _group_mask(cfg, "replay"), ~_group_mask(cfg, "near")


def slip_starts(cfg: TrainConfig, frames: int) -> np.ndarray | None:
    """The vessels that start behind the piers after ``frames``, or None while it is off."""
    e = cfg.env
    if not (e.slip_start_fraction > 0 and frames >= e.slip_after_frames):
        return None
    return _group_mask(cfg, "slip")


def training_box(cfg: TrainConfig, frames: int) -> tuple[float, float, float] | None:
    """The docking box of training after ``frames`` (m, rad, m/s): from (box_position0,
    box_heading0, box_speed0) shrinking linearly to the env's own over box_curriculum_frames,
    then None (the env's box alone)."""
    e = cfg.env
    if e.box_curriculum_frames <= 0 or frames >= e.box_curriculum_frames:
        return None
    from envs.task import DockingTask

    t = DockingTask(**e.task.overrides())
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


def learning_rate(cfg: TrainConfig, frames: int) -> float:
    """Adam's learning rate for the batch that follows ``frames``."""
    o = cfg.optim
    return o.lr * (max(0.0, 1.0 - frames / cfg.collector.total_frames) if o.anneal_lr else 1.0)


def apply_start_schedule(cfg: TrainConfig, base_env, frames: int, head=None) -> None:
    """Set every frame-dependent schedule on the training env (an ``AsvDockingTorchEnv``)
    and, if given, the actor's ``GaussianHead``: start distances, the log-std cap, berth
    starts, the training box, failure replay and slip starts."""
    base_env.set_max_start_distance(start_distances(cfg, frames))
    if head is not None:
        head.max_log_std = log_std_cap(cfg, frames)
    if cfg.env.berth_starts:
        base_env.set_berth_starts(*berth_start_schedule(cfg, frames))
    base_env.set_training_box(training_box(cfg, frames))
    replay = replay_starts(cfg, frames)
    if replay is not None:
        base_env.set_replay_starts(replay[0], cfg.env.replay_capacity, replay[1])
    slip = slip_starts(cfg, frames)
    if slip is not None:
        base_env.set_slip_starts(slip)
