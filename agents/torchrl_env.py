"""A native TorchRL env around the batched AsvDocking env (N vessels, one MuJoCo model).

Why not ``GymWrapper``: it rejects gymnasium 1.x vector envs unless autoreset is
DISABLED and costs ~158 µs a step against 63 µs raw. This class calls
``AsvDockingVectorEnv`` (autoreset DISABLED) directly: batch_size ``[N]``, partial
resets through TorchRL's ``"_reset"`` mask → ``reset(options={"reset_mask": ...})``.

Keys: ``observation`` (N, 9) float32 (paper eq. 2), ``action`` (N, 5) in [-1, 1]
(paper eq. 1), ``reward`` (N, 1), ``done``/``terminated``/``truncated`` (N, 1) and
``outcome`` (N, 1) int64: 0 running, 1 docked, 2 crashed, 3 timeout (incl. left the
area), the codes of ``envs.task``.
"""

from __future__ import annotations

import numpy as np
import torch
from gymnasium.vector import AutoresetMode
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase
from torchrl.envs.transforms import Transform

import envs
from envs import task as task_lib

_OUTCOME_CODE = {name: code for code, name in enumerate(task_lib.OUTCOME_NAMES)}


class ActionMap(Transform):
    """The agent acts in ``z``; the env gets ``agents.models.map_action(z)`` (e.g. linear in
    thrust). The collector stores z, so PPO's log-probs are of what the actor sampled."""

    def __init__(self, action_map: str):
        super().__init__(in_keys_inv=["action"], out_keys_inv=["action"])
        from .models import map_action

        map_action(torch.zeros(5), action_map)  # validates
        self.action_map = action_map

    def _inv_apply_transform(self, action: torch.Tensor) -> torch.Tensor:
        from .models import map_action

        return map_action(action, self.action_map)


def make_vec_env(num_envs: int, env_id: str = "AsvDocking-v0", kwargs: dict | None = None,
                 task: dict | None = None, autoreset_mode=AutoresetMode.DISABLED, threads: int | None = None,
                 mix: list[str] | None = None, physics: str = "auto"):
    """The batched env with DockingConfig ``kwargs`` and DockingTask overrides ``task``, stepping
    its models on ``threads`` threads (None: the cores this process may use) with ``physics``
    (``AsvDockingVectorEnv``'s). ``mix``: ids whose settings the models take in turn
    (``envs.make_mixed_vec``) instead of ``env_id``'s."""
    kwargs = dict(kwargs or {})
    if task:
        kwargs["task"] = task_lib.DockingTask(**task)
    if mix:
        return envs.make_mixed_vec(num_envs, mix, autoreset_mode=autoreset_mode, threads=threads, physics=physics,
                                   **kwargs)
    return envs.make_vec(num_envs, env_id, autoreset_mode=autoreset_mode, threads=threads, physics=physics, **kwargs)


def slip_regions(harbour, depth: float = 160.0, *, named: bool = False) -> list:
    """(xmin, ymin, xmax, ymax) boxes, m, beside each pier on its far side from the berth and
    below its tip, ``depth`` m wide: where the straight line to the berth runs through the pier.
    ``named``: (pier name, box) pairs instead."""
    out = []
    bx = harbour.berth.x
    for o in harbour.obstacles:
        if o.kind != "pier":
            continue
        pts = np.asarray(o.outline, dtype=float)
        x0, y0 = pts.min(axis=0)
        x1, y1 = pts.max(axis=0)
        if bx < x0:
            box = (x1, y0, x1 + depth, y1)
        elif bx > x1:
            box = (x0 - depth, y0, x0, y1)
        else:
            continue
        out.append((o.name, box) if named else box)
    return out


def _in_box(obs: np.ndarray, box: tuple[float, float, float]) -> np.ndarray:
    """Hulls within (position m, heading rad, speed m/s) of the berth, from observations (n, 9)."""
    pos, head, speed = box
    return ((np.hypot(obs[:, 0], obs[:, 1]) <= pos) & (np.abs(obs[:, 2]) <= head)
            & (np.hypot(obs[:, 3], obs[:, 4]) <= speed))


class AsvDockingTorchEnv(EnvBase):
    """``AsvDockingVectorEnv`` as a TorchRL ``EnvBase`` with batch_size ``[num_envs]``."""

    batch_locked = True

    def __init__(self, num_envs: int, env_id: str = "AsvDocking-v0", *, kwargs: dict | None = None,
                 task: dict | None = None, device: str = "cpu", threads: int | None = None,
                 mix: list[str] | None = None, physics: str = "auto"):
        super().__init__(device=device, batch_size=torch.Size([int(num_envs)]))
        self.env_id = env_id
        self.vec = make_vec_env(num_envs, env_id, kwargs, task, threads=threads, mix=mix, physics=physics)
        self._task = task_lib.DockingTask(**(task or {}))
        self._box: tuple[float, float, float] | None = None  # training docking box (set_training_box)
        self._slip_mask: np.ndarray | None = None  # vessels that start behind the piers (set_slip_starts)
        n = self.vec.num_envs
        self._dwell_steps = 0  # set_dwell: steps a vessel must stay in the dwell box to dock
        self._dwell_box = (0.0, 0.0, 0.0)
        self._dwell_count = np.zeros(n, dtype=np.int64)
        space = self.vec.single_observation_space
        low = torch.as_tensor(space.low).expand(n, 9).clone()
        high = torch.as_tensor(space.high).expand(n, 9).clone()
        self.observation_spec = Composite(
            observation=Bounded(low, high, shape=(n, 9), dtype=torch.float32, device=device),
            outcome=Categorical(len(task_lib.OUTCOME_NAMES), shape=(n, 1), dtype=torch.int64, device=device),
            shape=(n,), device=device)
        self.action_spec = Bounded(-1.0, 1.0, shape=(n, 5), dtype=torch.float32, device=device)
        self.reward_spec = Unbounded(shape=(n, 1), dtype=torch.float32, device=device)
        self.done_spec = Composite(
            done=Categorical(2, shape=(n, 1), dtype=torch.bool, device=device),
            terminated=Categorical(2, shape=(n, 1), dtype=torch.bool, device=device),
            truncated=Categorical(2, shape=(n, 1), dtype=torch.bool, device=device),
            shape=(n,), device=device)
        self._pending_seed: int | None = None
        self._berth_starts: tuple[np.ndarray, float, float] | None = None
        self._replay_mask: np.ndarray | None = None
        self._replay = np.zeros((0, 6))  # starts of failed episodes, newest last
        self._replay_capacity = 0
        self._zeros_bool = torch.zeros(n, 1, dtype=torch.bool)
        self._zeros_long = torch.zeros(n, 1, dtype=torch.int64)

    @property
    def num_envs(self) -> int:
        return self.vec.num_envs

    # ---------------------------------------------------------------- TorchRL API
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        n = self.num_envs
        mask = np.ones(n, dtype=bool)
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict.get("_reset").reshape(n).cpu().numpy().astype(bool)
        seed, self._pending_seed = self._pending_seed, None
        options = {"reset_mask": mask}
        if seed is not None and (self._berth_starts is not None or self._replay_mask is not None
                                 or self._slip_mask is not None):
            # starts drawn here come from the vessels' generators: seed them first
            self.vec.reset(seed=seed, options={"reset_mask": np.zeros(n, dtype=bool)})
            seed = None
        if self._berth_starts is not None:
            group = self._berth_starts[0] & mask
            if group.any():
                options["starts"] = [self._draw_berth_start(i) if group[i] else None for i in range(n)]
        if self._replay_mask is not None and len(self._replay) and (self._replay_mask & mask).any():
            starts = options.get("starts", [None] * n)
            for i in np.flatnonzero(self._replay_mask & mask):
                starts[i] = self._replay[int(self.vec._rngs[i].integers(len(self._replay)))].copy()
            options["starts"] = starts
        if self._slip_mask is not None and (self._slip_mask & mask).any():
            starts = options.get("starts", [None] * n)
            for i in np.flatnonzero(self._slip_mask & mask):
                starts[i] = self._draw_slip_start(i)
            options["starts"] = starts
        obs, _ = self.vec.reset(seed=seed, options=options)
        self._dwell_count[mask] = 0
        return TensorDict({
            "observation": torch.from_numpy(obs),
            "outcome": self._zeros_long.clone(),
            "done": self._zeros_bool.clone(),
            "terminated": self._zeros_bool.clone(),
            "truncated": self._zeros_bool.clone(),
        }, batch_size=self.batch_size, device=self.device)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action").detach().cpu().numpy()
        obs, reward, terminated, truncated, info = self.vec.step(action)
        outcome = np.fromiter((_OUTCOME_CODE[s] for s in info["outcome"]), dtype=np.int64, count=self.num_envs)
        running = (outcome == _OUTCOME_CODE["running"]) & ~terminated & ~truncated
        if self._box is not None:
            # Training docking box (paper eq. 2's x̃, ỹ, ψ̃, u, v): inside it a running vessel
            # counts as docked, gets r_docked and ends its episode; the collector resets it.
            inside = _in_box(obs, self._box) & running
            if inside.any():
                outcome, reward, terminated = self._dock(inside, outcome, reward, terminated)
                running = running & ~inside
        if self._dwell_steps:
            # Dwell docking (training only): docked after _dwell_steps consecutive control steps
            # inside the dwell box; the env's own box must not end episodes (agents.config).
            self._dwell_count = np.where(_in_box(obs, self._dwell_box) & running, self._dwell_count + 1, 0)
            held = self._dwell_count >= self._dwell_steps
            if held.any():
                outcome, reward, terminated = self._dock(held, outcome, reward, terminated)
            self._dwell_count[terminated | truncated] = 0
        if self._replay_capacity and (terminated | truncated).any():
            failed = (terminated | truncated) & (outcome != _OUTCOME_CODE["docked"]) & self._replay_record
            if failed.any():
                self._replay = np.concatenate([self._replay, self.vec.starts[failed]])[-self._replay_capacity:]
        term = torch.from_numpy(terminated).view(-1, 1)
        trunc = torch.from_numpy(truncated).view(-1, 1)
        return TensorDict({
            "observation": torch.from_numpy(obs),
            "reward": torch.from_numpy(reward.astype(np.float32)).view(-1, 1),
            "outcome": torch.from_numpy(outcome).view(-1, 1),
            "done": term | trunc,
            "terminated": term,
            "truncated": trunc,
        }, batch_size=self.batch_size, device=self.device)

    def _dock(self, mask, outcome, reward, terminated):
        """Vessels in ``mask`` end their episode docked, with r_docked added (new arrays)."""
        outcome, reward = outcome.copy(), reward.copy()
        outcome[mask] = _OUTCOME_CODE["docked"]
        reward[mask] += self._task.r_docked
        return outcome, reward, terminated | mask

    def _set_seed(self, seed: int | None) -> None:
        # Consumed by the next reset: vessel i's start generator is seeded seed + i.
        self._pending_seed = None if seed is None else int(seed)

    # ------------------------------------------------------- checkpointable state
    def rng_state(self) -> list[dict]:
        """Bit-generator states of the vessels' start generators (for checkpoints)."""
        return [rng.bit_generator.state for rng in self.vec._rngs]

    def set_rng_state(self, states: list[dict]) -> None:
        if len(states) != self.num_envs:
            raise ValueError(f"need {self.num_envs} vessel RNG states, got {len(states)}")
        for rng, state in zip(self.vec._rngs, states):
            rng.bit_generator.state = state

    def set_training_box(self, box: tuple[float, float, float] | None) -> None:
        """Curriculum hook: (position m, heading rad, speed m/s) tolerances of a docking box
        that ends episodes as docked in training, or None for the env's own box only. It may
        only be larger than the env's (it adds outcomes, never removes them)."""
        if box is None:
            self._box = None
            return
        pos, head, speed = map(float, box)
        t = self._task
        if not (pos >= t.position_tolerance and head >= t.heading_tolerance and speed >= t.speed_tolerance):
            raise ValueError(f"training box {box} must contain the env's ({t.position_tolerance} m, "
                             f"{t.heading_tolerance:.4f} rad, {t.speed_tolerance} m/s)")
        self._box = (pos, head, speed)

    def set_dwell(self, steps: int, box: tuple[float, float, float]) -> None:
        """Training hook: a vessel docks (+r_docked, episode over) only after ``steps`` consecutive
        control steps inside ``box`` = (position m, heading rad, speed m/s); 0 turns it off.
        Build the env with a task whose own box never docks (``agents.config.training_task``)."""
        steps = int(steps)
        if steps < 0:
            raise ValueError(f"dwell steps must be >= 0, got {steps}")
        pos, head, speed = map(float, box)
        if steps and not (pos > 0 and head > 0 and speed > 0):
            raise ValueError(f"dwell box {box} must be positive in position, heading and speed")
        self._dwell_steps, self._dwell_box = steps, (pos, head, speed)
        self._dwell_count[:] = 0

    def set_max_start_distance(self, metres) -> None:
        """Curriculum hook: later random starts lie at most ``metres`` (one, or one per vessel)
        from the berth."""
        self.vec.set_max_start_distance(metres)

    def set_berth_starts(self, vessels, radius: float, heading_spread: float) -> None:
        """Reverse curriculum (Florensa et al. 2017, "start near the goal"): the ``vessels``
        (bool mask) start at rest within ``radius`` m of the berth point (≥ 4 m, outside the
        3 m docking box), heading within ±``heading_spread`` rad of the berth heading.
        Drawn from each vessel's own start generator (checkpointed), hull ≥ 2 m clear of
        everything (NumPy prefilter; the env then checks with MuJoCo's distance)."""
        mask = np.asarray(vessels, dtype=bool).reshape(-1)
        if mask.shape != (self.num_envs,):
            raise ValueError(f"vessels must be a bool mask of shape ({self.num_envs},), got {mask.shape}")
        if not (np.isfinite(radius) and radius > 4.0) or not (np.isfinite(heading_spread) and heading_spread >= 0):
            raise ValueError(f"need radius > 4 m and heading_spread >= 0 rad, got {radius!r}, {heading_spread!r}")
        self._berth_starts = (mask, float(radius), float(heading_spread))

    def set_replay_starts(self, vessels, capacity: int = 1024, record=None) -> None:
        """Failure replay: the ``vessels`` (bool mask) restart from a start, drawn uniformly
        from their own generator, of one of the last ``capacity`` episodes of the ``record``
        vessels (default: all) that crashed or timed out; the env's sampler until there is one."""
        masks = []
        for name, m in (("vessels", vessels), ("record", np.ones(self.num_envs, bool) if record is None else record)):
            m = np.asarray(m, dtype=bool).reshape(-1)
            if m.shape != (self.num_envs,):
                raise ValueError(f"{name} must be a bool mask of shape ({self.num_envs},), got {m.shape}")
            masks.append(m)
        if int(capacity) < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity!r}")
        (self._replay_mask, self._replay_record), self._replay_capacity = masks, int(capacity)

    def set_slip_starts(self, vessels) -> None:
        """The ``vessels`` (bool mask, or None for none) start in the slips behind the piers
        (:func:`slip_regions`) with the env's start velocities and clearance, drawn from their
        own generators: the starts from which the straight line to the berth runs through a pier."""
        if vessels is None:
            self._slip_mask = None
            return
        mask = np.asarray(vessels, dtype=bool).reshape(-1)
        if mask.shape != (self.num_envs,):
            raise ValueError(f"vessels must be a bool mask of shape ({self.num_envs},), got {mask.shape}")
        # one check per model: a model's vessels share its harbour and berth
        lacking = [k for k in np.unique(self.vec.chunk_of[mask]) if not slip_regions(self.vec.chunks[k].sim.harbour)]
        if lacking:
            vessels = np.flatnonzero(mask & np.isin(self.vec.chunk_of, lacking)).tolist()
            raise ValueError(f"slip starts need a harbour with piers beside the berth; vessels {vessels} have none")
        self._slip_mask = mask

    def _draw_slip_start(self, i: int) -> np.ndarray:
        rng = self.vec._rngs[i]
        harbour = self.vec.vessel_harbour(i)
        cfg = self.vec.vessel_config(i)
        regions = slip_regions(harbour)
        bx, by = harbour.berth.x, harbour.berth.y
        for _ in range(10_000):
            x0, y0, x1, y1 = regions[int(rng.integers(len(regions)))]
            x, y, psi = rng.uniform(x0, x1), rng.uniform(y0, y1), rng.uniform(-np.pi, np.pi)
            if not (cfg.min_start_distance <= np.hypot(x - bx, y - by) <= cfg.max_start_distance):
                continue
            if harbour.footprint_clear(x, y, psi, clearance=cfg.start_clearance):
                return np.array([x, y, psi, rng.uniform(0.0, cfg.max_start_surge),
                                 rng.uniform(-cfg.max_start_sway, cfg.max_start_sway),
                                 rng.uniform(-cfg.max_start_yaw_rate, cfg.max_start_yaw_rate)])
        raise RuntimeError("no slip start with the env's clearance in 10000 draws")

    def replay_state(self) -> np.ndarray:
        return self._replay.copy()

    def set_replay_state(self, starts) -> None:
        self._replay = np.asarray(starts, dtype=np.float64).reshape(-1, 6).copy()

    def _draw_berth_start(self, i: int) -> np.ndarray:
        _, radius, spread = self._berth_starts
        rng = self.vec._rngs[i]
        harbour = self.vec.vessel_harbour(i)
        berth = harbour.berth
        for _ in range(10_000):
            rho = np.sqrt(rng.uniform(4.0**2, radius**2))
            angle = rng.uniform(-np.pi, np.pi)
            x, y = berth.x + rho * np.cos(angle), berth.y + rho * np.sin(angle)
            psi = berth.psi + rng.uniform(-spread, spread)
            if harbour.footprint_clear(x, y, psi, clearance=2.0):
                return np.array([x, y, psi, 0.0, 0.0, 0.0])
        raise RuntimeError(f"no berth start within {radius} m with 2 m clearance in 10000 draws")

    def close(self, *, raise_if_closed: bool = True):
        vec = self.__dict__.get("vec")
        if vec is not None:
            vec.close()
        return super().close(raise_if_closed=raise_if_closed)
