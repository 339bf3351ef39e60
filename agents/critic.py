"""A critic for a policy file that has none: policy evaluation of its deterministic policy.

    python -m agents.critic POLICY.pt --out POLICY_WITH_CRITIC.pt [--starts 128] [--seed 3000000]
        [--env ID] [--batch 64] [--hidden H] [--epochs 40] [--threads 1]

Runs the deterministic policy from ``--starts`` seeded starts (start k is the env's reset with
``seed + k``, ``envs.starts.draw_starts``) in the batched env of the policy's env id
(``envs.make_vec`` with the id's registered settings: the env ``bench.distill`` runs in),
records every step's reward and fits V(s) by regression on the discounted returns
G_t = Σ_k γ^k r_{t+k} (γ: the training config's ``loss.gamma``, 0.99 where it has none),
through the actor's normalisation (``loc``, ``scale``, symlog). The policy is deterministic,
and so is the env but for the variants' weather and sensor noise: G_t is the value of s_t
itself (one sample of it in those variants), so Monte-Carlo targets carry no variance that
TD(λ) would have to trade against bias. An episode cut by the step limit (truncated, not
terminated) has a value beyond its last step: its returns are bootstrapped with V of its last
observation from a first fit, and V is refitted from that fit.

The reward is the env's reward (what ``bench.rollouts`` records) plus the training recipe's
shaping (the train config's ``env.shaping``, computed from the raw observations as
``agents.shaping.DockingShaping`` computes it in training). The shaping is in because it is
part of what the policy was trained to maximise: its soft wall and closing-speed cost are
what keep the hull off the quays, so V, and the advantage r + γ V(s') − V(s) that
``bench.distill``'s method "viper" weights states by, judge an action by the policy's own
objective; with the env reward alone a hull closing on a quay at 3 m/s costs nothing until
the contact. The env reward is the distillation env's (the registered task), not the
training env's (its own task weights, dwell docking): the advantage is computed on rollouts of
the distillation env, and r and V must be of the same reward. ``reward_spec`` records which
reward a critic estimates; ``reward_mismatch`` names what differs from another env's.

Fit quality: the episodes k ≡ 4 (mod 5) are held out of the fit; the explained variance
1 − Var(G − V) / Var(G) on their states is printed and stored in the output file's
``critic_info["fit"]`` with the fit's size and CPU time.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time

import numba
import numpy as np

DEFAULT_STARTS = 128
DEFAULT_SEED = 3_000_000  # clear of the published start sets (1 000 000 …) and distillation's (5 000 000 …)
DEFAULT_GAMMA = 0.99  # agents.config's loss.gamma default, for a train config without one
HELDOUT_EVERY = 5  # episode k is held out when k % 5 == 4


# ----------------------------------------------------------------------------- which reward
def critic_mlp(value_operator):
    """The MLP 9 → H → H → 1 inside ``agents.models.make_critic``'s ValueOperator (its Symlog
    step, where there is one, is the policy file's ``obs_symlog``)."""
    from .models import Symlog

    net = value_operator.module.net
    return net[1] if isinstance(net[0], Symlog) else net


def reward_spec(vec, shaping=None, dwell_steps: int = 0) -> dict:
    """What defines the reward of the batched env ``vec`` with ``shaping`` (``ShapingParams`` or
    None) on top: its DockingTask, the berths its vessels dock at, dwell docking, the shaping."""
    berths = sorted({(h.name, int(h.berth_index)) for h in map(vec.vessel_harbour, range(vec.num_envs))})
    return {"task": dataclasses.asdict(vec.vessel_config(0).task), "berths": [list(b) for b in berths],
            "dwell_steps": int(dwell_steps), "shaping": None if shaping is None else dataclasses.asdict(shaping)}


def reward_mismatch(have: dict, want: dict) -> list[str]:
    """The parts of reward spec ``have`` (a critic's) that differ from ``want`` (an env's), named;
    the shaping is not compared (the critic's is recomputed from the observations)."""
    out = []
    task_h, task_w = have.get("task") or {}, want.get("task") or {}
    for k in sorted(set(task_h) | set(task_w)):
        if task_h.get(k) != task_w.get(k):
            out.append(f"task.{k} {task_h.get(k)!r} (env: {task_w.get(k)!r})")
    for k in ("berths", "dwell_steps"):
        if json.loads(json.dumps(have.get(k))) != json.loads(json.dumps(want.get(k))):
            out.append(f"{k} {have.get(k)!r} (env: {want.get(k)!r})")
    return out


class TrainingReward:
    """r = env reward + scale · (Φ(s') − Φ(s) − linger(s') − closing(s')) of a reward spec's
    shaping (``agents.shaping``), from raw observations; the env reward alone without one.

    ``reward(env_reward (S,), obs (S, 9), next_obs (S, 9))`` → float64 (S,), computed in
    float32 as ``DockingShaping`` does in training.
    """

    def __init__(self, spec: dict):
        from .shaping import ShapingParams

        sh = spec.get("shaping")
        try:
            self.params = ShapingParams(**sh) if sh else None
        except TypeError as exc:
            raise ValueError(f"reward spec shaping {sh!r} is not agents.shaping.ShapingParams ({exc})") from None
        self.berths = [tuple(b) for b in spec.get("berths", [])]
        if self.params is not None and self.params.k_geodesic and len(self.berths) != 1:
            raise ValueError(f"a geodesic shaping needs one berth, the reward spec has {self.berths}")
        self._field = None

    def __call__(self, env_reward, obs, next_obs) -> np.ndarray:
        r = np.asarray(env_reward, dtype=np.float32)
        if self.params is None:
            return r.astype(np.float64)
        import torch

        from .shaping import closing_cost, linger_cost, potential

        p = self.params
        if p.k_geodesic and self._field is None:
            self._field = p.field(*self.berths[0])
        o = torch.from_numpy(np.ascontiguousarray(obs, dtype=np.float32))
        n = torch.from_numpy(np.ascontiguousarray(next_obs, dtype=np.float32))
        extra = potential(n, p, self._field) - potential(o, p, self._field)
        if p.k_linger:
            extra = extra - linger_cost(n, p)
        if p.k_closing:
            extra = extra - closing_cost(n, p)
        out = torch.from_numpy(r) + p.scale * extra.squeeze(-1).to(torch.float32)
        return out.numpy().astype(np.float64)


def next_observations(obs: np.ndarray, offsets: np.ndarray, final_obs: np.ndarray) -> np.ndarray:
    """s_{t+1} of every row: the next row of its episode, the episode's final observation after its last row."""
    nxt = np.empty_like(obs)
    nxt[:-1] = obs[1:]
    nxt[np.asarray(offsets[1:]) - 1] = final_obs
    return nxt


# ----------------------------------------------------------------------------- the fit
@numba.njit(cache=True)
def _returns(reward, offsets, gamma, bootstrap, out):
    for e in range(len(offsets) - 1):
        acc = bootstrap[e]
        for t in range(offsets[e + 1] - 1, offsets[e] - 1, -1):
            acc = reward[t] + gamma * acc
            out[t] = acc


def discounted_returns(reward, offsets, gamma: float, bootstrap=None) -> np.ndarray:
    """G_t = r_t + γ r_{t+1} + … + γ^{T−t} V_T per row (float64 (S,)); episode e owns rows
    ``offsets[e]:offsets[e + 1]``, ``bootstrap[e]`` is the value after its last step (0: terminal)."""
    reward = np.ascontiguousarray(reward, dtype=np.float64)
    offsets = np.ascontiguousarray(offsets, dtype=np.int64)
    if not 0.0 <= gamma <= 1.0:
        raise ValueError(f"gamma must be a number in [0, 1], got {gamma!r}")
    if offsets.ndim != 1 or len(offsets) < 1 or offsets[0] != 0 or offsets[-1] != len(reward) or \
            np.any(np.diff(offsets) < 1):
        raise ValueError("offsets must start at 0, increase, and end at the number of rewards")
    boot = np.zeros(len(offsets) - 1) if bootstrap is None else np.ascontiguousarray(bootstrap, dtype=np.float64)
    if boot.shape != (len(offsets) - 1,):
        raise ValueError(f"bootstrap must have one value per episode ({len(offsets) - 1}), got {boot.shape}")
    out = np.empty(len(reward))
    _returns(reward, offsets, float(gamma), boot, out)
    return out


def explained_variance(target, pred) -> float:
    """1 − Var(target − pred) / Var(target) (nan when the target is constant)."""
    target, pred = np.asarray(target, dtype=np.float64), np.asarray(pred, dtype=np.float64)
    var = float(np.var(target))
    return float("nan") if var == 0.0 else 1.0 - float(np.var(target - pred)) / var


def fit_value(X, y, *, loc, scale, symlog: bool, hidden: int = 400, epochs: int = 40, batch_size: int = 256,
              lr: float = 1e-3, seed: int = 0, init=None):
    """The critic MLP 9 → H → H → 1 fitted to V(X) ≈ y by least squares (Adam, cosine-decayed step).

    X: raw observations (n, 9); the MLP reads ``symlog((X − loc) / scale)`` (without symlog where
    ``symlog`` is false), as the actor does. The targets are standardised for the fit and the
    scaling folded back into the last layer, so the MLP returns y's units. ``init``: an MLP to
    start from (a refit). Deterministic for a seed (on one machine and thread count); the
    global torch RNG is left as it was.
    """
    import torch

    from .models import symlog as _symlog
    from .policy import critic_net

    X = np.asarray(X, dtype=np.float32)
    y = np.asarray(y, dtype=np.float64)
    if X.ndim != 2 or X.shape[1] != 9 or len(X) < 2 or y.shape != (len(X),):
        raise ValueError(f"X must be (n >= 2, 9) observations and y (n,) targets, got {X.shape} and {y.shape}")
    if not (np.all(np.isfinite(X)) and np.all(np.isfinite(y))):
        raise ValueError("X and y must be finite")
    for name, v, lo, hi in (("hidden", hidden, 1, 4096), ("epochs", epochs, 1, 10_000),
                            ("batch_size", batch_size, 1, 1 << 20)):
        if not isinstance(v, int) or isinstance(v, bool) or not lo <= v <= hi:
            raise ValueError(f"{name} must be an integer in [{lo}, {hi}], got {v!r}")
    loc = torch.as_tensor(loc, dtype=torch.float32).reshape(9)
    scale = torch.as_tensor(scale, dtype=torch.float32).reshape(9)
    z = (torch.from_numpy(X) - loc) / scale
    if symlog:
        z = _symlog(z)
    mu, sd = float(y.mean()), float(y.std())
    sd = sd if sd > 0 else 1.0
    t = torch.from_numpy(((y - mu) / sd).astype(np.float32))
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        net = critic_net(hidden)
        if init is not None:
            net.load_state_dict(init.state_dict())
            with torch.no_grad():  # the start's output in the standardised units of these targets
                net[-1].weight.div_(sd)
                net[-1].bias.sub_(mu).div_(sd)
        gen = torch.Generator().manual_seed(seed)
        opt = torch.optim.Adam(net.parameters(), lr=lr)
        steps = epochs * math.ceil(len(X) / batch_size)
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=steps)
        for _ in range(epochs):
            for idx in torch.randperm(len(X), generator=gen).split(batch_size):
                loss = torch.nn.functional.mse_loss(net(z[idx]).squeeze(-1), t[idx])
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                sched.step()
    with torch.no_grad():
        net[-1].weight.mul_(sd)
        net[-1].bias.mul_(sd).add_(mu)
    return net.eval()


# ----------------------------------------------------------------------------- the rollouts
@dataclasses.dataclass
class Episodes:
    """The deterministic policy's episodes, rows in episode order and each episode's in time order."""

    obs: np.ndarray  # (S, 9) float32, the observation at each step
    reward: np.ndarray  # (S,) float32, the env reward of each step
    offsets: np.ndarray  # (E + 1,) episode e owns rows offsets[e]:offsets[e + 1]
    final_obs: np.ndarray  # (E, 9) float32, the observation after the last step
    terminated: np.ndarray  # (E,) bool: docked, crashed or left the area (else cut by the step limit)
    outcome: np.ndarray  # (E,) str
    spec: dict  # reward_spec of the env, without shaping


def collect(policy, env_id: str, starts: np.ndarray, *, batch: int = 64, env_kwargs: dict | None = None) -> Episodes:
    """Run ``policy`` from every start (n, 6) in the batched env until every episode has ended.

    A vessel whose episode ends takes the next start; once none is left it replays its start as
    ignored filler until the last episode ends.
    """
    import envs
    from gymnasium.vector import AutoresetMode

    starts = np.asarray(starts, dtype=np.float64)
    n_ep = len(starts)
    b = int(min(batch, n_ep))
    vec = envs.make_vec(b, env_id, autoreset_mode=AutoresetMode.DISABLED, **(env_kwargs or {}))
    try:
        spec = reward_spec(vec)
        slot = np.arange(b)
        nxt = b
        obs, _ = vec.reset(options={"starts": list(starts[:b])})
        rec_ep, rec_obs, rec_rew = [], [], []
        final_obs = np.zeros((n_ep, 9), dtype=np.float32)
        terminated = np.zeros(n_ep, dtype=bool)
        outcome = np.full(n_ep, "", dtype=object)
        ended = 0
        while ended < n_ep:
            a = policy(obs)
            rec_ep.append(slot.copy())
            rec_obs.append(np.asarray(obs, dtype=np.float32))
            obs, reward, term, trunc, info = vec.step(a)
            rec_rew.append(np.asarray(reward, dtype=np.float32))
            done = term | trunc
            if not done.any():
                continue
            fin = np.flatnonzero(done & (slot >= 0))
            eps = slot[fin]
            final_obs[eps] = obs[fin]
            terminated[eps] = term[fin]
            outcome[eps] = info["outcome"][fin]
            ended += len(fin)
            if ended >= n_ep:
                break
            given = [None] * b
            for s in np.flatnonzero(done):
                if nxt < n_ep:
                    slot[s], nxt = nxt, nxt + 1
                    given[s] = starts[slot[s]]
                else:
                    slot[s], given[s] = -1, vec.starts[s]  # filler: its rows are dropped
            fresh, _ = vec.reset(options={"reset_mask": done, "starts": given})
            obs = np.where(done[:, None], fresh, obs)
    finally:
        vec.close()
    ep = np.stack(rec_ep).ravel()
    keep = np.flatnonzero(ep >= 0)
    order = keep[np.argsort(ep[keep], kind="stable")]
    offsets = np.zeros(n_ep + 1, dtype=np.int64)
    np.cumsum(np.bincount(ep[keep], minlength=n_ep), out=offsets[1:])
    return Episodes(obs=np.concatenate(rec_obs)[order], reward=np.concatenate(rec_rew)[order], offsets=offsets,
                    final_obs=final_obs, terminated=terminated, outcome=outcome.astype(str), spec=spec)


def _int_in(name: str, v, lo: int, hi: int) -> int:
    if not isinstance(v, int) or isinstance(v, bool) or not lo <= v <= hi:
        raise ValueError(f"{name} must be an integer in [{lo}, {hi}], got {v!r}")
    return v


def fit_critic(policy, *, env_id: str | None = None, starts: int = DEFAULT_STARTS, seed: int = DEFAULT_SEED,
               batch: int = 64, hidden: int | None = None, epochs: int = 40, env_kwargs: dict | None = None,
               log=print):
    """(critic MLP, critic_info) for ``policy`` (an ``agents.policy.Policy``): module docstring.

    ``env_kwargs``: DockingConfig overrides of the env (default: the id's registered settings);
    ``log``: a print-like callable for progress, or None.
    """
    import envs
    from envs.starts import draw_starts

    from .shaping import ShapingParams

    log = log or (lambda *a, **k: None)
    env_id = env_id or policy.info.get("env_id")
    if env_id not in envs.VARIANTS:
        raise ValueError(f"env must be one of {sorted(envs.VARIANTS)}, got {env_id!r}")
    _int_in("starts", starts, 2, 100_000)
    _int_in("seed", seed, 0, 2**31 - 1)
    _int_in("batch", batch, 1, 4096)
    _int_in("epochs", epochs, 1, 10_000)
    hidden = int(policy.module.mlp[0].out_features) if hidden is None else _int_in("hidden", hidden, 1, 4096)
    config = policy.info.get("config") or {}
    gamma = (config.get("loss") or {}).get("gamma", DEFAULT_GAMMA)
    if not isinstance(gamma, (int, float)) or not 0.0 < gamma < 1.0:
        raise ValueError(f"the policy's loss.gamma must be a number in (0, 1), got {gamma!r}")
    sh = (config.get("env") or {}).get("shaping")
    try:
        shaping = ShapingParams(**sh) if sh else None
    except TypeError as exc:
        raise ValueError(f"the policy's env.shaping {sh!r} is not agents.shaping.ShapingParams ({exc})") from None
    shaping = shaping if shaping is not None and shaping.active else None

    t0, c0 = time.perf_counter(), time.process_time()
    st = draw_starts(env_id, starts, seed, env_kwargs)
    ep = collect(policy, env_id, st, batch=batch, env_kwargs=env_kwargs)
    spec = {**ep.spec, "shaping": None if shaping is None else dataclasses.asdict(shaping)}
    reward = TrainingReward(spec)(ep.reward, ep.obs, next_observations(ep.obs, ep.offsets, ep.final_obs))
    t_roll, c_roll = time.perf_counter() - t0, time.process_time() - c0
    log(f"{env_id}: {starts} episodes, {len(ep.obs):,} states in {t_roll:.0f} s; fitting V (γ = {gamma})")

    n_ep = len(ep.final_obs)
    held = np.arange(n_ep) % HELDOUT_EVERY == HELDOUT_EVERY - 1
    if not held.any():
        held[-1] = True
    row_ep = np.repeat(np.arange(n_ep), np.diff(ep.offsets))
    fit_rows, held_rows = ~held[row_ep], held[row_ep]
    m = policy.module
    kw = dict(loc=m.loc, scale=m.scale, symlog=m.symlog, hidden=hidden, seed=seed)
    cut = ~ep.terminated
    boot = np.zeros(n_ep)
    G = discounted_returns(reward, ep.offsets, gamma, boot)
    net = fit_value(ep.obs[fit_rows], G[fit_rows], epochs=epochs, **kw)
    passes = 1
    if cut.any():  # cut episodes go on beyond the limit: bootstrap them with the first fit, refit
        from .policy import ValueFunction

        boot[cut] = ValueFunction(net, m.loc, m.scale, m.symlog, {})(ep.final_obs[cut])
        G = discounted_returns(reward, ep.offsets, gamma, boot)
        net = fit_value(ep.obs[fit_rows], G[fit_rows], epochs=max(1, epochs // 4), init=net, **kw)
        passes = 2
    from .policy import ValueFunction

    value = ValueFunction(net, m.loc, m.scale, m.symlog, {})
    V = value(ep.obs)
    if cut.any():  # judged on returns bootstrapped by the saved critic itself
        boot[cut] = value(ep.final_obs[cut])
        G = discounted_returns(reward, ep.offsets, gamma, boot)
    ev_held = explained_variance(G[held_rows], V[held_rows])
    fit = {"env_id": env_id, "starts": starts, "seed": seed, "episodes": n_ep, "states": int(len(ep.obs)),
           "heldout_episodes": int(held.sum()), "heldout_states": int(held_rows.sum()),
           "explained_variance_heldout": ev_held,
           "explained_variance_fit": explained_variance(G[fit_rows], V[fit_rows]),
           "mae_heldout": float(np.mean(np.abs(G[held_rows] - V[held_rows]))),
           "return_std_heldout": float(np.std(G[held_rows])),
           "outcomes": {o: int(np.sum(ep.outcome == o)) for o in sorted(set(ep.outcome.tolist()))},
           "cut_by_step_limit": int(cut.sum()), "passes": passes, "hidden": hidden, "epochs": epochs,
           "targets": "discounted returns (Monte Carlo), bootstrapped at the step limit",
           "rollout_cpu_s": c_roll, "cpu_s": time.process_time() - c0, "wall_s": time.perf_counter() - t0}
    info = {"source": "agents.critic", "gamma": float(gamma), "reward": spec, "fit": fit}
    return net, info


def main(argv: list[str] | None = None) -> int:
    from common.threads import set_threads

    from .policy import attach_critic, load_policy

    p = argparse.ArgumentParser(prog="python -m agents.critic", description=__doc__.split("\n")[0])
    p.add_argument("policy", help="policy file (agents.load_policy)")
    p.add_argument("--out", required=True, help="the copy of the policy file with the critic")
    p.add_argument("--starts", type=int, default=DEFAULT_STARTS, help="episodes (start k: reset(seed=seed + k))")
    p.add_argument("--seed", type=int, default=DEFAULT_SEED)
    p.add_argument("--env", default=None, help="env id (default: the policy file's)")
    p.add_argument("--batch", type=int, default=64, help="vessels simulated at once")
    p.add_argument("--hidden", type=int, default=None, help="critic hidden width (default: the actor's)")
    p.add_argument("--epochs", type=int, default=40)
    p.add_argument("--threads", type=int, default=1, help="torch threads of the fit")
    args = p.parse_args(argv)
    _int_in("threads", args.threads, 1, 256)
    policy = load_policy(args.policy)
    set_threads(args.threads)
    net, info = fit_critic(policy, env_id=args.env, starts=args.starts, seed=args.seed, batch=args.batch,
                           hidden=args.hidden, epochs=args.epochs)
    attach_critic(args.policy, args.out, net, info)
    f = info["fit"]
    print(f"explained variance on {f['heldout_episodes']} held-out episodes ({f['heldout_states']:,} states): "
          f"{f['explained_variance_heldout']:.4f} (fit: {f['explained_variance_fit']:.4f}); mean |G - V| "
          f"{f['mae_heldout']:.3f} against a return std of {f['return_std_heldout']:.3f}; {f['cpu_s']:.0f} CPU s; "
          f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
