"""Distil the policy into a linear model tree by iterative data collection (paper §III, last part).

Round 0 (initial data, labelled by the deterministic policy):

* ``n_random`` random samples of the feature space (``random_states``), and
* every state of policy rollouts from ``rollout_starts`` random starts.

Then a surrogate is fitted. Rounds r = 1 … ``rounds``: the surrogate of round r − 1 drives
from ``starts_per_round`` fresh random starts with the policy beside it, the new states are
labelled by the policy and added, and the surrogate is refitted on everything collected so
far. What is added, and how it is fitted, is the ``method``:

* ``"failed"`` (the paper's rule, default): the states of the episodes that did not dock.
* ``"dagger"``: the states of every episode, with a β-mixture: in round r each episode is
  driven by the policy with probability β_r = ``beta0`` · ``beta_decay`` ^ (r − 1), else by
  the surrogate (an episode-level choice, start k of round r policy-driven iff
  ``default_rng([seed, 17, r, k]).random() < β_r``: independent of batch and workers).
  ``beta0`` = 0 is plain DAgger (every episode surrogate-driven; ``rule="all"``).
* ``"crash"``: the paper's collection, each state weighted in the fit by
  w = 1 + ``crash_weight`` · [the state is at most ``crash_horizon`` steps before the crash
  of its episode] + ``near_weight`` · exp(−max(d_o, 0) / ``near_length``)
  (``crash_weights``; d_o the obstacle distance in m; random states have no episode).
* ``"prune"``: the paper's collection; each round grows a ``prune_from_leaves``-leaf tree on
  the data, then prunes it to ``tree.max_leaves`` (``lmt.prune``).
* ``"groups"``: the paper's collection, the tree split on ordered feature groups
  (``feature_groups``: position first, then obstacle, then velocity; Gjærum et al., JMSE 2021).
* ``"viper"``: the paper's collection, each state weighted by how much the surrogate's action
  costs there by the teacher's critic (VIPER, Bastani et al. 2018): the one-step advantage
  A(s_t) = r_t + γ V(s_{t+1}) − V(s_t) along the surrogate-driven episode (V = 0 after a
  terminal step: docked, crashed, left the area; V of the last observation after the step
  limit), and w = 1 + ``viper_scale`` · max(0, −A) / mean(max(0, −A)) over the round's new
  states (``viper_weights``): the round's mean weight is 1 + ``viper_scale`` whatever the
  scale of the critic's returns. Round 0 weighs 1. V, γ and r are the critic's: the policy
  file must carry one (``agents.critic``), and r is the rollouts' env reward plus the shaping
  the critic was fitted with (``agents.critic.TrainingReward``); a critic of another env
  reward (task, berth, dwell docking: a training critic of a recipe with its own task
  weights) is refused.

The surrogate's ``family`` (``bench.surrogates``): ``"lmt"`` (the paper's linear model tree,
default), ``"cart"``, ``"lgbm"``, ``"mlp"``; ``tree`` sets its size (``max_leaves``,
``max_depth``, ``min_samples_leaf``; the rest are LinearModelTree arguments, used by
``"lmt"`` only). ``"prune"`` and ``"groups"`` need ``"lmt"``. Depth range and the other
things only a linear model tree has are recorded as ``"n/a"`` for the other families.

Random samples of the feature space. The observation box (``envs.episodes.
observation_bounds``: x̃, ỹ ±700 m, u, v ±10 m/s, r ±2 rad/s, d_o up to the 1 000 m
sensor range, …) is mostly states the vessel can never be in, and its features are not
independent: x̃, ỹ, ψ̃, d_o and ψ̃_o are all functions of the pose in the harbour. So
(``random_mode="harbour"``, default) a sample is a pose drawn by the env's own sampler
(area-uniform in the navigable water within ``random_max_distance`` = 440 m of the berth,
i.e. the 400 m start radius + 10 %, down to 0 m, heading uniform, at least 0.5 m from
every obstacle: docked hulls lie 1.8-3.4 m off the quay), observed by the env there
(x̃, ỹ, ψ̃, d_o, ψ̃_o as the env computes them), with u, v, r replaced by uniform draws
in the vessel's steady-state envelope (``velocity_envelope``: the speeds at which the
damping of ``envs.vessel`` balances full thrust, u ∈ [−5.19, 6.43] m/s, v ±2.73 m/s,
r ±0.354 rad/s in calm water; widened by the current speed), scaled by
``random_velocity_fraction``; l = 0 (a state with contact ends the episode, its action
is never used). ``random_mode="box"`` draws every feature independently in the
tightened box instead (x̃, ỹ area-uniform in the 440 m disc, ψ̃, ψ̃_o uniform in [−π, π],
u, v, r in the envelope, d_o uniform in [0, d_max] with d_max the largest d_o of 256
harbour poses + 10 %, l = 0): the paper's literal reading.

Seeds (none overlaps the published start sets' 1 000 000 … 1 000 999, see
``bench.starts``): stream seeds ``5 000 000 + 1 000 000 · seed +`` 0 (initial policy
rollouts), 100 000 (held-out), 200 000 (check batch), 300 000 (random poses),
400 000 + 10 000 · r (round r's starts); start k of a stream is the env's draw with
``stream + k`` (``envs.starts.draw_starts``).

Caps: a round adds at most ``max_new_per_round`` states (a uniform random subset when
more); a tree is fitted on at most ``max_samples`` rows (a uniform random subset of
everything collected, drawn from (seed, round)); ``state_stride`` keeps every k-th step
of an episode.

Per-round metrics (``metrics.json``): data sizes by source, fit time (wall and CPU), leaves
and depth range, fidelity on held-out policy states (``heldout_starts`` policy episodes,
steps < 800, per output MAE/std in kN/deg and % of range, ``bench.scores.fidelity``),
the tree's docked/crashed/timeout rates on a fixed check batch (``check_starts``) beside
the policy's on it, and the outcomes of the round's collection episodes; for
``"dagger"`` also β_r and which episodes the policy drove, for ``"crash"`` and ``"viper"`` the
weights' sum and maximum (``"viper"``: the advantages' too), for ``"prune"`` the big tree's
leaves, for other families than ``"lmt"`` the family and its parameter count.

Run directory (each file written atomically; a round counts once ``metrics.json`` lists
it, so a killed run resumes at the first unlisted round and recomputes only that one):
``config.json``, ``data_<r>.npz`` (X (n, 9) float32 observations, A (n, 5) float32
policy actions, source (n,) int8: 0 random, 1 policy rollout, 2 surrogate or β-mixture
episode; W (n,) float64 sample weights, methods ``"crash"`` and ``"viper"`` only),
``tree_<r>.json`` (lmt JSON; other families ``model_<r>.<family>``,
``bench.surrogates.save``), ``heldout.npz`` +
``check_policy.json`` (cached), ``metrics.json``. A config's ``rule`` field, where given,
names the method: ``"failed"``, or ``"all"`` = ``"dagger"`` with ``beta0`` = 0.

CLI (``dockbench distill``): ``--policy P --out DIR [--env ID] [--config FILE.json]
[--resume] [key=value ...]`` with keys the ``DistillConfig`` fields
(``tree.max_leaves=681`` for the tree's keyword arguments).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from agents.config import parse_assignment
from bench import rollouts
from bench import scores as scores_lib

SOURCES = ("random", "policy_rollout", "tree_episode")
SEED_BASE = 5_000_000
STREAMS = {"rollout": 0, "heldout": 100_000, "check": 200_000, "random": 300_000, "round": 400_000}
ROUND_STRIDE = 10_000
METHODS = ("failed", "dagger", "crash", "prune", "groups", "viper")
LMT_ONLY = ("prune", "groups")  # they change how a linear model tree grows: no other family has it
RULES = {"failed": {"method": "failed"}, "all": {"method": "dagger", "beta0": 0.0}}  # ``rule`` → method
MIXTURE_SEED = 17  # rng key of the β-mixture draws: default_rng([seed, 17, round, start])
NA = "n/a"  # what is recorded for a quantity the surrogate's family does not have


def _default_tree() -> dict:
    return {"max_leaves": 681, "min_samples_leaf": 50, "max_depth": None, "n_thresholds": 32, "ridge": 1e-6}


def _default_groups() -> list:
    # Position first (depths 0-3), then the obstacle (4-7), then velocity (8 on). l (contact) is
    # in no group: it is 0 in every state a tree acts on, so a split on it cannot help.
    return [[["x_tilde", "y_tilde", "psi_tilde"], 4], [["d_o", "psi_tilde_o"], 8], [["u", "v", "r"], None]]


def _fold_rule(d: dict) -> dict:
    """A config dict with ``rule`` rewritten as the method it names (ValueError where they clash)."""
    if "rule" not in d:
        return d
    d = dict(d)
    rule = d.pop("rule")
    if rule not in RULES:
        raise ValueError(f"rule must be one of {list(RULES)} (a method: {list(METHODS)}), got {rule!r}")
    for k, v in RULES[rule].items():
        if k in d and d[k] != v:
            raise ValueError(f"rule={rule!r} means {k}={v!r}, but the config also gives {k}={d[k]!r}")
        d[k] = v
    return d


@dataclasses.dataclass
class DistillConfig:
    """Everything that defines a distillation run (saved as ``config.json``; a resume must match it)."""

    env_id: str = "AsvDocking-v0"
    env_kwargs: dict = dataclasses.field(default_factory=dict)  # DockingConfig overrides (tests: shorter episodes)
    seed: int = 0
    n_random: int = 50_000
    random_mode: str = "harbour"  # "harbour" | "box" (module docstring)
    random_max_distance: float = 440.0  # m from the berth
    random_velocity_fraction: float = 1.0  # of the steady-state envelope
    rollout_starts: int = 200  # policy episodes in the initial data
    rounds: int = 6
    starts_per_round: int = 200
    method: str = "failed"  # METHODS (module docstring)
    state_stride: int = 1
    max_new_per_round: int = 300_000
    max_samples: int = 1_000_000
    heldout_starts: int = 100
    check_starts: int = 100
    cut: int = 800  # steps of the held-out episodes scored (paper's Table I)
    target: str = "action"  # tree outputs: "action" (normalised) | "command" (kN, deg)
    batch: int = 256  # vessels simulated at once
    tree: dict = dataclasses.field(default_factory=_default_tree)  # LinearModelTree kwargs
    family: str = "lmt"  # bench.surrogates.FAMILIES
    # "dagger": P(policy drives an episode of round r) = beta0 · beta_decay^(r-1), each in [0, 1]
    beta0: float = 0.5
    beta_decay: float = 0.5
    # "crash": w = 1 + crash_weight·[≤ crash_horizon steps before a crash] + near_weight·exp(-d_o/near_length)
    crash_weight: float = 4.0  # [0, 1000]
    crash_horizon: int = 40  # control steps (10 s at 0.25 s a step), [1, 100 000]
    near_weight: float = 1.0  # [0, 1000]
    near_length: float = 10.0  # m, (0, 1000]; the task's proximity length ℓ_o
    # "viper": w = 1 + viper_scale · max(0, -A) / mean(max(0, -A)) over the round, A the critic's advantage
    viper_scale: float = 4.0  # [0, 1000]
    # "prune": the leaves of the tree grown before pruning, >= tree.max_leaves
    prune_from_leaves: int = 681
    # "groups": [[feature names (envs.episodes.OBS_NAMES)], until_depth] in split order (lmt feature_groups)
    feature_groups: list = dataclasses.field(default_factory=_default_groups)

    def __post_init__(self) -> None:
        import envs

        if self.env_id not in envs.VARIANTS:
            raise ValueError(f"env_id must be one of {sorted(envs.VARIANTS)}, got {self.env_id!r}")
        ints = {"seed": (0, 4000), "n_random": (0, 10_000_000), "rollout_starts": (0, 100_000),
                "rounds": (0, 100), "starts_per_round": (1, ROUND_STRIDE), "state_stride": (1, 10_000),
                "max_new_per_round": (1, 100_000_000), "max_samples": (100, 100_000_000),
                "heldout_starts": (1, 100_000), "check_starts": (0, 100_000), "cut": (1, 100_000),
                "batch": (1, 4096), "crash_horizon": (1, 100_000), "prune_from_leaves": (1, 1_000_000)}
        for name, (lo, hi) in ints.items():
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or not lo <= v <= hi:
                raise ValueError(f"{name} must be an integer in [{lo}, {hi}], got {v!r}")
        if self.n_random + self.rollout_starts == 0:
            raise ValueError("the initial data needs n_random > 0 or rollout_starts > 0")
        from bench import surrogates

        choices = {"random_mode": ("harbour", "box"), "method": METHODS, "target": rollouts.TARGETS,
                   "family": surrogates.FAMILIES}
        for name, allowed in choices.items():
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name} must be one of {list(allowed)}, got {getattr(self, name)!r}")
        if self.method in LMT_ONLY and self.family != "lmt":
            raise ValueError(f"method {self.method!r} shapes how a linear model tree grows: it needs family "
                             f"'lmt', got family {self.family!r} (methods for any family: "
                             f"{[m for m in METHODS if m not in LMT_ONLY]})")
        reals = {"beta0": (0.0, 1.0), "beta_decay": (0.0, 1.0), "crash_weight": (0.0, 1000.0),
                 "near_weight": (0.0, 1000.0), "viper_scale": (0.0, 1000.0)}
        for name, (lo, hi) in reals.items():
            v = getattr(self, name)
            if not _is_real(v) or not lo <= v <= hi:
                raise ValueError(f"{name} must be a number in [{lo:g}, {hi:g}], got {v!r}")
        if not _is_real(self.near_length) or not 0 < self.near_length <= 1000:
            raise ValueError(f"near_length must be a number in (0, 1000] m, got {self.near_length!r}")
        if not (math.isfinite(self.random_max_distance) and 1.0 < self.random_max_distance < 700.0):
            raise ValueError(f"random_max_distance must lie in (1, 700) m, got {self.random_max_distance!r}")
        if not (math.isfinite(self.random_velocity_fraction) and 0 <= self.random_velocity_fraction <= 2):
            raise ValueError(f"random_velocity_fraction must lie in [0, 2], got {self.random_velocity_fraction!r}")
        if not isinstance(self.env_kwargs, dict) or "task" in self.env_kwargs:
            raise ValueError(f"env_kwargs must be a dict of DockingConfig fields other than task, "
                             f"got {self.env_kwargs!r}")
        from envs.episodes import DockingConfig

        DockingConfig.from_kwargs(**{**envs.VARIANTS[self.env_id], **self.env_kwargs})  # validates
        if not isinstance(self.tree, dict):
            raise ValueError(f"tree must be a dict of LinearModelTree keyword arguments, got {self.tree!r}")
        from lmt import LinearModelTree

        allowed = set(LinearModelTree().get_params()) - {"output_names", "random_state"}
        unknown = sorted(set(self.tree) - allowed)
        if unknown:
            raise ValueError(f"unknown tree arguments {unknown}; allowed: {sorted(allowed)}")
        self.group_indices()  # validates feature_groups
        if self.method == "groups" and self.tree.get("feature_groups") is not None:
            raise ValueError("method 'groups' sets the tree's feature groups from feature_groups; "
                             "tree.feature_groups must not be given too")
        if self.method == "prune" and self.prune_from_leaves < self.max_leaves:
            raise ValueError(f"prune_from_leaves must be >= tree.max_leaves = {self.max_leaves} (a tree is pruned "
                             f"down to max_leaves), got {self.prune_from_leaves}")

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "DistillConfig":
        """From a dict of fields (``rule``, where given, folded into the method it names)."""
        d = _fold_rule(d)
        names = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(d) - set(names))
        if unknown:
            raise ValueError(f"unknown DistillConfig fields {unknown}; allowed: {names}")
        d = dict(d)
        if "tree" in d:
            d["tree"] = {**_default_tree(), **d["tree"]}
        return cls(**d)

    @classmethod
    def as_saved(cls, d: dict) -> dict:
        """A saved config dict in ``to_dict``'s terms, to compare with one: ``rule`` folded into its
        method, fields it lacks at their defaults (nothing else filled in)."""
        d = _fold_rule(d)
        defaults = {f.name: f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
                    for f in dataclasses.fields(cls) if f.name not in d}
        return json.loads(json.dumps({**defaults, **d}))

    def override(self, items: list[str]) -> "DistillConfig":
        """``key=value`` (JSON values; bare words are strings), ``tree.<arg>=value`` for the tree."""
        d = self.to_dict()
        for item in items:
            key, value = parse_assignment(item)
            if key.startswith("tree."):
                d["tree"][key[5:]] = value
            elif key == "rule":  # the method it names replaces the current one
                d.update(_fold_rule({"rule": value}))
            else:
                d[key] = value
        return DistillConfig.from_dict(d)

    def env(self) -> dict:
        """The DockingConfig kwargs of the distillation env: the id's, with ``env_kwargs`` on top."""
        import envs

        return {**envs.VARIANTS[self.env_id], **self.env_kwargs}

    def stream(self, name: str, round_: int = 0) -> int:
        return SEED_BASE + 1_000_000 * self.seed + STREAMS[name] + (ROUND_STRIDE * round_ if name == "round" else 0)

    def tree_kwargs(self, round_: int) -> dict:
        kw = dict(self.tree)
        if "output_scale" not in kw:
            # One loss unit per output: % of the actuator range in both conventions.
            kw["output_scale"] = None if self.target == "action" else list(scores_lib.ranges())
        elif isinstance(kw["output_scale"], list):
            kw["output_scale"] = np.asarray(kw["output_scale"], dtype=np.float64)
        kw["output_names"] = list(rollouts.output_names(self.target))
        kw["random_state"] = int(self.seed * 1000 + round_)
        if self.method == "groups":
            kw["feature_groups"] = self.group_indices()
        return kw

    @property
    def max_leaves(self) -> int:
        """The surrogate's leaf budget (``tree.max_leaves``, else LinearModelTree's default)."""
        from lmt import LinearModelTree

        return int(self.tree.get("max_leaves", LinearModelTree().max_leaves))

    def surrogate(self, round_: int, max_leaves: int | None = None):
        """Round ``round_``'s unfitted surrogate (``bench.surrogates.make``; ``max_leaves`` overrides the size).

        For ``"lmt"`` the LinearModelTree of ``tree_kwargs``; the other families take its size only.
        """
        from bench import surrogates
        from lmt import LinearModelTree

        kw = self.tree_kwargs(round_)
        defaults = LinearModelTree().get_params()
        core = {k: kw.pop(k, defaults[k]) for k in ("max_leaves", "max_depth", "min_samples_leaf")}
        if max_leaves is not None:
            core["max_leaves"] = int(max_leaves)
        return surrogates.make(self.family, **core, random_state=kw.pop("random_state"),
                               output_names=kw.pop("output_names"), lmt_kwargs=kw if self.family == "lmt" else None)

    def group_indices(self) -> list:
        """``feature_groups`` with feature indices (``envs.episodes.OBS_NAMES``), as LinearModelTree takes them."""
        from envs.episodes import OBS_NAMES

        allowed = (f"feature_groups must be a non-empty list of [names, until_depth] pairs: names a non-empty "
                   f"list from {list(OBS_NAMES)}, each feature in one group at most, until_depth strictly "
                   f"increasing integers >= 1, null (no limit) for the last group only")
        groups = self.feature_groups
        if not isinstance(groups, (list, tuple)) or not groups:
            raise ValueError(f"{allowed}; got {groups!r}")
        out, seen, last = [], set(), 0
        for g, pair in enumerate(groups):
            if not isinstance(pair, (list, tuple)) or len(pair) != 2:
                raise ValueError(f"{allowed}; group {g} is {pair!r}")
            names, until = pair
            if not isinstance(names, (list, tuple)) or not names:
                raise ValueError(f"{allowed}; group {g} has features {names!r}")
            bad = [n for n in names if n not in OBS_NAMES or n in seen]
            if bad or len(set(names)) != len(names):
                raise ValueError(f"{allowed}; group {g} has unknown or repeated features {bad or list(names)}")
            seen.update(names)
            if until is None:
                if g != len(groups) - 1:
                    raise ValueError(f"{allowed}; group {g} has until_depth null but is not the last")
            elif not isinstance(until, int) or isinstance(until, bool) or until <= last:
                raise ValueError(f"{allowed}; group {g} has until_depth {until!r}")
            else:
                last = until
            out.append([[OBS_NAMES.index(n) for n in names], until])
        return out

    def round0_key(self) -> dict:
        """What round 0's data, the held-out run and the check batch's policy rates depend on
        (with the teacher): runs that agree on it can share them (``Distiller``'s ``reuse``)."""
        keys = ("env_id", "env_kwargs", "seed", "n_random", "random_mode", "random_max_distance",
                "random_velocity_fraction", "rollout_starts", "state_stride", "max_new_per_round",
                "heldout_starts", "check_starts")
        d = {k: getattr(self, k) for k in keys}
        d["weights"] = ({k: getattr(self, k) for k in ("crash_weight", "crash_horizon", "near_weight",
                                                        "near_length")} if self.method == "crash" else None)
        return json.loads(json.dumps(d))


def _is_real(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


# ----------------------------------------------------------------------------- sampling
def velocity_envelope(env_kwargs: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) of [u, v, r] (m/s, m/s, rad/s): where full thrust balances the damping.

    Surge: ahead 2 × 100 kN, astern 2 × 70 kN against X_u u + X_uu |u| u; sway: 250 kN
    (both azimuths at 90° + the tunnel) against Y_v v + Y_vv |v| v; yaw: 2 × 100 kN ×
    13.22 m + 50 kN × 18.28 m against N_r r + N_rr |r| r (envs.vessel.Damping, at u = 0
    for sway and yaw). Current adds its speed to u and v.
    """
    from envs import vessel

    g = vessel.GUNNERUS
    d, t = g.damping, g.thrusters

    def speed(lin, quad, force):  # (-lin) x + (-quad) x² = force, x ≥ 0
        a, b = -lin, -quad
        return (-a + math.sqrt(a * a + 4 * b * force)) / (2 * b)

    u_hi = speed(d.X_u, d.X_uu, 2 * t.azimuth_thrust_max)
    u_lo = -speed(d.X_u, d.X_uu, -2 * t.azimuth_thrust_min)
    v = speed(d.Y_v, d.Y_vv, 2 * t.azimuth_thrust_max + t.bow_thrust_max)
    moment = 2 * t.azimuth_thrust_max * abs(t.azimuth_x) + t.bow_thrust_max * t.bow_x
    r = speed(d.N_r, d.N_rr, moment)
    c = float((env_kwargs or {}).get("current_speed", 0.0))
    return np.array([u_lo - c, -v - c, -r]), np.array([u_hi + c, v + c, r])


def random_states(cfg: DistillConfig, n: int | None = None) -> np.ndarray:
    """(n, 9) float32 random observations (module docstring: ``random_mode``)."""
    import envs
    from gymnasium.vector import AutoresetMode

    n = cfg.n_random if n is None else int(n)
    if n == 0:
        return np.zeros((0, 9), dtype=np.float32)
    kwargs = cfg.env()
    lo, hi = velocity_envelope(kwargs)
    lo, hi = lo * cfg.random_velocity_fraction, hi * cfg.random_velocity_fraction
    rng = np.random.default_rng([cfg.seed, 7])
    pose_kwargs = dict(min_start_distance=0.0, max_start_distance=cfg.random_max_distance, start_clearance=0.5)
    want = n if cfg.random_mode == "harbour" else 256
    vec = envs.make_vec(int(min(64, want)), cfg.env_id, autoreset_mode=AutoresetMode.DISABLED, hulls_per_model=16,
                        **{**kwargs, **pose_kwargs})
    try:
        obs, _ = vec.reset(seed=cfg.stream("random"))
        chunks = [obs]
        while sum(len(c) for c in chunks) < want:
            obs, _ = vec.reset()  # each vessel draws its next start from its own generator
            chunks.append(obs)
    finally:
        vec.close()
    poses = np.concatenate(chunks)[:want].astype(np.float32)
    if cfg.random_mode == "harbour":
        out = poses
    else:
        d_max = 1.1 * float(poses[:, 7].max())
        out = np.zeros((n, 9), dtype=np.float32)
        rad = cfg.random_max_distance * np.sqrt(rng.uniform(0, 1, n))
        ang = rng.uniform(-math.pi, math.pi, n)
        out[:, 0], out[:, 1] = rad * np.cos(ang), rad * np.sin(ang)
        out[:, 2] = rng.uniform(-math.pi, math.pi, n)
        out[:, 7] = rng.uniform(0.0, d_max, n)
        out[:, 8] = rng.uniform(-math.pi, math.pi, n)
    out[:, 3:6] = rng.uniform(lo, hi, (n, 3))
    out[:, 6] = 0.0
    return out


def draw_starts(cfg: DistillConfig, stream: str, n: int, round_: int = 0) -> np.ndarray:
    from envs.starts import draw_starts as _draw

    return _draw(cfg.env_id, int(n), cfg.stream(stream, round_), cfg.env_kwargs)


def label(teacher, X: np.ndarray, chunk: int = 65_536) -> np.ndarray:
    """The teacher's actions (n, 5) float32 on observations X (n, 9), in chunks."""
    out = np.empty((len(X), 5), dtype=np.float32)
    for lo in range(0, len(X), chunk):
        out[lo:lo + chunk] = teacher(np.ascontiguousarray(X[lo:lo + chunk], dtype=np.float32))
    return out


def policy_driven(cfg: DistillConfig, round_: int, n: int) -> np.ndarray:
    """(n,) bool: which of round ``round_``'s starts the policy drives (method "dagger"; else none).

    Start k is policy-driven iff ``default_rng([seed, 17, round, k]).random() < β_r``, β_r =
    beta0 · beta_decay^(round − 1): a draw per start, so the choice does not depend on how many
    starts there are, nor on batch or workers.
    """
    if cfg.method != "dagger" or round_ < 1:
        return np.zeros(n, dtype=bool)
    beta = cfg.beta0 * cfg.beta_decay ** (round_ - 1)
    u = np.array([np.random.default_rng([cfg.seed, MIXTURE_SEED, round_, k]).random() for k in range(n)])
    return u < beta


def crash_weights(obs: np.ndarray, steps_to_crash: np.ndarray, *, crash_weight: float, crash_horizon: int,
                  near_weight: float, near_length: float) -> np.ndarray:
    """(n,) float64 sample weights of method "crash" (module docstring).

    ``steps_to_crash``: for a state of an episode that crashed, the steps from it to the crash
    (1 for the last state: its action led into the contact); inf for every other state. d_o
    (``envs.episodes.OBS_NAMES``, m, signed: negative inside an obstacle) is clipped at 0, so a
    state in contact weighs as one touching.
    """
    from envs.episodes import OBS_NAMES

    d_o = np.maximum(np.asarray(obs, dtype=np.float64)[:, OBS_NAMES.index("d_o")], 0.0)
    before = np.asarray(steps_to_crash, dtype=np.float64) <= crash_horizon
    return 1.0 + crash_weight * before + near_weight * np.exp(-d_o / near_length)


def viper_weights(advantage: np.ndarray, viper_scale: float) -> np.ndarray:
    """(n,) float64 sample weights of method "viper": 1 + viper_scale · max(0, −A) / mean(max(0, −A)),
    all 1 where no A is negative."""
    cost = np.maximum(0.0, -np.asarray(advantage, dtype=np.float64))
    mean = float(cost.mean()) if len(cost) else 0.0
    return np.ones(len(cost)) if mean <= 0.0 else 1.0 + viper_scale * cost / mean


def one_step_advantage(ro: rollouts.Rollouts, value, reward: np.ndarray, gamma: float,
                       max_episode_steps: int) -> np.ndarray:
    """A(s_t) = r_t + γ V(s_{t+1}) − V(s_t) on every row of ``ro`` (float64 (S,)).

    ``value``: raw observations (n, 9) → V (n,); ``reward`` (S,): the reward V is of. After an
    episode's last step V is 0 where it ended the episode (docked, crashed, or a timeout before
    ``max_episode_steps``: the vessel left the area) and V(final observation) where the step
    limit cut it.
    """
    v = np.asarray(value(ro.obs), dtype=np.float64)
    v_next = np.empty_like(v)
    v_next[:-1] = v[1:]
    from envs.task import TIMEOUT

    cut = (ro.outcome == TIMEOUT) & (ro.steps >= max_episode_steps)
    after = np.zeros(ro.n_episodes)
    if cut.any():
        after[cut] = value(ro.final_obs[cut])
    v_next[ro.offsets[1:] - 1] = after
    return np.asarray(reward, dtype=np.float64) + gamma * v_next - v


@dataclasses.dataclass
class ViperCritic:
    """What method "viper" weighs states with: the teacher's critic ``value``, the reward it is of, γ."""

    value: object
    reward: object  # agents.critic.TrainingReward
    gamma: float
    max_episode_steps: int

    def advantage(self, ro: rollouts.Rollouts) -> np.ndarray:
        from agents.critic import next_observations

        r = self.reward(ro.reward, ro.obs, next_observations(ro.obs, ro.offsets, ro.final_obs))
        return one_step_advantage(ro, self.value, r, self.gamma, self.max_episode_steps)


def viper_critic(cfg: DistillConfig, teacher) -> ViperCritic:
    """The teacher's critic for method "viper"; ValueError where the teacher has none, or where it
    estimates returns of another reward than the distillation env's."""
    fix = "python -m agents.critic POLICY.pt --out POLICY_WITH_CRITIC.pt"
    critic = getattr(teacher, "critic", None)
    if critic is None:
        raise ValueError(f"method 'viper' weighs states by the teacher's critic, and the teacher carries none "
                         f"(a policy file without a critic, or another controller): fit one with `{fix}` "
                         f"and distil from that file")
    import envs
    from agents.critic import TrainingReward, reward_mismatch, reward_spec
    from gymnasium.vector import AutoresetMode

    vec = envs.make_vec(1, cfg.env_id, autoreset_mode=AutoresetMode.DISABLED, **cfg.env_kwargs)
    try:
        want, max_steps = reward_spec(vec), int(vec.vessel_config(0).max_episode_steps)
    finally:
        vec.close()
    diff = reward_mismatch(critic.info["reward"], want)
    if diff:
        raise ValueError(f"method 'viper': the teacher's critic ({critic.info.get('source', '?')}) estimates returns "
                         f"of another env reward than {cfg.env_id}'s: {'; '.join(diff)}; fit one on this env with "
                         f"`{fix}`")
    return ViperCritic(critic, TrainingReward(critic.info["reward"]), float(critic.info["gamma"]), max_steps)


def _steps_to_crash(ro: rollouts.Rollouts, rows: np.ndarray) -> np.ndarray:
    """Steps from each row to its episode's crash (inf where the episode did not crash)."""
    ep = ro.episode_of_row[rows]
    out = (ro.steps[ep] - ro.step_index[rows]).astype(np.float64)
    out[ro.outcome_names()[ep] != "crashed"] = np.inf
    return out


def _rows_of(ro: rollouts.Rollouts, episodes: np.ndarray, stride: int) -> np.ndarray:
    keep = np.isin(ro.episode_of_row, episodes)
    if stride > 1:
        keep &= ro.step_index % stride == 0
    return np.flatnonzero(keep)


def _subsample(idx_or_n, cap: int, rng: np.random.Generator) -> np.ndarray:
    n = idx_or_n if isinstance(idx_or_n, int) else len(idx_or_n)
    pick = np.arange(n) if n <= cap else np.sort(rng.choice(n, cap, replace=False))
    return pick if isinstance(idx_or_n, int) else np.asarray(idx_or_n)[pick]


# ----------------------------------------------------------------------------- the run
class Distiller:
    """One distillation run in ``out_dir`` (resumable per round, see the module docstring).

    ``reuse``: another run's folder, of the same teacher, whose ``round0_key`` is this run's: its
    round-0 data, held-out run and check-batch policy rates are copied instead of recomputed
    (they would come out the same, bit for bit); ignored where it does not match or has not
    finished round 0.
    """

    def __init__(self, cfg: DistillConfig, teacher, out_dir: str | Path, *, resume: bool = False,
                 teacher_info: dict | None = None, log=print, workers: int = 1, reuse: str | Path | None = None):
        from common.io import write_json

        # before any file: a teacher that cannot weigh states for "viper" is refused here
        self.viper = viper_critic(cfg, teacher) if cfg.method == "viper" else None
        self.workers = int(workers)  # processes for rollouts (bench.rollouts.run); results do not depend on it
        self.cfg, self.teacher, self.out = cfg, teacher, Path(out_dir)
        self.log = log or (lambda *a, **k: None)
        self.teacher_info = teacher_info or {}
        cfg_path = self.out / "config.json"
        if cfg_path.exists():
            saved = json.loads(cfg_path.read_text())
            if not resume:
                raise ValueError(f"{self.out} already holds a distillation run; pass resume=True (--resume) "
                                 "to continue it or choose another directory")
            have, want = DistillConfig.as_saved(saved.get("config", {})), json.loads(json.dumps(cfg.to_dict()))
            if have != want:
                diff = sorted(k for k in want if have.get(k) != want[k])
                raise ValueError(f"{self.out}: the saved config differs from this one in {diff}; a resumed run "
                                 "must use the same config")
        else:
            from common.provenance import provenance

            write_json(cfg_path, {"config": cfg.to_dict(), "teacher": self.teacher_info,
                                  "provenance": provenance()})
        self.reuse = self._donor(reuse)
        self.metrics = self._load_metrics()

    # -- files
    def _donor(self, reuse) -> Path | None:
        if reuse is None or Path(reuse).resolve() == self.out.resolve():
            return None
        reuse = Path(reuse)
        try:
            saved = json.loads((reuse / "config.json").read_text())
            rounds = json.loads((reuse / "metrics.json").read_text())["rounds"]
            other = DistillConfig.from_dict(saved["config"])
        except (OSError, ValueError, KeyError):
            return None
        same = other.round0_key() == self.cfg.round0_key() and \
            saved.get("teacher") == json.loads(json.dumps(self.teacher_info, default=float))
        return reuse if same and rounds and (reuse / "data_000.npz").exists() else None

    def _load_metrics(self) -> list[dict]:
        p = self.out / "metrics.json"
        if not p.exists():
            return []
        rounds = json.loads(p.read_text())["rounds"]
        for r, m in enumerate(rounds):
            if m.get("round") != r or not self.model_path(r).exists() or \
                    not (self.out / f"data_{r:03d}.npz").exists():
                raise ValueError(f"{p}: round {r} is listed but its files are missing or out of order")
        return rounds

    def _write_metrics(self) -> None:
        from common.io import write_json
        from common.provenance import provenance

        write_json(self.out / "metrics.json", {"config": self.cfg.to_dict(), "teacher": self.teacher_info,
                                               "rounds": self.metrics, "provenance": provenance()})

    def _save_data(self, r: int, X: np.ndarray, A: np.ndarray, source: np.ndarray,
                   W: np.ndarray | None = None) -> None:
        import io

        from common.io import write_atomic

        arrays = dict(X=X.astype(np.float32), A=A.astype(np.float32), source=source.astype(np.int8))
        if W is not None:
            arrays["W"] = np.asarray(W, dtype=np.float64)
        buf = io.BytesIO()
        np.savez(buf, **arrays)
        write_atomic(self.out / f"data_{r:03d}.npz", buf.getvalue())

    def load_data(self, upto: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Everything collected in rounds 0 … ``upto`` (X, A, source)."""
        parts = []
        for r in range(upto + 1):
            with np.load(self.out / f"data_{r:03d}.npz") as z:
                parts.append((z["X"], z["A"], z["source"]))
        return tuple(np.concatenate(c) for c in zip(*parts))

    def load_weights(self, upto: int) -> np.ndarray | None:
        """The sample weights of rounds 0 … ``upto`` (methods "crash", "viper"; 1 in a round without
        any), or None where no round has any."""
        parts, any_w = [], False
        for r in range(upto + 1):
            with np.load(self.out / f"data_{r:03d}.npz") as z:
                any_w |= "W" in z.files
                parts.append(z["W"] if "W" in z.files else np.ones(len(z["source"])))
        return np.concatenate(parts) if any_w else None

    def model_path(self, r: int) -> Path:
        """Round r's surrogate: ``tree_<r>.json`` (lmt), ``model_<r>.<family>`` (the other families)."""
        if self.cfg.family == "lmt":
            return self.out / f"tree_{r:03d}.json"
        return self.out / f"model_{r:03d}.{self.cfg.family}"

    tree_path = model_path

    def load_tree(self, r: int | None = None):
        """Round r's surrogate (default: the last listed round's)."""
        from bench import surrogates

        r = len(self.metrics) - 1 if r is None else r
        return surrogates.load(self.model_path(r))

    # -- cached evaluation sets
    def _copy_from_donor(self, name: str) -> bool:
        from common.io import write_atomic

        src = None if self.reuse is None else self.reuse / name
        if src is None or not src.exists():
            return False
        write_atomic(self.out / name, src.read_bytes())
        return True

    def heldout(self) -> rollouts.Rollouts:
        p = self.out / "heldout.npz"
        if p.exists() or self._copy_from_donor("heldout.npz"):
            return rollouts.Rollouts.load(p)
        starts = draw_starts(self.cfg, "heldout", self.cfg.heldout_starts)
        ro = rollouts.run(self.cfg.env_id, starts, self.teacher, batch=self.cfg.batch, drive_name="policy",
                          env_kwargs=self.cfg.env(), workers=self.workers)
        ro.save(p)
        return ro

    def check_policy(self) -> dict:
        from common.io import write_json

        p = self.out / "check_policy.json"
        if p.exists() or (self.cfg.check_starts and self._copy_from_donor("check_policy.json")):
            return json.loads(p.read_text())
        if self.cfg.check_starts == 0:
            return {}
        starts = draw_starts(self.cfg, "check", self.cfg.check_starts)
        ro = rollouts.run(self.cfg.env_id, starts, self.teacher, batch=self.cfg.batch, drive_name="policy",
                          env_kwargs=self.cfg.env(), workers=self.workers)
        rates = scores_lib.outcome_rates(ro)
        write_json(p, rates)
        return rates

    # -- rounds
    def _weights(self, X: np.ndarray, steps_to_crash: np.ndarray) -> np.ndarray | None:
        if self.cfg.method != "crash":
            return None
        c = self.cfg
        return crash_weights(X, steps_to_crash, crash_weight=c.crash_weight, crash_horizon=c.crash_horizon,
                             near_weight=c.near_weight, near_length=c.near_length)

    def _round0_from_donor(self):
        with np.load(self.reuse / "data_000.npz") as z:
            X, A, S = z["X"], z["A"], z["source"]
            W = z["W"] if "W" in z.files else None
        m0 = json.loads((self.reuse / "metrics.json").read_text())["rounds"][0]
        info = {k: m0[k] for k in ("random_s", "collect_outcomes", "collected", "collect_s") if k in m0}
        return X, A, S, W, {**info, "round0_from": self.reuse.name}

    def collect(self, r: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
        """Round r's new states (X, A, source) and what happened while collecting them.

        The sample weights of methods "crash" and "viper" come with the info, as ``info["_weights"]``.
        """
        cfg = self.cfg
        if r == 0 and self.reuse is not None:
            X, A, S, W, info = self._round0_from_donor()
            return X, A, S, {**info, "_weights": W}
        rng = np.random.default_rng([cfg.seed, 11, r])
        t0 = time.perf_counter()
        info: dict = {}
        if r == 0:
            Xr = random_states(cfg)
            Ar = label(self.teacher, Xr)
            info["random_s"] = time.perf_counter() - t0
            parts = [(Xr, Ar, np.zeros(len(Xr), dtype=np.int8), np.full(len(Xr), np.inf))]
            if cfg.rollout_starts:
                starts = draw_starts(cfg, "rollout", cfg.rollout_starts)
                ro = rollouts.run(cfg.env_id, starts, self.teacher, batch=cfg.batch, drive_name="policy",
                                  env_kwargs=cfg.env(), workers=self.workers)
                rows = _rows_of(ro, np.arange(ro.n_episodes), cfg.state_stride)
                parts.append((ro.obs[rows], ro.actions[rows], np.ones(len(rows), dtype=np.int8),
                              _steps_to_crash(ro, rows)))
                info["collect_outcomes"] = scores_lib.outcome_rates(ro)
            X, A, S, T = (np.concatenate(c) for c in zip(*parts))
        else:
            X, A, S, T = self._collect_round(r, info)
        W = self._weights(X, T)
        advantage = info.pop("_advantage", None)
        if advantage is not None:
            W = viper_weights(advantage, cfg.viper_scale)
            info["advantage"] = {"gamma": self.viper.gamma, "negative_fraction": float(np.mean(advantage < 0)),
                                 "mean": float(advantage.mean()), "min": float(advantage.min()),
                                 "mean_cost": float(np.maximum(0.0, -advantage).mean())} if len(advantage) else {}
        info["collected"] = int(len(X))
        keep = _subsample(len(X), cfg.max_new_per_round, rng)
        info["collect_s"] = time.perf_counter() - t0
        if W is not None:
            info["weight_sum"], info["weight_max"] = float(W[keep].sum()), float(W[keep].max(initial=0.0))
        return X[keep], A[keep], S[keep], {**info, "_weights": None if W is None else W[keep]}

    def _collect_round(self, r: int, info: dict):
        """Round r ≥ 1: (X, A, source, steps to crash) of the episodes the method keeps, in start order."""
        cfg = self.cfg
        tree = rollouts.TreeController(self.load_tree(r - 1), cfg.target)
        starts = draw_starts(cfg, "round", cfg.starts_per_round, r)
        by_policy = policy_driven(cfg, r, len(starts))
        by_tree = np.flatnonzero(~by_policy)
        parts = []  # (global episode of each row, X, A, steps to crash, advantage ("viper"; else 0))
        if len(by_tree):
            ro = rollouts.run(cfg.env_id, starts[by_tree], tree, self.teacher, batch=cfg.batch, drive_name="tree",
                              beside_name="policy", env_kwargs=cfg.env(), workers=self.workers)
            names = ro.outcome_names()
            chosen = np.arange(ro.n_episodes) if cfg.method == "dagger" else np.flatnonzero(names != "docked")
            rows = _rows_of(ro, chosen, cfg.state_stride)
            adv = self.viper.advantage(ro)[rows] if self.viper is not None else np.zeros(len(rows))
            parts.append((by_tree[ro.episode_of_row[rows]], ro.obs[rows], ro.beside[rows], _steps_to_crash(ro, rows),
                          adv))
            info["collect_outcomes"] = scores_lib.outcome_rates(ro)
            info["collect_episodes"] = {"outcome": names.tolist(), "steps": ro.steps.tolist()}
            info["collect_episodes_used"] = int(len(chosen))
            info["collect_fidelity"] = scores_lib.fidelity_on(ro, cfg.cut)
        if cfg.method == "dagger":
            info["beta"] = cfg.beta0 * cfg.beta_decay ** (r - 1)
            info["policy_driven_starts"] = np.flatnonzero(by_policy).tolist()
        if by_policy.any():
            idx = np.flatnonzero(by_policy)
            ro_p = rollouts.run(cfg.env_id, starts[idx], self.teacher, batch=cfg.batch, drive_name="policy",
                                env_kwargs=cfg.env(), workers=self.workers)
            rows = _rows_of(ro_p, np.arange(ro_p.n_episodes), cfg.state_stride)
            parts.append((idx[ro_p.episode_of_row[rows]], ro_p.obs[rows], ro_p.actions[rows],
                          _steps_to_crash(ro_p, rows), np.zeros(len(rows))))  # the teacher's own action: A = 0
            info["collect_policy_outcomes"] = scores_lib.outcome_rates(ro_p)
            info["collect_episodes_used"] = info.get("collect_episodes_used", 0) + int(ro_p.n_episodes)
        ep, X, A, T, D = (np.concatenate(c) for c in zip(*parts))
        if len(parts) > 1:  # rows in start order, each episode's in time order, as one run would give them
            order = np.argsort(ep, kind="stable")
            X, A, T, D = X[order], A[order], T[order], D[order]
        if self.viper is not None:
            info["_advantage"] = D
        return X, A, np.full(len(X), 2, dtype=np.int8), T

    def fit(self, r: int):
        cfg = self.cfg
        X, A, S = self.load_data(r)
        W = self.load_weights(r)
        n_all = len(X)
        keep = _subsample(n_all, cfg.max_samples, np.random.default_rng([cfg.seed, 13, r]))
        X, A, S = X[keep], A[keep], S[keep]
        W = None if W is None else W[keep]
        Y = rollouts.targets_from_actions(A, cfg.target)
        X = X.astype(np.float64)
        extra = {}
        t0, c0 = time.perf_counter(), time.process_time()
        if cfg.method == "prune":
            from lmt import prune

            big = cfg.surrogate(r, max_leaves=cfg.prune_from_leaves).fit(X, Y, sample_weight=W)
            extra["n_leaves_before_prune"] = int(big.get_n_leaves())
            tree = prune(big, X, Y, cfg.max_leaves, sample_weight=W)
        else:
            tree = cfg.surrogate(r).fit(X, Y, sample_weight=W)
        fit = {"fit_wall_s": time.perf_counter() - t0, "fit_cpu_s": time.process_time() - c0}
        sizes = {"n_collected_total": int(n_all), "n_fit": int(len(X)),
                 "n_fit_by_source": {name: int(np.sum(S == k)) for k, name in enumerate(SOURCES)}}
        return tree, {**fit, **sizes, **extra}

    def run_round(self, r: int) -> dict:
        from bench import surrogates

        cfg = self.cfg
        t0 = time.perf_counter()
        X, A, S, info = self.collect(r)
        self._save_data(r, X, A, S, info.pop("_weights", None))
        tree, fit = self.fit(r)
        surrogates.save(tree, self.model_path(r))
        ctl = rollouts.TreeController(tree, cfg.target)
        held = rollouts.relabel(self.heldout(), ctl, "tree")
        fid = scores_lib.fidelity_on(held, cfg.cut)
        check = {}
        if cfg.check_starts:
            starts = draw_starts(cfg, "check", cfg.check_starts)
            ro = rollouts.run(cfg.env_id, starts, ctl, batch=cfg.batch, drive_name="tree", env_kwargs=cfg.env(),
                              workers=self.workers)
            check = scores_lib.outcome_rates(ro)
        lo, hi = tree.get_depth_range() if cfg.family == "lmt" else (NA, NA)
        leaves = surrogates.n_leaves(tree)
        m = {"round": r, "n_new": int(len(X)), **fit, "n_leaves": NA if leaves is None else int(leaves),
             "depth_min": lo, "depth_max": hi, "heldout_fidelity": fid, "check_tree": check,
             "check_policy": self.check_policy(), **info, "round_s": time.perf_counter() - t0}
        if cfg.family != "lmt":
            m.update(family=cfg.family, n_params=int(surrogates.n_params(tree)))
        return m

    def run(self) -> list[dict]:
        for r in range(len(self.metrics), self.cfg.rounds + 1):
            m = self.run_round(r)
            self.metrics.append(m)
            self._write_metrics()
            f = m["heldout_fidelity"]
            ct, cp = m["check_tree"], m["check_policy"]
            depth = NA if m["depth_min"] == NA else f"{m['depth_min']}-{m['depth_max']}"
            self.log(f"round {r}: {m['n_new']:,} new, {m['n_fit']:,} fitted, {m['n_leaves']} leaves "
                     f"(depth {depth}), fit {m['fit_wall_s']:.1f} s; held-out MAE % "
                     + " ".join(f"{scores_lib.OUTPUTS[j]} {f[scores_lib.OUTPUTS[j]]['mae_pct']:.2f}"
                                for j in scores_lib.PAPER_ORDER)
                     + (f"; check: tree docked {ct['docked_rate']:.2f} crashed {ct['crashed_rate']:.2f}, policy "
                        f"docked {cp['docked_rate']:.2f} crashed {cp['crashed_rate']:.2f}" if ct else "")
                     + f" ({m['round_s']:.0f} s)")
        return self.metrics


def fit_on(run_dir: str | Path, round_: int | None = None, tree: dict | None = None, *, seed: int | None = None,
           max_samples: int | None = None, target: str | None = None, family: str | None = None):
    """Refit a surrogate on the data a run collected up to ``round_`` (default: its last), with other settings.

    For matrices that share one data collection across tree settings: ``tree`` overrides
    the run's tree kwargs, ``seed`` the jitter seed, ``max_samples`` the cap, ``family`` the
    surrogate's family; the run's method fits it (its stored sample weights included).
    Returns (surrogate, fit info) as ``Distiller.fit`` does.
    """
    run_dir = Path(run_dir)
    saved = json.loads((run_dir / "config.json").read_text())["config"]
    cfg = DistillConfig.from_dict(saved)
    d = Distiller.__new__(Distiller)  # read-only view of the run: no config written
    d.cfg, d.out, d.metrics = cfg, run_dir, []
    d.metrics = Distiller._load_metrics(d)  # the run's own files, before its settings change
    changes = {}
    if tree is not None:
        changes["tree"] = {**cfg.tree, **tree}
    for name, value in (("seed", seed), ("max_samples", max_samples), ("target", target), ("family", family)):
        if value is not None:
            changes[name] = value
    d.cfg = dataclasses.replace(cfg, **changes)
    d.cfg.__post_init__()
    r = len(d.metrics) - 1 if round_ is None else int(round_)
    if not 0 <= r < len(d.metrics):
        raise ValueError(f"{run_dir} has rounds 0..{len(d.metrics) - 1}, got round {round_!r}")
    return d.fit(r)


def distill(cfg: DistillConfig, teacher, out_dir: str | Path, *, resume: bool = False,
            teacher_info: dict | None = None, log=print, workers: int = 1):
    """Run (or resume) a distillation; returns (final tree, per-round metrics)."""
    d = Distiller(cfg, teacher, out_dir, resume=resume, teacher_info=teacher_info, log=log, workers=workers)
    metrics = d.run()
    return d.load_tree(), metrics


def markdown_summary(metrics: list[dict]) -> str:
    from common.io import markdown_table

    rows = []
    for m in metrics:
        f = m["heldout_fidelity"]
        ct = m.get("check_tree") or {}
        rows.append([m["round"], f"{m['n_new']:,}", f"{m['n_fit']:,}", m["n_leaves"],
                     NA if m["depth_min"] == NA else f"{m['depth_min']}-{m['depth_max']}", f"{m['fit_wall_s']:.1f}",
                     *(f"{f[scores_lib.OUTPUTS[j]]['mae_pct']:.2f}" for j in scores_lib.PAPER_ORDER),
                     f"{100 * ct['docked_rate']:.0f}" if ct else "", f"{100 * ct['crashed_rate']:.0f}" if ct else ""])
    header = ["round", "new", "fitted", "leaves", "depth", "fit s", "f1 %", "f2 %", "α1 %", "α2 %", "f3 %",
              "tree docked %", "tree crashed %"]
    return markdown_table(header, rows)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="dockbench distill", description="Distil the policy into a linear model tree "
                                "(iterative data collection, paper §III).")
    p.add_argument("--policy", required=True, help="policy file (agents.load_policy), 'scripted' (the baseline), "
                   "sb3:MODEL.zip, MODULE:ATTR or FILE.py:ATTR (a controller of your own; bench/controllers.py)")
    p.add_argument("--out", required=True, help="run directory")
    p.add_argument("--env", default=None, help="env id (default: the config's)")
    p.add_argument("--config", default=None, help="DistillConfig JSON (fields of bench.distill.DistillConfig)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out")
    p.add_argument("--workers", type=int, default=2, help="processes for rollouts (results do not depend on it)")
    p.add_argument("overrides", nargs="*", help="key=value (e.g. rounds=4 tree.max_leaves=256)")
    args = p.parse_args(argv)
    out = Path(args.out)
    if args.resume and (out / "config.json").exists() and not args.config and not args.overrides:
        cfg = DistillConfig.from_dict(json.loads((out / "config.json").read_text())["config"])
    else:
        base = DistillConfig.from_dict(json.loads(Path(args.config).read_text())) if args.config else DistillConfig()
        if args.env:
            base = base.override([f"env_id={args.env}"])
        cfg = base.override(args.overrides)
    from bench.controllers import ControllerError

    try:  # before the run folder: a controller that cannot be scored leaves no files
        policy, info = rollouts.load_teacher(args.policy, cfg.env_id)
    except ControllerError as exc:
        print(f"dockbench distill: {exc}", file=sys.stderr)
        return 2
    d = Distiller(cfg, policy, out, resume=args.resume, teacher_info=info, workers=args.workers)
    metrics = d.run()
    from common.io import write_atomic

    write_atomic(out / "summary.md", "# Distillation rounds\n\n" + markdown_summary(metrics) + "\n\nHeld-out MAE "
                 f"in % of range (steps < {cfg.cut}); check batch: {cfg.check_starts} starts.\n")
    print(markdown_summary(metrics))
    return 0


if __name__ == "__main__":
    sys.exit(main())
