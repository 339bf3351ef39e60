"""Rollout batches for PPO with one TensorDict per batch: the trainer's collector.

``LeanCollector`` steps the trainer's ``TransformedEnv`` stack [RewardSum, (DockingShaping),
ObservationNorm, StepCounter, (ActionMap)] on plain tensors and builds a single
``[num_envs, T]`` TensorDict at the end of each batch. Its batches hold exactly the keys
that GAE, the PPO objective and the training log read, with the same bits that TorchRL's
``Collector`` gives over the same env and actor (tested).

Why not ``torchrl.collectors.Collector``: it builds and copies TensorDicts on every control
step (env step wrapper, each transform, ``step_mdp``, the partial reset's masked update),
about 3-4 ms a step at 128 vessels against ~2 ms for the physics, the policy and the shaping
together. The arithmetic here is each transform's own, in its order, on the same tensors.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict
from tensordict.nn import set_interaction_type
from torchrl.envs import ObservationNorm, RewardSum, StepCounter, TransformedEnv
from torchrl.envs.utils import ExplorationType

from .models import map_action, sampling_head, tanh_normal_sample
from .shaping import DockingShaping, closing_cost, linger_cost
from .torchrl_env import ActionMap, AsvDockingTorchEnv

# What a batch carries: the actor's outputs at the root, the env's step results under "next".
ROOT_KEYS = ("observation", "action", "action_log_prob", "loc", "scale")
NEXT_KEYS = ("observation", "reward", "done", "terminated", "truncated", "outcome", "episode_reward",
             "step_count")


class LeanCollector:
    """Endless batches of ``frames_per_batch`` frames from ``env`` driven by ``actor``.

    ``env`` must be the trainer's stack over an ``AsvDockingTorchEnv``; anything else is
    refused, since each transform's arithmetic is reproduced here. Like ``Collector``, it
    resets every vessel when it is built and on ``reset()``, and otherwise carries episodes
    over from one batch to the next."""

    def __init__(self, env: TransformedEnv, actor, frames_per_batch: int):
        self.base = self._check_stack(env)
        n = self.base.num_envs
        if frames_per_batch < n or frames_per_batch % n:
            raise ValueError(f"frames_per_batch must be a positive multiple of the {n} vessels, got {frames_per_batch}")
        self.num_envs, self.steps = n, frames_per_batch // n
        self.actor = actor
        # make_actor's actor: its network, then tanh_normal_sample (the same bits as the
        # module's TensorDict path, which stays for any other actor)
        self._head = sampling_head(actor)
        self._root: dict[str, torch.Tensor] | None = None
        self.reset()

    def _check_stack(self, env: TransformedEnv):
        if not isinstance(env, TransformedEnv) or not isinstance(env.base_env, AsvDockingTorchEnv):
            raise ValueError("LeanCollector needs a TransformedEnv over an AsvDockingTorchEnv")
        ts = list(env.transform)
        kinds = [type(t) for t in ts]
        shaping = ts.pop(1) if len(kinds) > 1 and kinds[1] is DockingShaping else None
        action_map = ts.pop() if ts and isinstance(ts[-1], ActionMap) else None
        if [type(t) for t in ts] != [RewardSum, ObservationNorm, StepCounter]:
            raise ValueError(f"LeanCollector reproduces [RewardSum, (DockingShaping), ObservationNorm, "
                             f"StepCounter, (ActionMap)], got {[k.__name__ for k in kinds]}")
        norm, counter = ts[1], ts[2]
        if not norm.standard_normal or counter.max_steps is not None:
            raise ValueError("LeanCollector needs ObservationNorm(standard_normal=True) and StepCounter without max_steps")
        self.shaping, self.norm = shaping, norm
        self.action_map = None if action_map is None else action_map.action_map
        return env.base_env

    # ------------------------------------------------------------------ transforms
    def _normalise(self, obs: torch.Tensor) -> torch.Tensor:
        # ObservationNorm's own form, (x·1 − loc)/scale + 0, so that the zeros' signs match too.
        loc, scale = self.norm.loc, self.norm.scale
        return (obs * torch.ones_like(scale) - loc) / scale + torch.zeros_like(loc)

    def _start(self, raw: torch.Tensor, mask: torch.Tensor | None = None) -> None:
        """Root state after a (partial) reset: the reset vessels' rows from ``raw``. The
        transforms' reset values are computed on the whole batch and then masked, as TorchRL
        does (a row's arithmetic must not depend on which rows are reset)."""
        n = self.num_envs
        new = {"observation": self._normalise(raw),
               "episode_reward": torch.zeros(n, 1), "step_count": torch.zeros(n, 1, dtype=torch.int64)}
        if self.shaping is not None:
            new["phi"] = self.shaping.potential(raw)
        if mask is None or self._root is None:
            self._root = new
            return
        m = mask.view(-1, 1)
        self._root = {k: torch.where(m, v, self._root[k]) for k, v in new.items()}

    def reset(self) -> None:
        """Every vessel starts a new episode (the env's seeded start generators draw them)."""
        td = self.base._reset(None)
        self._start(td.get("observation"))

    # ------------------------------------------------------------------------ steps
    def _step(self, out: dict[str, torch.Tensor], t: int) -> None:
        root = self._root
        if self._head is not None:
            loc, scale = self._head(root["observation"])
            action, log_prob = tanh_normal_sample(loc, scale)
            drawn = {"observation": root["observation"], "action": action, "action_log_prob": log_prob,
                     "loc": loc, "scale": scale}
        else:
            td = TensorDict({"observation": root["observation"]}, batch_size=[self.num_envs])
            self.actor(td)
            drawn = {k: td.get(k) for k in ROOT_KEYS}
        action = drawn["action"]
        for k in ROOT_KEYS:
            out[k][:, t] = drawn[k]
        env_action = action if self.action_map is None else map_action(action, self.action_map)
        nxt = self.base._step(TensorDict({"action": env_action}, batch_size=[self.num_envs]))
        raw, reward = nxt.get("observation"), nxt.get("reward")
        episode_reward = root["episode_reward"] + reward  # RewardSum: before shaping
        if self.shaping is not None:
            p = self.shaping.params
            phi_next = self.shaping.potential(raw)
            extra = phi_next - root["phi"]
            if p.k_linger:
                extra = extra - linger_cost(raw, p)
            if p.k_closing:
                extra = extra - closing_cost(raw, p)
            reward = reward + p.scale * extra.to(reward.dtype)
        obs = self._normalise(raw)
        step_count = root["step_count"] + 1
        done = nxt.get("done")
        step = {"observation": obs, "reward": reward, "done": done, "terminated": nxt.get("terminated"),
                "truncated": nxt.get("truncated"), "outcome": nxt.get("outcome"), "episode_reward": episode_reward,
                "step_count": step_count}
        for k in NEXT_KEYS:
            out["next", k][:, t] = step[k]
        self._root = {"observation": obs, "episode_reward": episode_reward, "step_count": step_count}
        if self.shaping is not None:
            self._root["phi"] = phi_next
        if done.any():
            mask = done.view(-1)
            reset = self.base._reset(TensorDict({"_reset": done}, batch_size=[self.num_envs]))
            self._start(reset.get("observation"), mask)

    def _buffers(self) -> dict:
        n, t = self.num_envs, self.steps
        f32 = lambda *s: torch.empty(n, t, *s)
        boolean = lambda: torch.empty(n, t, 1, dtype=torch.bool)
        return {"observation": f32(9), "action": f32(5), "action_log_prob": f32(), "loc": f32(5), "scale": f32(5),
                ("next", "observation"): f32(9), ("next", "reward"): f32(1), ("next", "done"): boolean(),
                ("next", "terminated"): boolean(), ("next", "truncated"): boolean(),
                ("next", "outcome"): torch.empty(n, t, 1, dtype=torch.int64), ("next", "episode_reward"): f32(1),
                ("next", "step_count"): torch.empty(n, t, 1, dtype=torch.int64)}

    def rollout(self) -> TensorDict:
        """One batch: ``[num_envs, frames_per_batch // num_envs]``."""
        out = self._buffers()
        with torch.no_grad(), set_interaction_type(ExplorationType.RANDOM):
            for t in range(self.steps):
                self._step(out, t)
        nested = {"next": {k[1]: v for k, v in out.items() if isinstance(k, tuple)}}
        return TensorDict({**{k: v for k, v in out.items() if not isinstance(k, tuple)}, **nested},
                          batch_size=[self.num_envs, self.steps])

    def __iter__(self):
        while True:
            yield self.rollout()

    # ---------------------------------------------------- the Collector's other calls
    def state_dict(self) -> dict:
        return {}  # nothing beyond the env's generators, which the checkpoint keeps itself

    def shutdown(self) -> None:
        pass
