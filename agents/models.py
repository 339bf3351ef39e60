"""Actor and critic of the paper's size (§II-B: two hidden layers of 400, ReLU, tanh output).

Actor: ``MLP 9 → 400 → 400 → 5`` gives the mean μ of a Gaussian before the tanh
(``TanhNormal``, a state-independent log std σ); actions ``tanh(μ + σ ε)`` lie in
[-1, 1]. The deterministic policy that everyone explains is ``tanh(μ)``
(``TanhNormal.deterministic_sample``). Critic: ``MLP 9 → 400 → 400 → 1``.
Both read the observation after ``ObservationNorm`` (``(obs - loc) / scale``).
"""

from __future__ import annotations

import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator

OBS_DIM, ACT_DIM = 9, 5


class GaussianHead(nn.Module):
    """μ = MLP(obs); σ = exp(log_std) (a learned vector, state independent)."""

    def __init__(self, hidden: int = 400, init_log_std: float = -0.5):
        super().__init__()
        self.mlp = MLP(in_features=OBS_DIM, out_features=ACT_DIM, num_cells=[hidden, hidden],
                       activation_class=nn.ReLU)
        self.log_std = nn.Parameter(torch.full((ACT_DIM,), float(init_log_std)))
        # Small last layer: the initial policy starts near tanh(0) = 0 with little bias.
        last = self.mlp[-1]
        nn.init.orthogonal_(last.weight, gain=0.01)
        nn.init.zeros_(last.bias)

    def forward(self, obs: torch.Tensor):
        loc = self.mlp(obs).float()  # fp32 even under bf16 autocast (the log-probs need it)
        scale = self.log_std.clamp(-5.0, 2.0).exp().expand_as(loc)
        return loc, scale


def make_actor(hidden: int = 400, init_log_std: float = -0.5) -> ProbabilisticActor:
    module = TensorDictModule(GaussianHead(hidden, init_log_std), in_keys=["observation"], out_keys=["loc", "scale"])
    return ProbabilisticActor(
        module, in_keys=["loc", "scale"], out_keys=["action"], distribution_class=TanhNormal,
        distribution_kwargs={"low": -1.0, "high": 1.0, "tanh_loc": False},
        return_log_prob=True)


class FloatOut(nn.Module):
    """Run ``net`` and return fp32 (matters only under bf16 autocast in the learner)."""

    def __init__(self, net: nn.Module):
        super().__init__()
        self.net = net

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x).float()


def make_critic(hidden: int = 400) -> ValueOperator:
    mlp = MLP(in_features=OBS_DIM, out_features=1, num_cells=[hidden, hidden], activation_class=nn.ReLU)
    return ValueOperator(FloatOut(mlp), in_keys=["observation"])


class DeterministicPolicy(nn.Module):
    """tanh(MLP((obs - loc) / scale)): raw observations (…, 9) → actions (…, 5) in [-1, 1].

    The clamp to ±(1 - resolution) is TorchRL's ``SafeTanhTransform`` so that this
    module and ``TanhNormal.deterministic_sample`` agree to the last bit.
    """

    def __init__(self, mlp: nn.Module, loc: torch.Tensor, scale: torch.Tensor):
        super().__init__()
        self.mlp = mlp
        self.register_buffer("loc", loc.detach().clone().reshape(OBS_DIM))
        self.register_buffer("scale", scale.detach().clone().reshape(OBS_DIM))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        x = (obs * 1.0 - self.loc) / self.scale
        lim = 1.0 - torch.finfo(x.dtype).resolution
        return self.mlp(x).tanh().clamp(-lim, lim)


def build_mlp(hidden: int = 400) -> MLP:
    """The actor's MLP alone, same layout as ``GaussianHead.mlp`` (for loading policy files)."""
    return MLP(in_features=OBS_DIM, out_features=ACT_DIM, num_cells=[hidden, hidden], activation_class=nn.ReLU)
