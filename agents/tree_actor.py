"""Leaf fine-tuning: a fitted linear model tree as the PPO actor, its splits fixed, its leaf
models trained on the task's return.

A tree of normalised actions (``lmt.LinearModelTree``, outputs f1 f2 f3 α1 α2) is the
piecewise-linear controller ``a = clip(W[leaf(x)] x + b[leaf(x)], -1, 1)`` on the 9 raw
observations. ``TreeGaussianHead`` makes it the mean of the trainer's ``TanhNormal``
policy (``agents.models.make_actor``'s distribution) so that the actor's deterministic
action, ``map_action(tanh(loc))`` (TorchRL's ``TanhNormal.deterministic_sample`` through
``env.action_map``), is the tree's action:

* raw observations: the trainer feeds ``ObservationNorm``'s ``z = (x - loc) / scale``
  (symlog, when on, is applied inside a head, so it is never in the input); the head undoes
  it with the frozen loc and scale, in float64. The actor sees only the normalised key (the
  collector and the loss pass nothing else), and ``z`` keeps ``x`` to about two float32
  ULPs of ``|x - loc|``: a state within that distance of a threshold may take the
  neighbouring leaf, nothing else differs from ``tree.predict``.
* routing: each row's leaf from torch comparisons ``x[feature] <= threshold`` on the
  tree's node arrays, as ``lmt`` routes; not differentiable and not trained.
* loc: ``atanh(clamp(unmap(clip(W x + b)), ±(1 - SATURATION_MARGIN)))``, where ``unmap``
  inverts ``env.action_map`` (the identity for "env"; for "thrust_linear" z = (T - 15) / 85
  with T the thrust of f1, f2). So ``map_action(tanh(loc))`` is the tree's action to float32
  round-off wherever |z| <= 1 - 1e-4, and within 1e-4 of it where the tree saturates
  (1.2e-4 for full reverse thrust under "thrust_linear": 85/70 env units per unit of z).
  Why the margin: the PPO objective scores the stored action, inverting its tanh, and float32 tanh
  cannot be inverted beyond ~7.25 (TorchRL clamps at 1 - 1e-6 there). A clipped output at
  the exact limit, loc = atanh(1 - 1e-6) = 7.25, puts half the samples beyond it, and
  their recomputed log-probs differ from the collected ones: at unchanged weights 77 % of the
  samples fell outside PPO's clip range (σ 0.37). With loc <= atanh(1 - 1e-4) = 4.95 that
  takes a 6σ sample, and the ratio of unchanged weights is 1 (``tests/agents/test_tree_actor.py``).
* parameters: ``weight`` (L, 5, 9) and ``bias`` (L, 5), each leaf's model on the features
  standardised by the tree's ``x_mean_`` / ``x_scale_`` (``y = weight · (x - μ) / σ + bias``),
  initialised from ``coef_`` / ``intercept_``. Why standardised: Adam moves every parameter
  by about lr a step, and in original units that moves the output hundreds of times more
  through the coefficient of d_o (σ ~70 m) than through that of r (σ ~0.1 rad/s). float64,
  out of bf16 autocast's reach. A row's gradient reaches only its own leaf; where a leaf's output
  is clipped the gradient through it is zero, as the clipped controller's is.
* ``log_std``: one state-independent vector, as ``GaussianHead``'s.

``TreeGaussianHead.to_tree()`` gives a new tree with the same nodes and the trained leaf
models (``to_dict`` / ``from_dict``, which check the result). ``TreeTrainer`` is
``agents.trainer.Trainer`` with this actor (``checkpoint.init_tree``); ``agents.train``
picks it for such a config, new or resumed.
"""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import torch
from torch import nn

from lmt import LinearModelTree

from .models import ACT_DIM, ACTION_MAPS, OBS_DIM, map_action
from .trainer import Trainer

#: Output names of trees of physical commands (``bench.rollouts.COMMAND_OUTPUTS``): refused.
COMMAND_OUTPUTS = ("f1_kN", "f2_kN", "f3_kN", "alpha1_deg", "alpha2_deg")
#: How far inside ±1 the actor's mean action z stays (module docstring: PPO's log-probs).
SATURATION_MARGIN = 1e-4


def unmap_action(a: torch.Tensor, action_map: str) -> torch.Tensor:
    """Inverse of ``agents.models.map_action`` on [-1, 1]^5: the actor's z of env action a."""
    if action_map not in ACTION_MAPS:
        raise ValueError(f"action_map must be one of {ACTION_MAPS}, got {action_map!r}")
    if action_map == "env":
        return a
    f = a[..., :2]
    thrust = torch.where(f >= 0, 100.0 * f, 70.0 * f)  # kN
    return torch.cat([(thrust - 15.0) / 85.0, a[..., 2:]], dim=-1)


def check_tree(tree, where: str = "tree") -> LinearModelTree:
    """A fitted docking tree of normalised actions (9 features → 5 outputs), else ValueError."""
    if not isinstance(tree, LinearModelTree) or not hasattr(tree, "coef_"):
        raise ValueError(f"{where} must be a fitted lmt.LinearModelTree, got {type(tree).__name__}")
    if tree.n_features_in_ != OBS_DIM or tree.n_outputs_ != ACT_DIM:
        raise ValueError(f"{where} maps {tree.n_features_in_} features to {tree.n_outputs_} outputs; "
                         f"allowed: {OBS_DIM} observations to {ACT_DIM} actions")
    if tuple(tree.output_names_) == COMMAND_OUTPUTS:
        raise ValueError(f"{where} outputs physical commands {COMMAND_OUTPUTS} (target 'command'); "
                         f"allowed: a tree of normalised actions (target 'action')")
    return tree


class TreeGaussianHead(nn.Module):
    """``forward(obs_normalised) -> (loc, scale)`` like ``agents.models.GaussianHead``, with the
    mean from a tree's leaf models (module docstring). ``obs_loc`` / ``obs_scale``: the
    trainer's frozen ObservationNorm; ``action_map``: ``env.action_map``."""

    def __init__(self, tree: LinearModelTree, obs_loc: torch.Tensor, obs_scale: torch.Tensor,
                 action_map: str = "env", init_log_std: float = -1.0):
        super().__init__()
        check_tree(tree)
        map_action(torch.zeros(ACT_DIM), action_map)  # validates
        self.action_map = action_map
        self._tree_dict = tree.to_dict()  # nodes and metadata of the exported tree
        self.depth = tree.get_depth()
        loc, scale = (torch.as_tensor(v).detach().reshape(-1) for v in (obs_loc, obs_scale))
        if loc.shape != (OBS_DIM,) or scale.shape != (OBS_DIM,) or not bool((scale > 0).all()):
            raise ValueError(f"obs_loc and obs_scale must be ({OBS_DIM},) with scale > 0")
        long = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.int64)  # noqa: E731
        self.register_buffer("obs_loc", loc.double().clone())
        self.register_buffer("obs_scale", scale.double().clone())
        self.register_buffer("children_left", long(tree.children_left_))
        self.register_buffer("children_right", long(tree.children_right_))
        self.register_buffer("feature", long(tree.feature_).clamp(min=0))  # leaves' -2 → 0, never read
        self.register_buffer("threshold", torch.as_tensor(tree.threshold_, dtype=torch.float64))
        self.register_buffer("node_leaf", long(tree.node_leaf_))
        self.register_buffer("x_mean", torch.as_tensor(tree.x_mean_, dtype=torch.float64))
        self.register_buffer("x_scale", torch.as_tensor(tree.x_scale_, dtype=torch.float64))
        coef = torch.as_tensor(tree.coef_, dtype=torch.float64)
        intercept = torch.as_tensor(tree.intercept_, dtype=torch.float64)
        self.weight = nn.Parameter(coef * self.x_scale)
        self.bias = nn.Parameter(intercept + (coef * self.x_mean).sum(-1))
        self.log_std = nn.Parameter(torch.full((ACT_DIM,), float(init_log_std)))
        self.max_log_std = 2.0  # agents.curriculum.log_std_cap may lower it

    def raw_observation(self, obs: torch.Tensor) -> torch.Tensor:
        """ObservationNorm undone, float64."""
        return obs.double() * self.obs_scale + self.obs_loc

    def leaf(self, x: torch.Tensor) -> torch.Tensor:
        """Leaf index (row of ``weight``) of raw observations x (…, 9): go left iff x_f <= t."""
        rows = x.reshape(-1, OBS_DIM).double()
        node = torch.zeros(rows.shape[0], dtype=torch.int64, device=rows.device)
        for _ in range(self.depth):
            left = self.children_left[node]
            go_left = rows.gather(1, self.feature[node].unsqueeze(1)).squeeze(1) <= self.threshold[node]
            step = torch.where(go_left, left, self.children_right[node])
            node = torch.where(left >= 0, step, node)  # a leaf stays
        return self.node_leaf[node].reshape(x.shape[:-1])

    def tree_output(self, x: torch.Tensor) -> torch.Tensor:
        """The leaf models' unclipped outputs of raw observations (…, 9), float64. Elementwise
        products and a sum: no matmul for autocast to lower."""
        x = x.double()
        leaf = self.leaf(x)
        xs = (x - self.x_mean) / self.x_scale
        return (self.weight[leaf] * xs.unsqueeze(-2)).sum(-1) + self.bias[leaf]

    def forward(self, obs: torch.Tensor):
        action = self.tree_output(self.raw_observation(obs)).clamp(-1.0, 1.0)
        lim = 1.0 - SATURATION_MARGIN
        z = unmap_action(action, self.action_map).clamp(-lim, lim)
        loc = torch.atanh(z).float()
        return loc, self.log_std.float().clamp(-5.0, self.max_log_std).exp().expand_as(loc)

    def to_tree(self) -> LinearModelTree:
        """A new tree: the initial tree's nodes (features, thresholds, children, statistics of
        the original fit) with the trained leaf coefficients."""
        with torch.no_grad():
            coef = self.weight / self.x_scale  # back to original units
            intercept = self.bias - (coef * self.x_mean).sum(-1)
        d = copy.deepcopy(self._tree_dict)
        d["leaves"]["coef"] = coef.cpu().numpy().tolist()
        d["leaves"]["intercept"] = intercept.cpu().numpy().tolist()
        return LinearModelTree.from_dict(d)


class TreePolicy(nn.Module):
    """The head's deterministic controller on raw observations: (…, 9) → env actions (…, 5)
    in [-1, 1], float32 (what the exported tree does under ``bench.rollouts.TreeController``)."""

    def __init__(self, head: TreeGaussianHead):
        super().__init__()
        self.head = head

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.head.tree_output(obs).clamp(-1.0, 1.0).float()


def make_tree_actor(tree: LinearModelTree, obs_loc, obs_scale, action_map: str = "env",
                    init_log_std: float = -1.0):
    """``agents.models.make_actor``'s ProbabilisticActor with a ``TreeGaussianHead``."""
    from tensordict.nn import TensorDictModule
    from torchrl.modules import ProbabilisticActor, TanhNormal

    head = TreeGaussianHead(tree, obs_loc, obs_scale, action_map, init_log_std)
    module = TensorDictModule(head, in_keys=["observation"], out_keys=["loc", "scale"])
    return ProbabilisticActor(
        module, in_keys=["loc", "scale"], out_keys=["action"], distribution_class=TanhNormal,
        distribution_kwargs={"low": -1.0, "high": 1.0, "tanh_loc": False}, return_log_prob=True)


def load_tree_inputs(cfg):
    """(tree, policy or None) of ``checkpoint.init_tree`` and ``checkpoint.obs_norm_policy``,
    checked against the config; ValueError naming the field."""
    from .policy import load_policy

    ck = cfg.checkpoint
    if not ck.init_tree:
        raise ValueError('config checkpoint.init_tree = "" is invalid; allowed: a tree file (lmt JSON)')
    path = Path(ck.init_tree)
    if not path.is_file():
        raise ValueError(f"config checkpoint.init_tree = {ck.init_tree!r}: no such file; "
                         f"allowed: a tree file (lmt JSON)")
    try:
        tree = LinearModelTree.load(path)
    except ValueError as exc:  # lmt.TreeFileError
        raise ValueError(f"config checkpoint.init_tree = {ck.init_tree!r}: {exc}") from None
    check_tree(tree, f"config checkpoint.init_tree = {ck.init_tree!r}")
    policy = None
    if ck.obs_norm_policy:
        try:
            policy = load_policy(ck.obs_norm_policy)
        except (FileNotFoundError, ValueError) as exc:
            raise ValueError(f"config checkpoint.obs_norm_policy = {ck.obs_norm_policy!r}: {exc}") from None
        if policy.info["env_id"] != cfg.env.env_id:
            raise ValueError(f"config checkpoint.obs_norm_policy = {ck.obs_norm_policy!r} was trained on "
                             f"{policy.info['env_id']!r}, env.env_id is {cfg.env.env_id!r}; allowed: the same env id")
    return tree, policy


class TreeTrainer(Trainer):
    """``Trainer`` whose actor is ``checkpoint.init_tree``'s tree (``TreeGaussianHead``); the
    critic is the usual MLP, fresh (``checkpoint.critic_warmup_batches`` trains it alone first).

    The observation normaliser, which now feeds only the critic, is
    ``checkpoint.obs_norm_policy``'s, else drawn from random-action rollouts as in a new run;
    frames count from 0. Evaluations write the fine-tuned tree where a run writes policy files:
    ``tree.json`` (latest), ``trees/tree_<frames>.json``, ``best_tree.json``. A checkpoint
    holds the initial tree, so a run resumes without the tree file."""

    def __init__(self, cfg, run_dir: Path, resume_payload: dict | None = None, command: str | None = None):
        saved = (resume_payload or {}).get("init_tree")
        if saved is not None:
            self.init_tree, self._norm_policy = check_tree(LinearModelTree.from_dict(saved)), None
        else:  # before anything is built: a bad tree or policy file costs nothing
            self.init_tree, self._norm_policy = load_tree_inputs(cfg)
        super().__init__(cfg, run_dir, resume_payload, command)

    def _init_observation_norm(self, resume_payload: dict | None):
        if resume_payload is None and self._norm_policy is not None:
            self.obs_norm.loc = self._norm_policy.module.loc.clone()
            self.obs_norm.scale = self._norm_policy.module.scale.clone()
            return None  # not a warm start: no actor, no frames from the file
        return super()._init_observation_norm(resume_payload)

    def _build_networks(self, warm) -> None:
        from .models import make_critic

        cfg = self.cfg
        self.actor = make_tree_actor(self.init_tree, self.obs_norm.loc, self.obs_norm.scale,
                                     cfg.env.action_map, cfg.loss.init_log_std)
        self.head = self.actor.module[0].module
        self.critic = make_critic(cfg.loss.hidden, symlog=cfg.env.obs_symlog)
        td = self.env.fake_tensordict()
        with torch.no_grad():
            self.actor(td)
            self.critic(td)

    def deterministic_policy(self) -> TreePolicy:
        return TreePolicy(self.head)

    def numpy_policy(self):
        tree = self.head.to_tree()  # evaluate what is exported

        def act(obs: np.ndarray) -> np.ndarray:
            return np.clip(tree.predict(np.asarray(obs, dtype=np.float64)), -1.0, 1.0).astype(np.float32)
        return act

    def export_policy(self, path: Path, evaluation: dict | None) -> None:
        """The tree file in place of ``path``'s policy file: policy.pt → tree.json,
        policies/policy_<frames>.pt → trees/tree_<frames>.json, best_policy.pt → best_tree.json."""
        from common.io import atomic_path

        path = Path(path)
        if path.parent.name == "policies":
            path = path.parent.parent / "trees" / path.name
        path = path.with_name(path.stem.replace("policy", "tree") + ".json")
        with atomic_path(path) as tmp:  # lmt writes the file; atomic_path gives it ordinary permissions
            self.head.to_tree().save(tmp)

    def payload(self, episodes_cut: bool) -> dict:
        return {**super().payload(episodes_cut), "init_tree": self.init_tree.to_dict()}
