"""The clipped PPO objective over plain tensors: what ``torchrl.objectives.ClipPPOLoss``
computes for ``make_actor``'s TanhNormal policy and ``make_critic``'s value network, with
the per-batch constants taken out of the minibatch loop.

``FlatBatch.from_batch`` takes a collected batch after GAE (a TensorDict) once and keeps five
flat tensors; ``ClipPPOObjective(mb)`` gives the loss terms of a minibatch of it. Why not
ClipPPOLoss itself: on each of a batch's 40 minibatches it clones and gathers TensorDicts,
builds distribution objects and computes diagnostics (ESS, ratio statistics) that no term
needs; here a minibatch is five index gathers and the terms' own arithmetic
(``results/ppo/README.md``, Speed, has the measured difference).

What is the same, term for term (``tests/agents/test_clip_ppo.py`` checks the values and
the gradients against ClipPPOLoss to float32 round-off):

* the stored action's log-probability under the current (μ, σ): TanhNormal's
  ``log_prob``, the Normal log-density of ``x = atanh(clamp(a, ±(1 − 1e-6)))`` minus
  tanh's log-Jacobian at ``x``. ``x`` and the Jacobian term do not depend on the weights,
  so they are computed once per batch (``pre``; the Jacobian folded into ``log_prob_ref``);
* advantages standardised per minibatch (mean, unbiased std floored at float32's
  resolution) when ``normalize_advantage``;
* ``loss_objective = −mean(min(r·A, clip(r, 1 − ε, 1 + ε)·A))`` with the clip applied to
  log r at log(1 ∓ ε), as TorchRL does;
* ``loss_critic = critic_coeff · mean(distance(V, target))``, distance l2 / l1 / smooth_l1;
* with ``entropy_coeff > 0``: ``loss_entropy = −entropy_coeff · mean(H)``, H TorchRL's
  one-sample Monte-Carlo entropy of the TanhNormal (it has no closed form), drawn with
  ``torch.randn`` (the same distribution, not the same random numbers as TorchRL);
* ``clip_fraction`` and ``kl_approx = mean(log π_old − log π)``, detached, for the log.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import nn
from torch.nn import functional as F

from .models import normal_log_prob, sampling_head, tanh_log_det

_DISTANCES = {"l2": F.mse_loss, "l1": F.l1_loss, "smooth_l1": F.smooth_l1_loss}


class FlatBatch(NamedTuple):
    """One batch's PPO inputs as flat (n, ·) tensors; ``batch[idx]`` gives a minibatch."""

    observation: torch.Tensor  # (n, 9), normalised
    pre: torch.Tensor  # (n, 5): atanh of the stored action, clamped as TanhNormal clamps it
    log_prob_ref: torch.Tensor  # (n,): the behaviour log-prob plus tanh's log-Jacobian at pre
    advantage: torch.Tensor  # (n,)
    value_target: torch.Tensor  # (n,)

    @classmethod
    def from_batch(cls, batch, action_key="action", log_prob_key="action_log_prob",
                   advantage_key="advantage", value_target_key="value_target") -> "FlatBatch":
        """From a collected TensorDict after GAE (any batch shape; flattened)."""
        obs = batch.get("observation").reshape(-1, batch.get("observation").shape[-1])
        action = batch.get(action_key).reshape(obs.shape[0], -1)
        lim = 1.0 - torch.finfo(action.dtype).resolution
        pre = action.clamp(-lim, lim).atanh()
        old = batch.get(log_prob_key).reshape(-1)
        if old.requires_grad:
            raise ValueError(f"{log_prob_key} of the batch requires grad: it must be the collected behaviour log-prob")
        return cls(obs, pre, old + tanh_log_det(pre).sum(-1), batch.get(advantage_key).reshape(-1),
                   batch.get(value_target_key).reshape(-1))

    def __len__(self) -> int:
        return self.observation.shape[0]

    def __getitem__(self, idx) -> "FlatBatch":
        if isinstance(idx, int):
            raise TypeError("index a FlatBatch with a slice or an index tensor, not an int")
        return FlatBatch(*(t[idx] for t in self))


class ClipPPOObjective(nn.Module):
    """The loss terms of a ``FlatBatch`` minibatch for ``make_actor``'s actor (any head: the
    MLP or a tree's, ``agents.models.sampling_head``) and ``make_critic``'s critic.

    Its ``state_dict`` has ClipPPOLoss's parameter names (``actor_network.…``,
    ``critic_network.…``) and ``parameters()`` their order, so Adam's state lines up
    with a ClipPPOLoss run's."""

    def __init__(self, actor_network, critic_network, clip_epsilon: float = 0.2, critic_coeff: float = 0.5,
                 loss_critic_type: str = "l2", normalize_advantage: bool = True, entropy_coeff: float = 0.0):
        super().__init__()
        if not 0 < clip_epsilon < 1:
            raise ValueError(f"clip_epsilon = {clip_epsilon!r}; allowed: (0, 1)")
        if loss_critic_type not in _DISTANCES:
            raise ValueError(f"loss_critic_type = {loss_critic_type!r}; allowed: {sorted(_DISTANCES)}")
        if not entropy_coeff >= 0:
            raise ValueError(f"entropy_coeff = {entropy_coeff!r}; allowed: >= 0")
        head = sampling_head(actor_network)
        if head is None:
            raise TypeError("actor_network must be built as agents.models.make_actor builds it "
                            "(a TanhNormal ProbabilisticActor over an observation -> (loc, scale) head)")
        self.actor_network, self.critic_network = actor_network, critic_network
        self._nets = (head, critic_network.module)  # a tuple: not registered twice
        self.clip_bounds = (math.log1p(-clip_epsilon), math.log1p(clip_epsilon))
        self.critic_coeff, self.entropy_coeff = float(critic_coeff), float(entropy_coeff)
        self.distance = _DISTANCES[loss_critic_type]
        self.normalize_advantage = bool(normalize_advantage)

    def forward(self, mb: FlatBatch) -> dict[str, torch.Tensor]:
        head, critic = self._nets
        adv = mb.advantage
        if self.normalize_advantage and adv.numel() > 1:
            adv = (adv - adv.mean()) / adv.std().clamp_min(torch.finfo(torch.float).resolution)
        loc, scale = head(mb.observation)
        # log π(a) − log π_old(a): tanh's Jacobian at pre is in both, so it is folded into log_prob_ref.
        log_weight = normal_log_prob(mb.pre, loc, scale) - mb.log_prob_ref
        clipped = log_weight.clamp(*self.clip_bounds)
        gain = torch.minimum(log_weight.exp() * adv, clipped.exp() * adv)
        value = critic(mb.observation).reshape(-1)
        out = {"loss_objective": -gain.mean(),
               "loss_critic": self.critic_coeff * self.distance(value, mb.value_target, reduction="mean"),
               "clip_fraction": (clipped != log_weight).float().mean().detach(),
               "kl_approx": (-log_weight).mean().detach()}
        if self.entropy_coeff > 0:
            x = loc + scale * torch.randn_like(loc)  # one reparameterised draw, as TorchRL's estimate
            entropy = -(normal_log_prob(x, loc, scale) - tanh_log_det(x).sum(-1))
            out["entropy"] = entropy.mean().detach()
            out["loss_entropy"] = -self.entropy_coeff * entropy.mean()
        return out
