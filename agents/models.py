"""Actor and critic of the paper's size (§II-B: two hidden layers of 400, ReLU, tanh output).

Actor: ``MLP 9 → 400 → 400 → 5`` gives the mean μ of a Gaussian before the tanh
(``TanhNormal``, a state-independent log std σ); actions ``tanh(μ + σ ε)`` lie in
[-1, 1]. The deterministic policy that everyone explains is ``tanh(μ)``
(``TanhNormal.deterministic_sample``). Critic: ``MLP 9 → 400 → 400 → 1``.
Both read the observation after ``ObservationNorm`` (``z = (obs - loc) / scale``), and
with ``symlog`` on, ``symlog(z) = sign(z) · log(1 + |z|)`` of it: the normalised inputs
span ~0.03-60 (x̃ at 1 m vs 400 m, d_o up to the 1000 m sensor range), and symlog keeps
the resolution near the berth while squashing the far range to ~4.
"""

from __future__ import annotations

import math

import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator

OBS_DIM, ACT_DIM = 9, 5


def symlog(x: torch.Tensor) -> torch.Tensor:
    return torch.sign(x) * torch.log1p(torch.abs(x))


ACTION_MAPS = ("env", "thrust_linear")


def thrust_linear(z: torch.Tensor) -> torch.Tensor:
    """The agent's output z ∈ [-1, 1]^5 → the env's action, linear in *thrust* for f1, f2.

    The env maps f1, f2 ∈ [-1, 0, 1] piecewise to [-70, 0, 100] kN (paper eq. 1), so
    zero-mean noise on the env action is a mean forward push; here z spans the thrust range
    linearly (T = 15 + 85 z kN) and is converted to the env's action (T / 100 or T / 70).
    f3, α1, α2 are symmetric and pass through. Output stays in [-1, 1]."""
    f = z[..., :2]
    thrust = 15.0 + 85.0 * f  # kN, [-70, 100]
    env = torch.where(thrust >= 0, thrust / 100.0, thrust / 70.0)
    return torch.cat([env, z[..., 2:]], dim=-1)


def map_action(z: torch.Tensor, action_map: str) -> torch.Tensor:
    if action_map == "env":
        return z
    if action_map == "thrust_linear":
        return thrust_linear(z)
    raise ValueError(f"action_map must be one of {ACTION_MAPS}, got {action_map!r}")


class Symlog(nn.Module):
    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return symlog(x)


class GaussianHead(nn.Module):
    """μ = MLP(obs); σ = exp(log_std), a learned vector (state independent) or, with
    ``state_std``, a linear layer on the MLP's last hidden layer (400 → 5).

    Why a state-dependent σ: the berth point lies 12 m off the quay face (about 7 m of hull
    clearance), and one σ for the whole harbour is either enough noise to explore 400 m of water or little enough not
    to bump the quay at the berth. A crash costs -50, so with one σ the stochastic policy
    learns to keep off the quay and the deterministic one rests 3-16 m out.
    With ``state_std`` the policy can be quiet beside the quay and noisy in open water. The
    layer starts at zero weights and bias ``init_log_std``: the initial policy is the same.
    The mean μ is the same 9 → 400 → 400 → 5 MLP either way (the policy file holds only it).
    """

    def __init__(self, hidden: int = 400, init_log_std: float = -0.5, symlog: bool = False,
                 state_std: bool = False):
        super().__init__()
        self.symlog = bool(symlog)
        self.state_std = bool(state_std)
        self.mlp = MLP(in_features=OBS_DIM, out_features=ACT_DIM, num_cells=[hidden, hidden],
                       activation_class=nn.ReLU)
        if self.state_std:
            self.log_std_layer = nn.Linear(hidden, ACT_DIM)
            nn.init.zeros_(self.log_std_layer.weight)
            nn.init.constant_(self.log_std_layer.bias, float(init_log_std))
        else:
            self.log_std = nn.Parameter(torch.full((ACT_DIM,), float(init_log_std)))
        self.max_log_std = 2.0  # an annealed cap may lower it (agents.curriculum.log_std_cap)
        # Small last layer: the initial policy starts near tanh(0) = 0 with little bias.
        last = self.mlp[-1]
        nn.init.orthogonal_(last.weight, gain=0.01)
        nn.init.zeros_(last.bias)

    def log_scale(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(μ, log σ) for a batch of normalised observations, both fp32 (the log-probs
        need it, even under bf16 autocast)."""
        x = symlog(obs) if self.symlog else obs
        if not self.state_std:
            loc = self.mlp(x).float()
            return loc, self.log_std.float().expand_as(loc)
        h = x
        for layer in list(self.mlp)[:-1]:  # the hidden layers; the last Linear gives μ
            h = layer(h)
        return self.mlp[-1](h).float(), self.log_std_layer(h).float()

    def forward(self, obs: torch.Tensor):
        loc, log_std = self.log_scale(obs)
        return loc, log_std.clamp(-5.0, self.max_log_std).exp()


# What make_actor's sampling module is: the draws that tanh_normal_sample reproduces.
_TANH_NORMAL_KWARGS = {"low": -1.0, "high": 1.0, "tanh_loc": False}
_LOG_SQRT_2PI = math.log(math.sqrt(2 * math.pi))


def normal_log_prob(x: torch.Tensor, loc: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    """Σ over the last axis of the Normal(loc, scale) log-density at x (torch's formula)."""
    return (-((x - loc) ** 2) / (2 * scale**2) - scale.log() - _LOG_SQRT_2PI).sum(-1)


def tanh_log_det(pre: torch.Tensor) -> torch.Tensor:
    """log |d tanh(x) / dx| per element, in the stable form of TorchRL's TanhTransform."""
    return 2.0 * (math.log(2.0) - pre - torch.nn.functional.softplus(-2.0 * pre))


def tanh_normal_sample(loc: torch.Tensor, scale: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(action, log-prob) of one draw of ``TanhNormal(loc, scale, low=-1, high=1, tanh_loc=False)``:
    its ``rsample_and_log_prob``, op for op, so the same bits from the same random state
    (tested against the ProbabilisticActor). A Normal draw through tanh, clamped 1e-6 inside
    ±1 (TorchRL's safe tanh), scored with the Normal's log-density minus tanh's log-Jacobian
    in the stable form 2·(log 2 − x − softplus(−2x)).

    Why not the actor module: at 128 vessels its TensorDict and distribution objects cost as
    much as the MLP itself, on every control step of the collector."""
    eps = torch.empty(loc.shape, dtype=loc.dtype, device=loc.device).normal_()
    pre = loc + eps * scale
    lim = 1.0 - torch.finfo(loc.dtype).resolution
    action = pre.tanh().clamp(-lim, lim)
    return action, normal_log_prob(pre, loc, scale) - tanh_log_det(pre).sum(-1)


def sampling_head(actor) -> nn.Module | None:
    """The (loc, scale) network of an actor built as ``make_actor`` builds it (any head: the
    MLP, a tree), whose random outputs ``tanh_normal_sample`` reproduces; None for any other."""
    mods = getattr(actor, "module", None)
    if not isinstance(actor, ProbabilisticActor) or not isinstance(mods, nn.ModuleList) or len(mods) != 2:
        return None
    head, draw = mods
    same = (isinstance(head, TensorDictModule) and list(head.in_keys) == ["observation"]
            and list(head.out_keys) == ["loc", "scale"] and getattr(draw, "distribution_class", None) is TanhNormal
            and draw.distribution_kwargs == _TANH_NORMAL_KWARGS and draw.return_log_prob
            and list(draw.in_keys) == ["loc", "scale"] and list(draw.out_keys) == ["action", "action_log_prob"]
            and draw.num_samples is None)
    return head.module if same else None


def make_actor(hidden: int = 400, init_log_std: float = -0.5, symlog: bool = False,
               state_std: bool = False) -> ProbabilisticActor:
    module = TensorDictModule(GaussianHead(hidden, init_log_std, symlog, state_std), in_keys=["observation"], out_keys=["loc", "scale"])
    return ProbabilisticActor(
        module, in_keys=["loc", "scale"], out_keys=["action"], distribution_class=TanhNormal,
        distribution_kwargs=dict(_TANH_NORMAL_KWARGS), return_log_prob=True)


class FloatOut(nn.Module):
    """Run ``net`` and return fp32 (matters only under bf16 autocast in the learner)."""

    def __init__(self, net: nn.Module):
        super().__init__()
        self.net = net

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x).float()


def make_critic(hidden: int = 400, symlog: bool = False) -> ValueOperator:
    mlp = MLP(in_features=OBS_DIM, out_features=1, num_cells=[hidden, hidden], activation_class=nn.ReLU)
    net = nn.Sequential(Symlog(), mlp) if symlog else mlp
    return ValueOperator(FloatOut(net), in_keys=["observation"])


class DeterministicPolicy(nn.Module):
    """tanh(MLP((obs - loc) / scale)) (symlog of the normalised obs first, if ``symlog``):
    raw observations (…, 9) → actions (…, 5) in [-1, 1].

    The clamp to ±(1 - resolution) is TorchRL's ``SafeTanhTransform`` so that this
    module and ``TanhNormal.deterministic_sample`` agree to the last bit.
    """

    def __init__(self, mlp: nn.Module, loc: torch.Tensor, scale: torch.Tensor, symlog: bool = False,
                 action_map: str = "env"):
        super().__init__()
        self.mlp = mlp
        self.symlog = bool(symlog)
        map_action(torch.zeros(5), action_map)  # validates
        self.action_map = action_map
        self.register_buffer("loc", loc.detach().clone().reshape(OBS_DIM))
        self.register_buffer("scale", scale.detach().clone().reshape(OBS_DIM))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        x = (obs * 1.0 - self.loc) / self.scale
        if self.symlog:
            x = symlog(x)
        lim = 1.0 - torch.finfo(x.dtype).resolution
        z = self.mlp(x).tanh().clamp(-lim, lim)
        return z if self.action_map == "env" else map_action(z, self.action_map)


def build_mlp(hidden: int = 400) -> MLP:
    """The actor's MLP alone, same layout as ``GaussianHead.mlp`` (for loading policy files)."""
    return MLP(in_features=OBS_DIM, out_features=ACT_DIM, num_cells=[hidden, hidden], activation_class=nn.ReLU)
