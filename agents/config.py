"""One typed, grouped configuration for PPO training, saved resolved (JSON) with every run.

Groups: ``env``, ``collector``, ``optim``, ``loss``, ``logging``, ``checkpoint`` and a
top-level ``seed`` (the only seed: Python, NumPy, torch and the vessels' start
generators all derive from it, see ``agents.seeding``).

The defaults are the recipe of the shipped policy (``agents/trained/config.json``): plain
``dockbench train`` trains it, and ``seed=43`` is the shipped run's seed.
Options the recipe leaves off (berth starts, box curriculum, std anneal, state-dependent
std, warm start) are alternatives for experiments; ``agents/README.md`` says what each does
and what it gave (``results/ppo/README.md`` holds the runs).

Overrides on the command line are ``group.field=value`` (value parsed as JSON,
else taken as a string), e.g. ``optim.lr=1e-4 env.num_envs=32``. A JSON object merges into
an object-valued field (``env.shaping={"k_linger": 0.05}`` changes k_linger only), and one
field of it can be set alone: ``env.shaping.k_linger=0.05``, ``env.task.r_crashed=-100``.

``env.kwargs``, ``env.task`` and ``env.shaping`` are typed (``DockingOverrides``,
``TaskWeights``, ``agents.shaping.ShapingParams``) and saved as JSON objects: the first two
hold only the fields they set (unset = the env's value), shaping holds every weight.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import typing
from dataclasses import dataclass, field
from pathlib import Path

from common.threads import available_cores

if typing.TYPE_CHECKING:
    from .shaping import ShapingParams


def parse_assignment(item: str, form: str = "key=value") -> tuple[str, object]:
    """``key=value`` → (key, value): the value as JSON, else the bare string (command-line overrides)."""
    if "=" not in item:
        raise ValueError(f"override {item!r} must look like {form}")
    key, raw = item.split("=", 1)
    try:
        return key, json.loads(raw)
    except json.JSONDecodeError:
        return key, raw


def read_config_file(path: str | Path):
    """The parsed JSON of a config file; ValueError naming the file if it is not JSON."""
    try:
        return json.loads(Path(path).read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"config file {path} is not valid JSON: {exc}") from None


@dataclass(frozen=True)
class _EnvOverrides:
    """Keyword overrides of an env dataclass: a field left None keeps the env's own value."""

    where: typing.ClassVar[str] = ""  # the config field that holds it, for error messages
    # Fields whose env value may itself be None: an explicit null for them would be ambiguous.
    nullable: typing.ClassVar[tuple[str, ...]] = ()

    def __post_init__(self) -> None:
        hints = typing.get_type_hints(type(self))
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if value is not None:
                inner = next(a for a in typing.get_args(hints[f.name]) if a is not type(None))
                object.__setattr__(self, f.name, _coerce(inner, value, f"{self.where}.{f.name}"))

    def overrides(self) -> dict:
        """The fields that are set, as keyword arguments."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if getattr(self, f.name) is not None}

    def to_dict(self) -> dict:
        """``overrides()`` as JSON values (pairs as lists)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in self.overrides().items()}

    @classmethod
    def from_dict(cls, data, where: str):
        if isinstance(data, dict):
            for name in cls.nullable:
                if name in data and data[name] is None:
                    raise ValueError(f"{where}.{name}: null is ambiguous here (the env's value may itself be "
                                     f"None); leave the field out for the variant's value, or pick an env_id")
        return _from_dict(cls, data, where)


@dataclass(frozen=True)
class DockingOverrides(_EnvOverrides):
    """``envs.episodes.DockingConfig`` fields training overrides on top of the variant's
    (``envs.VARIANTS[env_id]``); None = the variant's value. The task is ``EnvConfig.task``."""

    where: typing.ClassVar[str] = "env.kwargs"
    nullable: typing.ClassVar[tuple[str, ...]] = ("berth", "current_speed_range", "current_direction_range",
                                                  "wind_speed_range", "wind_direction_range")

    harbour: str | None = None
    frame_skip: int | None = None
    max_episode_steps: int | None = None
    max_start_distance: float | None = None
    min_start_distance: float | None = None
    start_clearance: float | None = None
    max_start_surge: float | None = None
    max_start_sway: float | None = None
    max_start_yaw_rate: float | None = None
    current_speed: float | None = None
    current_direction: float | None = None
    wind_speed: float | None = None
    wind_direction: float | None = None
    sensor_range: float | None = None
    berth: str | None = None
    current_speed_range: tuple[float, float] | None = None
    current_direction_range: tuple[float, float] | None = None
    wind_speed_range: tuple[float, float] | None = None
    wind_direction_range: tuple[float, float] | None = None
    wind_gusts: bool | None = None
    position_noise: float | None = None
    heading_noise: float | None = None
    heading_bias: float | None = None
    velocity_noise: float | None = None
    yaw_rate_noise: float | None = None
    observation_delay: int | None = None
    actuator_fault: str | None = None
    fault_azimuth: str | None = None


@dataclass(frozen=True)
class TaskWeights(_EnvOverrides):
    """``envs.task.DockingTask`` reward weights training overrides; None = the env's value.
    The tolerances and the operating area are not here: evaluation must use the env's
    (training's tighter box is ``EnvConfig.train_box_position``)."""

    where: typing.ClassVar[str] = "env.task"

    c_progress: float | None = None
    c_heading: float | None = None
    heading_length: float | None = None
    c_speed: float | None = None
    berth_speed: float | None = None
    braking_time: float | None = None
    c_proximity: float | None = None
    proximity_length: float | None = None
    c_effort: float | None = None
    c_time: float | None = None
    r_docked: float | None = None
    r_crashed: float | None = None
    r_left_area: float | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        from envs.task import DockingTask

        try:
            DockingTask(**self.overrides())
        except ValueError as exc:
            raise ValueError(f"{self.where}: {exc}") from None


def _recipe_shaping() -> "ShapingParams":
    from .shaping import ShapingParams

    return ShapingParams(offset=0.0, k_dist=0.0, k_heading=1.0, k_speed=0.5, length=20.0,
                         k_near=0.4, near_length=15.0, k_obstacle=2.0, obstacle_length=5.0,
                         k_linger=0.03, linger_length=20.0, k_closing=0.1, closing_time=10.0,
                         k_geodesic=0.2, geodesic_margin=30.0, geodesic_penalty=2.0,
                         geodesic_margin_kinds="pier", geodesic_line_of_sight=1.0)


@dataclass
class EnvConfig:
    """Which environment and how many vessels step together in the batched env."""

    env_id: str = "AsvDocking-v0"
    num_envs: int = 128  # vessels stepped together (AsvDockingVectorEnv, 16 hulls per MuJoCo model)
    # Domain randomisation: registered ids, or levels ("easy", "medium", "hard": their ids that
    # are not held out), whose settings the env's MuJoCo models take in turn, one whole model
    # of 16 vessels each (envs.make_mixed_vec); num_envs must be a multiple of 16 x the ids.
    # [] = env_id alone. Evaluation in training then splits its episodes evenly across them.
    mix: list = field(default_factory=list)
    kwargs: DockingOverrides = field(default_factory=DockingOverrides)  # DockingConfig fields, e.g. max_episode_steps
    # c_proximity 0.01 (the env's 0.05): at 0.05 the per-step quay-proximity penalty (~0.03/step
    # running along the quay 20 m from the berth) outweighs the progress reward of a slow final approach.
    # c_progress 0: the env's straight-line progress reward is replaced by the geodesic pull below.
    task: TaskWeights = field(default_factory=lambda: TaskWeights(c_proximity=0.01, c_progress=0.0))
    # ShapingParams() (every weight 0) = none: an aligned, slow approach to the berth point;
    # the pull towards it is geodesic (k_geodesic: round the piers, the straight line wherever
    # the berth is in sight) instead of straight-line (k_dist 0); a linger cost far out and a
    # closing-speed cost towards obstacles (agents/README.md says why each). A saved config's
    # shaping object names the fields it sets; the others take ShapingParams' defaults.
    shaping: ShapingParams = field(default_factory=_recipe_shaping)
    obs_norm_steps: int = 128  # random-action rollout steps (x num_envs) that initialise ObservationNorm
    obs_std_floor: float = 0.05  # lower bound on each feature's std (the binary contact flag l is ~always 0)
    # Upper bounds on ObservationNorm scales by feature name (envs.episodes.OBS_NAMES), e.g.
    # {"x_tilde": 30, "y_tilde": 30, "d_o": 15}: rollout stds of ~230 m leave 1 m near the berth
    # (0.7 m quay clearance) at 0.004 normalised units; capping trades range for resolution.
    # The recipe's 5 m (x̃, ỹ, d_o), 0.5 rad (ψ̃), 0.5 m/s (u): 1 m near the berth is 0.2 units.
    obs_scale_max: dict = field(default_factory=lambda: {"x_tilde": 5.0, "y_tilde": 5.0, "d_o": 5.0,
                                                         "psi_tilde": 0.5, "u": 0.5})
    # symlog(z) = sign(z)·log(1 + |z|) of the normalised observation z before actor and critic
    # (agents.models): with the capped scales, 400 m is symlog(80) = 4.4 instead of z = 80.
    obs_symlog: bool = True
    # Fixed ObservationNorm locations by feature name (the rest stay the rollout means): with
    # obs_symlog, symlog's linear, finest-resolved range is then at the berth (x̃ = ỹ = ψ̃ = 0),
    # at rest (u = v = r = 0) and at the quay (d_o = 0), not at the rollout mean (x̃ ≈ -17 m,
    # d_o ≈ 117 m). Why: at the rollout means the deterministic policy's rest pose near the
    # berth moves by metres with tiny weight updates (every start converges to it, so the
    # evaluations swing between 0.8 and 0.0 docked); a policy whose inputs resolve the last
    # metres finely can hold that pose with a high feedback gain.
    obs_loc_fixed: dict = field(default_factory=lambda: {"x_tilde": 0.0, "y_tilde": 0.0, "psi_tilde": 0.0,
                                                         "u": 0.0, "v": 0.0, "r": 0.0, "d_o": 0.0})
    # "env": the actor's tanh output is the env action; "thrust_linear": it spans f1, f2's
    # [-70, 100] kN linearly (agents.models.thrust_linear), so zero-mean exploration noise is
    # zero-mean in thrust and tanh(μ) is the controller that was trained (the env's piecewise
    # map turns noise into a mean forward push). The policy file records the map.
    action_map: str = "thrust_linear"
    # Curriculum on the start distance: max_start_distance grows linearly from
    # curriculum_start_distance to kwargs' max_start_distance (400 m default) over
    # curriculum_frames; 0 disables it.
    curriculum_frames: int = 1_500_000
    curriculum_start_distance: float = 80.0
    # Near starts: this share of the vessels always starts within near_start_distance of the
    # berth (the env's min_start_distance, 30 m, still applies), so that the last tens of metres
    # (slow down, align, stop in the 3 m box) keep being practised in short episodes.
    near_start_fraction: float = 0.25
    near_start_distance: float = 60.0  # m
    # berth_starts: those vessels instead start at rest near the berth, drawn by the agent
    # (reverse curriculum, agents.torchrl_env.set_berth_starts): radius near_start_radius0 →
    # near_start_distance, heading within ±near_start_heading0 → ±180° of the berth's, over
    # near_curriculum_frames. Evaluation never uses them.
    # Failure replay: after replay_after_frames, the next replay_fraction of the vessels (after
    # the near-start ones) restart from starts of recent failed episodes (agents.torchrl_env):
    # the hard starts (behind the piers) come back until they are solved.
    replay_fraction: float = 0.15
    replay_after_frames: int = 1_500_000
    replay_capacity: int = 1024
    # Slip starts: after slip_after_frames, the next slip_start_fraction of the vessels (after
    # the near-start and replay ones) start behind the piers (agents.torchrl_env.slip_regions),
    # where the line to the berth runs through a pier: every crash of a policy trained without
    # them started there (~15 % of the env's starts). Half of the vessels, not 20 % or 35 %:
    # with 35 % the slips were still most of the failures left (results/ppo/README.md).
    slip_start_fraction: float = 0.5  # 0 = off
    slip_after_frames: int = 1_500_000
    berth_starts: bool = False
    # Docking-box curriculum: in training (never in evaluation) a vessel also counts as docked
    # inside a larger box, box_position0 m / box_heading0 deg / box_speed0 m/s, shrinking
    # linearly to the env's 3 m / 10° / 0.5 m/s over box_curriculum_frames (0 = off). Why: the
    # policies learned to station-keep ~11 m short of the berth, where the +50 is never seen
    # (every start ended hovering there, stochastic or not).
    box_curriculum_frames: int = 0
    box_position0: float = 12.0  # m
    box_heading0: float = 30.0  # deg
    box_speed0: float = 1.0  # m/s
    # Tighter docking box in training only (0 = the env's 3 m): the training env ends an
    # episode as docked only within train_box_position m of the berth (at most the env's; the
    # heading and speed tolerances stay the env's); evaluation always uses the env's box. Why:
    # the stochastic policy's noise carried it over the last metre, so tanh(μ) came to rest
    # just outside the box (49 of 60 starts 3.4-6 m from the berth, aligned, at 0.05 m/s);
    # aiming at a smaller box leaves the deterministic policy a margin.
    train_box_position: float = 2.0  # m
    # Dwell docking in training only (0 = off): a vessel docks only after train_dwell_steps
    # consecutive control steps inside the training box (the env's, or train_box_position's),
    # so that noise that carries the hull through the box for one step does not pay; the
    # training env's own box is then shrunk to nothing (training_task). Evaluation is unchanged.
    train_dwell_steps: int = 20
    near_start_radius0: float = 15.0  # m
    near_start_heading0: float = 30.0  # deg
    near_curriculum_frames: int = 1_500_000


def _with_train_box(e: EnvConfig) -> dict:
    """``e.task``'s overrides with train_box_position (if set) as the position tolerance."""
    out = e.task.overrides()
    if e.train_box_position:
        out["position_tolerance"] = float(e.train_box_position)
    return out


def training_task(e: EnvConfig) -> dict:
    """DockingTask overrides of the *training* env: ``e.task`` with train_box_position
    (with dwell docking, a position tolerance of 1 µm: the wrapper docks, not the env)."""
    out = _with_train_box(e)
    if e.train_dwell_steps:
        out["position_tolerance"] = 1e-6
    return out


#: vessels per MuJoCo model of the training env (AsvDockingVectorEnv's default): a mix gives
#: each id whole models
MIX_HULLS = 16


def training_ids(e: EnvConfig) -> list[str]:
    """The ids the training env's models are built from: ``e.mix`` with levels expanded to
    their ids that are not held out, in the level's order; ``[e.env_id]`` without a mix."""
    if not e.mix:
        return [e.env_id]
    import envs

    out: list[str] = []
    for m in e.mix:
        out += [i for i in envs.LEVELS[m] if i not in envs.HELD_OUT] if m in envs.LEVELS else [m]
    return out


def training_dwell_box(e: EnvConfig) -> tuple[float, float, float]:
    """(position m, heading rad, speed m/s) of the box a vessel must hold for train_dwell_steps."""
    from envs.task import DockingTask

    t = DockingTask(**_with_train_box(e))
    return (t.position_tolerance, t.heading_tolerance, t.speed_tolerance)



AUTOCAST_BF16_CHOICES = ("auto", True, False)
ENV_PHYSICS_CHOICES = ("auto", "plugin", "kernel", "batch")
COLLECTOR_IMPLS = ("lean", "torchrl")


@dataclass
class CollectorConfig:
    frames_per_batch: int = 16384  # = num_envs x steps per vessel per batch (128 x 128)
    total_frames: int = 6_000_000
    # torch threads while collecting: the policy's forward pass on 128 x 9 inputs is too
    # small to gain from splitting across threads.
    threads: int = 1
    # MuJoCo models the env steps at once, each on its own thread (AsvDockingVectorEnv
    # ``threads``); None: every core this process may use. Any count gives the same data.
    env_threads: int | None = None
    # Who applies the water forces in the env's step: "plugin" (the MuJoCo engine plugin),
    # "kernel" (the compiled kernel), "batch" (the plugin, the substeps run by mujoco.batch)
    # or "auto" (the plugin where it is built). The same bits.
    env_physics: str = "auto"
    # "lean": agents.collect.LeanCollector, one TensorDict per batch; "torchrl": TorchRL's own
    # Collector, which gives the same batches bit for bit (tested) at a few ms more per step
    # (bench_ppo's baseline row).
    impl: str = "lean"


@dataclass
class OptimConfig:
    lr: float = 3e-4
    anneal_lr: bool = True  # linear decay to 0 over total_frames
    eps: float = 1e-5  # Adam epsilon
    max_grad_norm: float = 0.5  # clipped separately for the actor and the critic parameters
    epochs: int = 5  # passes over each batch
    minibatch_size: int = 2048
    # torch threads while optimising: every core this process may use (the 400-wide MLPs'
    # matmuls scale with cores when the run is alone). Runs sharing the cores should each
    # pass a share, e.g. optim.threads=1 for two runs on 2 cores, as the shipped run did.
    # The saved config records the count; a rerun with another count can differ in the last bits.
    threads: int = field(default_factory=available_cores)
    # bf16 autocast for the learner's matmuls; network outputs are cast back to fp32 before
    # log-probs and losses; collection, evaluation and the exported policy stay fp32.
    # "auto": on only where the CPU runs bf16 matmuls natively (AVX512_BF16 or AMX-BF16: ~2x
    # faster updates); elsewhere (e.g. AVX2 only) bf16 is emulated and a run is ~10x slower.
    # true forces it (a warning on a CPU without native bf16), false never. Resolved once at
    # trainer start (agents.device.resolve_autocast_bf16); the run's config.json records the
    # value used under "resolved".
    autocast_bf16: typing.Literal["auto", True, False] = "auto"


@dataclass
class LossConfig:
    gamma: float = 0.995
    # GAE λ 0.98, not 0.95: at 0.25 s a step, 0.95 spreads credit over ~5 s, while a sway
    # command shows in the position only after tens of seconds; with 0.98 the timeouts went.
    lmbda: float = 0.98
    clip_epsilon: float = 0.2
    entropy_coeff: float = 0.0  # 0 disables the (Monte-Carlo) entropy bonus
    critic_coeff: float = 0.5
    loss_critic_type: str = "l2"
    normalize_advantage: bool = True
    # State-independent log std of the Gaussian before the tanh. -1 (σ 0.37), not -0.5: with σ 0.6 the
    # stochastic policy docked in training while tanh(μ) did not (it relied on the noise).
    init_log_std: float = -1.0
    # Annealed cap on the log std: from init_log_std at std_anneal_start frames to final_log_std
    # std_anneal_frames later (0 = off, the std is learned freely). Why: f1, f2 map [-1, 0, 1] to
    # [-70, 0, 100] kN, so zero-mean action noise pushes ahead on average (σ 0.37: +4.4 kN per
    # azimuth); the stochastic policy used that push for its last metres and tanh(μ) stalled
    # ~10 m short of the berth (64-82 % docked in training, 0-12 % deterministically).
    std_anneal_start: int = 0
    std_anneal_frames: int = 0
    final_log_std: float = -2.3  # σ 0.10 (bias +1.2 kN per azimuth)
    # State-dependent log std (agents.models.GaussianHead): a linear layer on the actor's last
    # hidden layer instead of one vector, starting at init_log_std everywhere; lets the policy
    # explore open water and keep still beside the quay. The mean network is unchanged.
    state_std: bool = False
    hidden: int = 400  # actor 9 -> hidden -> hidden -> 5 and critic 9 -> hidden -> hidden -> 1 (paper §II-B)


@dataclass
class LoggingConfig:
    eval_every_frames: int = 200_000
    eval_episodes: int = 128  # fixed starts, drawn once from eval_seed
    eval_seed: int = 2024
    tensorboard: bool = True
    progress_bar: bool = True


@dataclass
class CheckpointConfig:
    """Checkpoints at deterministic frame counts; see ``agents.checkpoint`` for what is restored."""

    every_frames: int = 204_800  # a few minutes at ~1-3k frames/s on 2 cores
    keep: int = 3  # periodic checkpoints kept on disk (the newest are kept)
    # Warm start: the actor and observation normaliser of this policy file ("" = none); the
    # run's frame count starts at the file's frames (the 6 M budget counts them), the critic
    # is fresh and trained alone for critic_warmup_batches batches before the actor moves.
    init_policy: str = ""
    critic_warmup_batches: int = 0
    # Leaf fine-tuning (agents.tree_actor): the actor is this tree file's piecewise-linear
    # policy (lmt JSON, normalised actions), its splits fixed and its leaf models trained; the
    # critic is fresh (critic_warmup_batches), frames count from 0, evaluations write trees.
    init_tree: str = ""
    # With init_tree: the policy file whose observation normaliser (the critic's inputs) the
    # run takes instead of random-action rollouts; its actor is not used ("" = rollouts).
    obs_norm_policy: str = ""


@dataclass
class TrainConfig:
    env: EnvConfig = field(default_factory=EnvConfig)
    collector: CollectorConfig = field(default_factory=CollectorConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    logging: LoggingConfig = field(default_factory=LoggingConfig)
    checkpoint: CheckpointConfig = field(default_factory=CheckpointConfig)
    seed: int = 0

    def validate(self) -> "TrainConfig":
        """Raise ValueError naming the field and its allowed range."""
        def need(cond: bool, name: str, allowed: str) -> None:
            if not cond:
                raise ValueError(f"config {name} = {_get(self, name)!r} is invalid; allowed: {allowed}")

        c = self
        need(c.env.num_envs >= 1, "env.num_envs", "integer >= 1")
        need(c.collector.frames_per_batch >= c.env.num_envs and c.collector.frames_per_batch % c.env.num_envs == 0,
             "collector.frames_per_batch", f"a positive multiple of env.num_envs ({c.env.num_envs})")
        need(c.collector.total_frames >= c.collector.frames_per_batch, "collector.total_frames",
             f">= collector.frames_per_batch ({c.collector.frames_per_batch})")
        need(c.collector.threads >= 1, "collector.threads", "integer >= 1")
        need(c.collector.env_threads is None or (isinstance(c.collector.env_threads, int)
                                                 and c.collector.env_threads >= 1),
             "collector.env_threads", "null (all cores) or an integer >= 1")
        need(c.collector.env_physics in ENV_PHYSICS_CHOICES, "collector.env_physics", ", ".join(ENV_PHYSICS_CHOICES))
        need(c.collector.impl in COLLECTOR_IMPLS, "collector.impl", ", ".join(COLLECTOR_IMPLS))
        need(c.optim.threads >= 1, "optim.threads", "integer >= 1")
        bf16 = c.optim.autocast_bf16
        need(any(type(bf16) is type(v) and bf16 == v for v in AUTOCAST_BF16_CHOICES), "optim.autocast_bf16",
             '"auto", true, false')
        need(c.optim.lr > 0 and math.isfinite(c.optim.lr), "optim.lr", "finite > 0")
        need(c.optim.epochs >= 1, "optim.epochs", "integer >= 1")
        need(1 <= c.optim.minibatch_size <= c.collector.frames_per_batch, "optim.minibatch_size",
             f"1..collector.frames_per_batch ({c.collector.frames_per_batch})")
        need(c.optim.max_grad_norm > 0, "optim.max_grad_norm", "> 0")
        need(0 < c.loss.gamma <= 1, "loss.gamma", "(0, 1]")
        need(0 <= c.loss.lmbda <= 1, "loss.lmbda", "[0, 1]")
        need(0 < c.loss.clip_epsilon < 1, "loss.clip_epsilon", "(0, 1)")
        need(c.loss.entropy_coeff >= 0, "loss.entropy_coeff", ">= 0")
        need(c.loss.loss_critic_type in ("l1", "l2", "smooth_l1"), "loss.loss_critic_type", "l1, l2, smooth_l1")
        need(c.loss.hidden >= 1, "loss.hidden", "integer >= 1")
        need(c.loss.std_anneal_start >= 0 and c.loss.std_anneal_frames >= 0, "loss.std_anneal_frames",
             ">= 0 (and loss.std_anneal_start >= 0)")
        need(-5.0 <= c.loss.final_log_std <= 2.0, "loss.final_log_std", "[-5, 2] (the log std's clamp)")
        need(c.env.action_map in ("env", "thrust_linear"), "env.action_map", "env, thrust_linear")
        need(c.env.obs_norm_steps >= 1, "env.obs_norm_steps", "integer >= 1")
        need(c.env.obs_std_floor > 0, "env.obs_std_floor", "> 0")
        from envs.episodes import OBS_NAMES
        for group in ("obs_scale_max", "obs_loc_fixed"):
            values = getattr(c.env, group)
            need(isinstance(values, dict), f"env.{group}", f"a dict of feature name -> number, names in {list(OBS_NAMES)}")
            for name, value in values.items():
                need(name in OBS_NAMES, f"env.{group}", f"feature names in {list(OBS_NAMES)} (got {name!r})")
                ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
                need(ok and (group == "obs_loc_fixed" or value > 0), f"env.{group}",
                     f"{name!r}: a finite number" + ("" if group == "obs_loc_fixed" else " > 0"))
        need(c.env.curriculum_frames >= 0, "env.curriculum_frames", ">= 0")
        need(c.env.curriculum_start_distance > 0, "env.curriculum_start_distance", "> 0 m")
        need(0 <= c.env.near_start_fraction <= 1, "env.near_start_fraction", "[0, 1]")
        need(0 <= c.env.replay_fraction <= 1 - c.env.near_start_fraction, "env.replay_fraction",
             f"[0, 1 - env.near_start_fraction = {1 - c.env.near_start_fraction}]")
        need(0 <= c.env.slip_start_fraction <= 1 - c.env.near_start_fraction - c.env.replay_fraction,
             "env.slip_start_fraction", "[0, 1 - env.near_start_fraction - env.replay_fraction]")
        need(c.env.slip_after_frames >= 0, "env.slip_after_frames", ">= 0")
        need(c.env.replay_capacity >= 1 and c.env.replay_after_frames >= 0, "env.replay_capacity",
             ">= 1 (and env.replay_after_frames >= 0)")
        need(c.env.near_start_distance > 4, "env.near_start_distance", "> 4 m")
        need(4 < c.env.near_start_radius0 <= c.env.near_start_distance, "env.near_start_radius0",
             f"(4 m, env.near_start_distance = {c.env.near_start_distance}]")
        need(0 <= c.env.near_start_heading0 <= 180, "env.near_start_heading0", "[0, 180] deg")
        need(c.env.near_curriculum_frames >= 0, "env.near_curriculum_frames", ">= 0")
        need(c.env.box_curriculum_frames >= 0, "env.box_curriculum_frames", ">= 0")
        from .shaping import ShapingParams
        for name, tp in (("kwargs", DockingOverrides), ("task", TaskWeights), ("shaping", ShapingParams)):
            need(isinstance(getattr(c.env, name), tp), f"env.{name}", f"a {tp.__name__}")
        from envs.task import DockingTask
        t = DockingTask(**c.env.task.overrides())
        need(c.env.box_position0 >= t.position_tolerance, "env.box_position0", f">= {t.position_tolerance} m (the env's)")
        need(t.heading_tolerance <= math.radians(c.env.box_heading0) <= math.pi, "env.box_heading0",
             f"[{math.degrees(t.heading_tolerance):.1f}, 180] deg")
        need(c.env.box_speed0 >= t.speed_tolerance, "env.box_speed0", f">= {t.speed_tolerance} m/s (the env's)")
        value = c.env.train_box_position
        need(isinstance(value, (int, float)) and (value == 0 or 0 < value <= t.position_tolerance),
             "env.train_box_position", f"0 (the env's) or (0, {t.position_tolerance:g}] m (at most the env's)")
        need(isinstance(c.env.train_dwell_steps, int) and c.env.train_dwell_steps >= 0, "env.train_dwell_steps",
             "integer >= 0 (0 = off)")
        need(c.logging.eval_every_frames >= 1, "logging.eval_every_frames", "integer >= 1")
        need(c.logging.eval_episodes >= 1, "logging.eval_episodes", "integer >= 1")
        need(c.checkpoint.every_frames >= 1, "checkpoint.every_frames", "integer >= 1")
        need(c.checkpoint.keep >= 1, "checkpoint.keep", "integer >= 1")
        need(c.checkpoint.critic_warmup_batches >= 0, "checkpoint.critic_warmup_batches", "integer >= 0")
        tree = bool(c.checkpoint.init_tree)
        need(not (tree and c.checkpoint.init_policy), "checkpoint.init_policy",
             '"" with checkpoint.init_tree (the actor is the tree\'s; checkpoint.obs_norm_policy takes a normaliser)')
        need(tree or not c.checkpoint.obs_norm_policy, "checkpoint.obs_norm_policy", '"" without checkpoint.init_tree')
        need(not (tree and c.loss.state_std), "loss.state_std", "false with checkpoint.init_tree (one log std vector)")
        import envs

        need(c.env.env_id in envs.VARIANTS, "env.env_id", str(sorted(envs.VARIANTS)))
        # the held-out harbours measure generalisation: a policy must never train on them
        need(c.env.env_id not in envs.HELD_OUT, "env.env_id",
             f"an id that is not held out ({sorted(envs.HELD_OUT)} are for evaluation only)")
        need(isinstance(c.env.mix, list) and all(isinstance(m, str) for m in c.env.mix), "env.mix",
             "a list of registered ids or level names")
        for m in c.env.mix:
            need(m in envs.VARIANTS or m in envs.LEVELS, "env.mix",
                 f"registered ids or levels {sorted(envs.LEVELS)}; {m!r} is neither")
            need(m not in envs.HELD_OUT, "env.mix", f"ids that are not held out ({m!r} is for evaluation only)")
        ids = training_ids(c.env)
        need(len(ids) == len(set(ids)), "env.mix", "each id once (levels expand to their ids)")
        if c.env.mix:
            need(c.env.num_envs % (MIX_HULLS * len(ids)) == 0, "env.num_envs",
                 f"a multiple of {MIX_HULLS} x {len(ids)} (one whole model per id of env.mix)")
        held_out = {envs.VARIANTS[i].get("harbour") for i in envs.HELD_OUT} - {None}
        need(c.env.kwargs.harbour not in held_out, "env.kwargs.harbour",
             f"a harbour that is not held out ({sorted(held_out)} are for evaluation only)")
        from envs.episodes import DockingConfig
        for env_id in ids:
            try:  # what the training env will be built from
                DockingConfig.from_kwargs(**{**envs.VARIANTS[env_id], **c.env.kwargs.overrides(), "task": t})
            except ValueError as exc:
                raise ValueError(f"config env.kwargs = {c.env.kwargs.to_dict()!r} is invalid for {env_id}: "
                                 f"{exc}") from None
        return self

    # ------------------------------------------------------------ (de)serialise
    def to_dict(self) -> dict:
        return _to_dict(self)

    @classmethod
    def from_dict(cls, data: dict) -> "TrainConfig":
        """Strict: an unknown group or field is a ValueError naming the allowed ones.

        Also reads a run's saved config: its ``resolved`` section (what ran, written by
        ``agents.trainer``) is dropped, and removed fields (``RETIRED``) load at their neutral value."""
        if isinstance(data, dict) and "resolved" in data:
            data = {k: v for k, v in data.items() if k != "resolved"}
        return _from_dict(cls, _drop_retired(data), "config")

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2) + "\n"

    @classmethod
    def load(cls, path: str | Path) -> "TrainConfig":
        return cls.from_dict(read_config_file(Path(path)))

    def override(self, assignments: list[str]) -> "TrainConfig":
        """Apply ``group.field=value`` strings (JSON values; dict fields merge; a field of a
        typed object alone: ``env.shaping.k_linger=0.05``)."""
        data = self.to_dict()
        for item in assignments:
            key, value = parse_assignment(item, "group.field=value (e.g. optim.lr=1e-4)")
            parts = key.split(".")
            node, tp = data, TrainConfig
            for p in parts[:-1]:
                if not isinstance(node, dict) or p not in node:
                    raise ValueError(f"override {item!r}: no config group {p!r}; groups: {sorted(data)}")
                node = node[p]
                sub = _hints(tp).get(p) if tp is not None else None
                tp = sub if dataclasses.is_dataclass(sub) else None
            last = parts[-1]
            if tp is not None:  # a typed object's fields, set or not (env overrides save only the set ones)
                names = [f.name for f in dataclasses.fields(tp)]
            else:
                names = list(node) if isinstance(node, dict) else []
            if not isinstance(node, dict) or last not in names:
                raise ValueError(f"override {item!r}: unknown field {last!r}; allowed: {sorted(names)}")
            if isinstance(node.get(last), dict) and isinstance(value, dict):
                node[last] = {**node[last], **value}
            else:
                node[last] = value
        return TrainConfig.from_dict(data)


def quick_config() -> TrainConfig:
    """A few thousand frames end to end (CI smoke test, ``--quick``): the default recipe,
    smaller and shorter. Its frame schedules are scaled down so that failure replay and
    slip starts switch on after the second batch (1024 of 2048 frames), as they do at
    1.5 M of 6 M frames in the recipe."""
    c = TrainConfig()
    c.env.num_envs = 8  # 2 near starts, 1 replay, 4 slip starts, 1 from the env's sampler
    c.env.kwargs = DockingOverrides(max_episode_steps=200)
    c.env.obs_norm_steps = 16
    for name in ("curriculum_frames", "replay_after_frames", "slip_after_frames"):
        setattr(c.env, name, 1024)
    c.collector.frames_per_batch = 512
    c.collector.total_frames = 2048
    c.optim.epochs = 2
    c.optim.minibatch_size = 256
    c.logging.eval_every_frames = 1024
    c.logging.eval_episodes = 4
    c.logging.progress_bar = False
    c.checkpoint.every_frames = 1024
    return c


# Fields that saved configs hold (the shipped agents/trained/config.json, checkpoints of
# earlier runs) but TrainConfig does not, each with its neutral (off) value: at that value
# they load and are dropped; any other value would be another recipe, so it is an error.
RETIRED = {"env": {"reward_scale": 1.0, "train_box_heading": 0.0, "train_box_speed": 0.0}}


def _drop_retired(data):
    if not isinstance(data, dict):
        return data
    out = dict(data)
    for group, fields in RETIRED.items():
        sub = out.get(group)
        if not isinstance(sub, dict):
            continue
        sub = dict(sub)
        for name, neutral in fields.items():
            if name in sub:
                value = sub.pop(name)
                if isinstance(value, bool) or value != neutral:
                    raise ValueError(f"config {group}.{name} = {value!r}: this option was removed; "
                                     f"only its neutral value {neutral!r} still loads")
        out[group] = sub
    return out


def _get(cfg, dotted: str):
    for p in dotted.split("."):
        cfg = getattr(cfg, p)
    return cfg


def _hints(cls) -> dict:
    from .shaping import ShapingParams  # here, not at import: it imports torch

    return typing.get_type_hints(cls, localns={"ShapingParams": ShapingParams})


def _to_dict(obj):
    """Like ``dataclasses.asdict``, but env overrides hold only the fields they set."""
    if isinstance(obj, _EnvOverrides):
        return obj.to_dict()
    if dataclasses.is_dataclass(obj):
        return {f.name: _to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    return copy.deepcopy(obj)


def _from_dict(cls, data, where: str):
    if not isinstance(data, dict):
        raise ValueError(f"{where} must be a JSON object, got {type(data).__name__}")
    hints = _hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(data) - set(names))
    if unknown:
        raise ValueError(f"{where}: unknown fields {unknown}; allowed: {names}")
    kwargs = {}
    for name in names:
        if name not in data:
            continue
        tp, value = hints[name], data[name]
        if isinstance(tp, type) and issubclass(tp, _EnvOverrides):
            kwargs[name] = tp.from_dict(value, f"{where}.{name}")
            continue
        if dataclasses.is_dataclass(tp):
            kwargs[name] = _from_dict(tp, value, f"{where}.{name}")
            continue
        kwargs[name] = _coerce(tp, value, f"{where}.{name}")
    return cls(**kwargs)


def _coerce(tp, value, where: str):
    if typing.get_origin(tp) is typing.Literal:  # e.g. "auto", true, false: type and value must match
        allowed = typing.get_args(tp)
        if not any(type(value) is type(a) and value == a for a in allowed):
            names = ", ".join(json.dumps(a) for a in allowed)
            raise ValueError(f"{where} must be one of {names}, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ValueError(f"{where} must be true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not (isinstance(value, int) or (isinstance(value, float) and value.is_integer())):
            raise ValueError(f"{where} must be an integer, got {value!r}")
        return int(value)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{where} must be a number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ValueError(f"{where} must be a string, got {value!r}")
        return value
    if tp is dict:
        if not isinstance(value, dict):
            raise ValueError(f"{where} must be an object, got {value!r}")
        return dict(value)
    if typing.get_origin(tp) is tuple:  # e.g. a (low, high) range, a list in JSON
        args = typing.get_args(tp)
        if not isinstance(value, (list, tuple)) or len(value) != len(args):
            raise ValueError(f"{where} must be a list of {len(args)} values, got {value!r}")
        return tuple(_coerce(a, v, where) for a, v in zip(args, value))
    return value
