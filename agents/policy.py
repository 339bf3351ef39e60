"""The shipped policy file and ``load_policy``: the deterministic docking policy for everyone else.

A policy file (``torch.save`` of plain tensors, dicts and strings, loadable with
``weights_only=True``) holds the actor MLP's weights, the observation
normaliser's ``loc``/``scale`` and its provenance: env id and version, the
env's resolved ``DockingConfig``, the training config, frames trained, git
revision, latest evaluation.

Format ``dockbench-policy/2`` may also carry a critic V(s): ``critic_state_dict`` (the MLP
9 → H → H → 1 of ``agents.models.make_critic``, reading the same normalised, symlogged
observation as the actor), ``critic_hidden`` and ``critic_info`` (``gamma``; ``reward``: the
reward whose discounted return V estimates, see ``agents.critic.reward_spec``; ``source``:
``"training"`` for the PPO critic, ``"agents.critic"`` for one fitted afterwards, with its
fit's quality). Files of format ``dockbench-policy/1`` load without a critic.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import torch

import envs

from .inference import ExactForward
from .models import ACT_DIM, OBS_DIM, DeterministicPolicy, build_mlp

POLICY_FORMAT = "dockbench-policy/2"
READABLE_FORMATS = ("dockbench-policy/1", POLICY_FORMAT)  # /1: the same file without a critic
NO_CRITIC_FIX = "python -m agents.critic POLICY.pt --out POLICY_WITH_CRITIC.pt"


def save_policy(path: str | Path, mlp: torch.nn.Module, loc: torch.Tensor, scale: torch.Tensor, *,
                env_id: str, env_config: dict, train_config: dict, frames: int, git_revision: str,
                evaluation: dict | None = None, command: str | None = None, symlog: bool = False,
                action_map: str = "env", critic: torch.nn.Module | None = None,
                critic_info: dict | None = None) -> None:
    """Write a policy file atomically (tmp file + rename).

    ``critic``: the value MLP 9 → H → H → 1 (on the same inputs as ``mlp``), with
    ``critic_info`` (``gamma`` and ``reward`` at least, module docstring); None: no critic."""
    payload = {
        "format": POLICY_FORMAT,
        "env_id": env_id,
        "env_version": envs.env_version(env_id),
        "env_config": env_config,
        "config": train_config,
        "frames": int(frames),
        "git_revision": git_revision,
        "evaluation": evaluation or {},
        "command": command or "",
        "hidden": int(mlp[0].out_features),
        "mlp_state_dict": {k: v.detach().clone() for k, v in mlp.state_dict().items()},
        "obs_loc": loc.detach().clone().reshape(OBS_DIM).float(),
        "obs_scale": scale.detach().clone().reshape(OBS_DIM).float(),
        "obs_symlog": bool(symlog),  # symlog of the normalised observation before the MLP
        "action_map": str(action_map),  # fixed map after the tanh (agents.models.map_action)
    }
    if critic is not None:
        payload.update(_critic_fields(critic, critic_info))
    elif critic_info is not None:
        raise ValueError("critic_info is given without a critic")
    _write(path, payload)


def attach_critic(src: str | Path, out: str | Path, critic: torch.nn.Module, critic_info: dict) -> None:
    """Write a copy of the policy file ``src`` with ``critic`` (replacing one it has) to ``out``."""
    load_policy(src)  # validates the source
    payload = torch.load(Path(src), map_location="cpu", weights_only=True)
    payload.update(format=POLICY_FORMAT, **_critic_fields(critic, critic_info))
    _write(out, payload)


def _critic_fields(critic: torch.nn.Module, info: dict | None) -> dict:
    _check_critic_info(info, "critic_info")
    layers = [m for m in critic if hasattr(m, "weight")]
    if len(layers) != 3 or layers[0].in_features != OBS_DIM or layers[-1].out_features != 1:
        raise ValueError(f"critic must be the MLP {OBS_DIM} → H → H → 1 (three Linear layers)")
    return {"critic_state_dict": {k: v.detach().clone().float() for k, v in critic.state_dict().items()},
            "critic_hidden": int(layers[0].out_features), "critic_info": info}


def critic_net(hidden: int) -> torch.nn.Module:
    """The critic's MLP alone, same layout as ``agents.models.make_critic``'s (9 → H → H → 1)."""
    from torch import nn
    from torchrl.modules import MLP

    return MLP(in_features=OBS_DIM, out_features=1, num_cells=[hidden, hidden], activation_class=nn.ReLU)


def _check_critic_info(info, where: str) -> None:
    if not isinstance(info, dict):
        raise ValueError(f"{where} must be a dict with gamma and reward, got {info!r}")
    g = info.get("gamma")
    if not isinstance(g, (int, float)) or isinstance(g, bool) or not 0.0 < g < 1.0:
        raise ValueError(f"{where}: gamma must be a number in (0, 1), got {g!r}")
    if not isinstance(info.get("reward"), dict):
        raise ValueError(f"{where}: reward must be a dict (agents.critic.reward_spec), got {info.get('reward')!r}")


def _write(path: str | Path, payload: dict) -> None:
    from common.io import write_atomic

    buf = io.BytesIO()
    torch.save(payload, buf)
    write_atomic(path, buf.getvalue())


class ValueFunction:
    """The teacher's critic V(s): NumPy (9,) or (B, 9) raw observations → float64 () or (B,).

    ``MLP(symlog((obs - loc) / scale))`` with the actor's normalisation, evaluated in float64
    with NumPy (the network was trained in float32; float64 keeps the advantage
    r + γ V(s') − V(s), a small difference of large values, free of float32 rounding). The
    same batch gives the same values; rows may differ in the last bits between batch sizes
    (BLAS). ``info``: the file's ``critic_info`` (``gamma``, ``reward``, ...).
    """

    def __init__(self, mlp: torch.nn.Module, loc: torch.Tensor, scale: torch.Tensor, symlog: bool, info: dict):
        layers = [m for m in mlp if hasattr(m, "weight")]
        as64 = lambda t: np.array(t.detach().cpu().numpy(), dtype=np.float64, copy=True)
        self.w = tuple(as64(layer.weight.T) for layer in layers)
        self.b = tuple(as64(layer.bias) for layer in layers)
        self.loc, self.scale = as64(loc.reshape(OBS_DIM)), as64(scale.reshape(OBS_DIM))
        self.symlog = bool(symlog)
        self.info = info

    def __call__(self, obs, chunk: int = 65_536) -> np.ndarray:
        x = np.asarray(obs, dtype=np.float64)
        if x.shape[-1:] != (OBS_DIM,) or x.ndim not in (1, 2):
            raise ValueError(f"obs must have shape (9,) or (B, 9), got {x.shape}")
        if not np.all(np.isfinite(x)):
            raise ValueError("obs must be finite")
        one = x.ndim == 1
        x = x.reshape(-1, OBS_DIM)
        out = np.empty(len(x), dtype=np.float64)
        for lo in range(0, len(x), chunk):
            h = (x[lo:lo + chunk] - self.loc) / self.scale
            if self.symlog:
                h = np.sign(h) * np.log1p(np.abs(h))
            for i, (w, b) in enumerate(zip(self.w, self.b)):
                h = h @ w + b
                if i < len(self.w) - 1:
                    np.maximum(h, 0.0, out=h)
            out[lo:lo + chunk] = h[:, 0]
        return out[0] if one else out


class Policy:
    """The deterministic policy ``tanh(μ)`` with normalisation baked in.

    ``policy(obs)``: NumPy (9,) or (B, 9) raw observations → float32 (5,) or (B, 5)
    actions in [-1, 1], computed by ``agents.inference.ExactForward``: each row's bits
    depend only on the row, never on the batch it came in, the worker count or the
    x86-64 CPU, so evaluations, distillation labels and the monitor are reproducible
    episode for episode. ``policy.module``: the same function as a torch ``nn.Module``
    (torch (…, 9) → (…, 5), differentiable, for gradient explainers; equal to ``policy``
    to float32 rounding, not bit for bit). ``policy.info``: provenance (env id/version,
    config, frames, git revision). ``policy.critic``: the file's ``ValueFunction``, or None
    for a file without one; ``policy.value(obs)`` evaluates it.
    """

    def __init__(self, module: DeterministicPolicy, info: dict, critic: ValueFunction | None = None):
        self.module = module.eval()
        self.info = info
        self.exact = ExactForward(self.module)
        self.critic = critic

    def __call__(self, obs) -> np.ndarray:
        x = np.asarray(obs, dtype=np.float32)
        if x.shape[-1:] != (OBS_DIM,) or x.ndim not in (1, 2):
            raise ValueError(f"obs must have shape (9,) or (B, 9), got {x.shape}")
        if not np.all(np.isfinite(x)):
            raise ValueError("obs must be finite")
        return self.exact(x[None])[0] if x.ndim == 1 else self.exact(x)

    def value(self, obs_raw: np.ndarray) -> np.ndarray:
        """V(s) of raw observations (9,) or (B, 9) → float64 () or (B,) (``ValueFunction``)."""
        if self.critic is None:
            raise ValueError(f"the policy file {self.info.get('path')} carries no critic; fit one with "
                             f"`{NO_CRITIC_FIX}`")
        return self.critic(obs_raw)

    def __repr__(self) -> str:
        return (f"Policy(env_id={self.info.get('env_id')!r}, frames={self.info.get('frames')}, "
                f"git_revision={self.info.get('git_revision')!r})")


def load_policy(path: str | Path) -> Policy:
    """Load a policy file written by ``save_policy`` (training writes ``policy.pt`` in the run dir)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no policy file at {path}")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # truncated zip, pickle garbage, ...
        raise ValueError(f"{path} is not a readable policy file ({type(exc).__name__}: {exc})") from None
    if not isinstance(payload, dict) or payload.get("format") not in READABLE_FORMATS:
        raise ValueError(f"{path} is not a dockbench policy file (format one of {list(READABLE_FORMATS)} expected)")
    mlp = build_mlp(int(payload["hidden"]))
    mlp.load_state_dict(payload["mlp_state_dict"])
    # A file without these fields holds a policy of raw normalised inputs and the env's action map.
    symlog = payload.get("obs_symlog", False)
    if not isinstance(symlog, bool):
        raise ValueError(f"{path}: obs_symlog must be true or false, got {symlog!r}")
    action_map = payload.get("action_map", "env")
    try:
        module = DeterministicPolicy(mlp, payload["obs_loc"], payload["obs_scale"], symlog=symlog,
                                     action_map=action_map)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None
    critic = None
    if "critic_state_dict" in payload:
        try:
            _check_critic_info(payload.get("critic_info"), "critic_info")
            net = critic_net(int(payload["critic_hidden"]))
            net.load_state_dict(payload["critic_state_dict"])
        except (KeyError, RuntimeError, ValueError) as exc:
            raise ValueError(f"{path}: its critic does not load ({type(exc).__name__}: {exc})") from None
        critic = ValueFunction(net, payload["obs_loc"], payload["obs_scale"], symlog, payload["critic_info"])
    info = {k: v for k, v in payload.items() if k not in ("mlp_state_dict", "obs_loc", "obs_scale",
                                                          "critic_state_dict")}
    info["path"] = str(path)
    info["action_dim"], info["obs_dim"] = ACT_DIM, OBS_DIM
    return Policy(module, info, critic)
