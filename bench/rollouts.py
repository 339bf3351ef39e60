"""Rollouts: run a controller from every start of a set in the batched env and record every
episode, optionally with a second controller beside it (paper §IV: both agents from the same
1000 random starts). Behind ``dockbench evaluate``; ``bench.scores`` turns them into Table I.

A controller is any callable ``obs (B, 9) float32 → actions (B, 5)`` in [-1, 1]
(paper eqs. 1-2): the deterministic policy (``agents.load_policy``), a tree through
``TreeController``, or the scripted baseline. ``run(env_id, starts, drive, beside)``
lets ``drive`` act and evaluates ``beside`` on the very same observations without
letting it act: "the tree beside the policy" is ``run(..., drive=policy, beside=tree)``,
and the policy labelling the states the tree visits is ``run(..., drive=tree,
beside=policy)``.

How it runs: ``batch`` vessels (default 256) in one ``AsvDockingVectorEnv`` with
autoreset DISABLED; the starts are a queue, and a vessel whose episode ends is reset
(``reset(options={"reset_mask", "starts"})``) to the next start, so every simulated
step belongs to an episode until the queue runs dry (then finished vessels replay
their start as ignored filler until the last episode ends). Hulls never interact,
so an episode does not depend on which vessel slot or which neighbours it had
(tested against the single env). Episodes run to their natural end (docked, crashed,
timeout at ``max_episode_steps``); scores cut them later (``bench.scores``).

Rollouts file (``Rollouts.save``, npz, format ``dockbench-rollouts/1``), E episodes,
S = Σ steps rows; episode e owns rows ``offsets[e]:offsets[e + 1]`` in time order:

=================  ==========  =====================================================
array              shape       meaning
=================  ==========  =====================================================
``starts``         (E, 6) f8   [x, y, ψ, u, v, r] of each episode
``offsets``        (E+1,) i8   row ranges; ``steps = diff(offsets)``
``outcome``        (E,) i1     envs.task codes: 1 docked, 2 crashed, 3 timeout
``returns``        (E,) f8     sum of rewards
``obs``            (S, 9) f4   observation seen at each step (envs.episodes.OBS_NAMES)
``pose``           (S, 3) f4   world [x, y, ψ] when that observation was taken
``actions``        (S, 5) f4   the driver's action (env action order f1 f2 f3 α1 α2)
``beside``         (S, 5) f4   the other controller's action on the same obs (or absent)
``reward``         (S,) f4     reward of each step
``final_obs``      (E, 9) f4   observation after the last step
``final_pose``     (E, 3) f4   pose after the last step (the path's last point)
``meta``           () str      JSON: env_id, env_kwargs, drive/beside names, start-set
                               seed and SHA-256, timings, provenance
=================  ==========  =====================================================

The path of episode e is ``pose[rows]`` followed by ``final_pose[e]``.

CLI (``dockbench evaluate``): ``--policy P [--tree T.json] [--env ID] [--starts FILE]
[--n N] [--batch 256] [--cut 800] --out DIR [--save-rollouts [DIR2]]``; writes the Table I
scores (``bench.scores``) as ``scores.md`` + ``scores.json`` in DIR. ``--policy`` also takes
``sb3:MODEL.zip``, ``MODULE:ATTR`` and ``FILE.py:ATTR``, ``--tree`` ``MODULE:ATTR`` and
``FILE.py:ATTR`` (``bench.controllers``: the grammar, and the checks that refuse a controller
before any run with exit code 2); ``--episodes`` is ``--n``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

FORMAT = "dockbench-rollouts/1"
Controller = Callable[[np.ndarray], np.ndarray]

#: Tree output conventions: normalised actions, or physical commands in report units.
ACTION_OUTPUTS = ("f1", "f2", "f3", "alpha1", "alpha2")
COMMAND_OUTPUTS = ("f1_kN", "f2_kN", "f3_kN", "alpha1_deg", "alpha2_deg")
TARGETS = ("action", "command")


def targets_from_actions(actions: np.ndarray, target: str) -> np.ndarray:
    """What a tree is fitted on: the normalised actions, or [f1, f2, f3 (kN), α1, α2 (deg)]."""
    from envs import vessel

    if target == "action":
        return np.asarray(actions, dtype=np.float64)
    if target == "command":
        return vessel.action_to_command(actions) * vessel.OUTPUT_SCALE
    raise ValueError(f"target must be one of {TARGETS}, got {target!r}")


def actions_from_outputs(y: np.ndarray, target: str) -> np.ndarray:
    """Inverse of ``targets_from_actions``, clipped to the actuator range (what the env applies)."""
    from envs import vessel

    if target == "action":
        return np.clip(y, -1.0, 1.0)
    if target == "command":
        return vessel.command_to_action(np.asarray(y) / vessel.OUTPUT_SCALE, clip=True)
    raise ValueError(f"target must be one of {TARGETS}, got {target!r}")


def output_names(target: str) -> tuple[str, ...]:
    if target not in TARGETS:
        raise ValueError(f"target must be one of {TARGETS}, got {target!r}")
    return ACTION_OUTPUTS if target == "action" else COMMAND_OUTPUTS


class TreeController:
    """A fitted ``lmt.LinearModelTree`` as a controller: obs (B, 9) → actions (B, 5) in [-1, 1].

    The tree's outputs are normalised actions (``target="action"``) or physical commands
    in kN / deg (``"command"``); by default read from the tree's ``output_names_``
    (``ACTION_OUTPUTS`` / ``COMMAND_OUTPUTS``, as ``bench.distill`` names them). Outputs
    beyond the actuator range are clipped, as the env would clip them.
    """

    def __init__(self, tree, target: str | None = None, name: str = "tree"):
        names = tuple(getattr(tree, "output_names_", ()))
        if target is None:
            target = "command" if names == COMMAND_OUTPUTS else "action"
        if target not in TARGETS:
            raise ValueError(f"target must be one of {TARGETS}, got {target!r}")
        if getattr(tree, "n_features_in_", 9) != 9 or getattr(tree, "n_outputs_", 5) != 5:
            raise ValueError(f"a docking tree maps 9 observations to 5 outputs, got "
                             f"{getattr(tree, 'n_features_in_', '?')} → {getattr(tree, 'n_outputs_', '?')}")
        self.tree, self.target, self.name = tree, target, name
        from lmt import LinearModelTree

        self._lmt = isinstance(tree, LinearModelTree)

    def __call__(self, obs) -> np.ndarray:
        x = np.ascontiguousarray(obs, dtype=np.float64)
        one = x.ndim == 1
        x = x.reshape(1, -1) if one else x
        # The env's observations are finite (9,) or (B, 9) rows: a linear model tree predicts them
        # without scikit-learn's per-call validation (check_input=False), other models validate.
        fast = self._lmt and x.ndim == 2 and x.shape[1] == 9 and np.isfinite(x).all()
        y = self.tree.predict(x, check_input=False) if fast else self.tree.predict(x)
        a = actions_from_outputs(y, self.target).astype(np.float32)
        return a[0] if one else a


def _check_out(a, b: int, who: str) -> np.ndarray:
    a = np.asarray(a)
    if a.shape != (b, 5):
        raise ValueError(f"controller {who!r} must return actions of shape ({b}, 5), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"controller {who!r} returned non-finite actions (allowed range [-1, 1])")
    return a


_DIGEST_ARRAYS = ("starts", "offsets", "outcome", "returns", "obs", "pose", "actions", "beside", "reward",
                  "final_obs", "final_pose")


@dataclasses.dataclass
class Rollouts:
    """Every episode of one evaluation run (layout in the module docstring)."""

    starts: np.ndarray
    offsets: np.ndarray
    outcome: np.ndarray
    returns: np.ndarray
    obs: np.ndarray
    pose: np.ndarray
    actions: np.ndarray
    beside: np.ndarray | None
    reward: np.ndarray
    final_obs: np.ndarray
    final_pose: np.ndarray
    meta: dict

    @property
    def n_episodes(self) -> int:
        return len(self.starts)

    @property
    def steps(self) -> np.ndarray:
        return np.diff(self.offsets)

    @property
    def step_index(self) -> np.ndarray:
        """(S,) time step of each row within its episode (0 = the start's observation)."""
        return np.arange(self.offsets[-1]) - np.repeat(self.offsets[:-1], self.steps)

    @property
    def episode_of_row(self) -> np.ndarray:
        return np.repeat(np.arange(self.n_episodes), self.steps)

    def outcome_names(self) -> np.ndarray:
        from envs.task import OUTCOME_NAMES

        return np.array([OUTCOME_NAMES[c] for c in self.outcome])

    def digest(self) -> str:
        """SHA-256 of every episode's arrays (starts, outcomes, steps, observations, poses,
        actions, the controller beside, rewards, returns, final observations and poses).

        Two runs with the same digest are the same episodes to the last bit: recorded beside
        a result with the CPU it ran on, it shows whether a run on another machine matches."""
        import hashlib

        h = hashlib.sha256()
        for k in _DIGEST_ARRAYS:
            a = getattr(self, k)
            if a is None:
                continue
            a = np.ascontiguousarray(a)
            h.update(f"{k}:{a.dtype.str}:{a.shape};".encode())
            h.update(a.tobytes())
        return h.hexdigest()

    def outcome_string(self) -> str:
        """One letter per episode in start order: D docked, C crashed, T timeout."""
        letters = {1: "D", 2: "C", 3: "T"}
        return "".join(letters.get(int(c), "?") for c in self.outcome)

    def rows(self, episode: int) -> slice:
        return slice(int(self.offsets[episode]), int(self.offsets[episode + 1]))

    def path(self, episode: int) -> np.ndarray:
        """(T + 1, 3) world [x, y, ψ] from the start to the last pose."""
        return np.vstack([self.pose[self.rows(episode)], self.final_pose[episode][None]]).astype(np.float64)

    def save(self, path: str | Path, compress: bool = True) -> None:
        """Write the npz atomically."""
        import io

        from common.io import write_atomic

        arrays = {k: getattr(self, k) for k in ("starts", "offsets", "outcome", "returns", "obs", "pose",
                                                 "actions", "reward", "final_obs", "final_pose")}
        if self.beside is not None:
            arrays["beside"] = self.beside
        arrays["format"] = np.array(FORMAT)
        arrays["meta"] = np.array(json.dumps(self.meta, default=float))
        buf = io.BytesIO()
        (np.savez_compressed if compress else np.savez)(buf, **arrays)
        write_atomic(path, buf.getvalue())

    @classmethod
    def load(cls, path: str | Path) -> "Rollouts":
        """Read and validate a rollouts file (ValueError naming the problem)."""
        try:
            with np.load(path, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
        except (OSError, ValueError) as exc:
            raise ValueError(f"{path} is not a readable rollouts file ({exc})") from None
        if str(data.get("format", "")) != FORMAT:
            raise ValueError(f"{path}: not a rollouts file (format {FORMAT!r} expected)")
        need = ("starts", "offsets", "outcome", "returns", "obs", "pose", "actions", "reward", "final_obs",
                "final_pose", "meta")
        missing = [k for k in need if k not in data]
        if missing:
            raise ValueError(f"{path}: missing arrays {missing}")
        e, s = len(data["starts"]), int(data["offsets"][-1]) if len(data["offsets"]) else -1
        shapes = {"starts": (e, 6), "offsets": (e + 1,), "outcome": (e,), "returns": (e,), "obs": (s, 9),
                  "pose": (s, 3), "actions": (s, 5), "reward": (s,), "final_obs": (e, 9), "final_pose": (e, 3)}
        if "beside" in data:
            shapes["beside"] = (s, 5)
        for k, shape in shapes.items():
            if data[k].shape != shape:
                raise ValueError(f"{path}: {k} must have shape {shape}, got {data[k].shape}")
        if data["offsets"][0] != 0 or np.any(np.diff(data["offsets"]) < 1):
            raise ValueError(f"{path}: offsets must start at 0 and increase (every episode has >= 1 step)")
        return cls(**{k: data[k] for k in need if k != "meta"}, beside=data.get("beside"),
                   meta=json.loads(str(data["meta"])))


def run(env_id: str, starts, drive: Controller, beside: Controller | None = None, *, batch: int = 256,
        env_kwargs: dict | None = None, hulls_per_model: int = 16, drive_name: str = "drive",
        beside_name: str | None = None, meta: dict | None = None, workers: int = 1) -> Rollouts:
    """Run ``drive`` from every start (E, 6) until every episode ends; ``beside`` sees the same obs.

    ``env_kwargs``: DockingConfig keyword arguments (default: the id's registered ones;
    a ``StartSet``'s ``env_kwargs`` rebuild the env it was drawn in). ``workers`` > 1
    splits the starts into contiguous parts run in that many processes (this one and
    ``workers - 1`` spawned ones, kept for later calls; controllers must pickle; a script
    that uses them needs the ``if __name__ == "__main__":`` guard of spawned processes).
    The result is the same, episode for episode and bit for bit, whatever ``batch`` and
    ``workers`` are, for controllers whose rows do not depend on the batch: trees, the
    scripted baseline and policy files (``agents.load_policy`` computes each row with a fixed
    order of operations, ``agents.inference``). A controller that batches through BLAS
    (a plain torch module, say) may round a row differently at another batch size.
    """
    starts = np.asarray(getattr(starts, "starts", starts), dtype=np.float64)
    if int(workers) != workers or workers < 1:
        raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
    kw = dict(batch=batch, env_kwargs=env_kwargs, hulls_per_model=hulls_per_model, drive_name=drive_name,
              beside_name=beside_name, meta=meta)
    workers = int(max(1, min(workers, len(starts))))
    if workers == 1:
        return _run_serial(env_id, starts, drive, beside, **kw)
    t0, c0 = time.perf_counter(), time.process_time()
    parts = np.array_split(np.arange(len(starts)), workers)
    pool = _pool(workers - 1)
    kw["batch"] = int(max(1, -(-batch // workers)))  # the same vessels in all, spread over the processes
    futures = [pool.submit(_run_serial, env_id, starts[p], drive, beside, **kw) for p in parts[1:]]
    first = _run_serial(env_id, starts[parts[0]], drive, beside, **kw)
    out = concat([first] + [f.result() for f in futures])
    out.meta.update(workers=workers, wall_s=time.perf_counter() - t0, cpu_s_main=time.process_time() - c0,
                    cpu_s=sum(r for r in out.meta.pop("cpu_s_parts")))
    return out


_POOL = None


def _pool(n: int):
    """A persistent spawn pool of ``n`` processes (spawned once: imports cost seconds)."""
    global _POOL
    import concurrent.futures as cf
    import multiprocessing as mp

    if _POOL is None or _POOL._max_workers < n:
        if _POOL is not None:
            _POOL.shutdown()
        _POOL = cf.ProcessPoolExecutor(max_workers=n, mp_context=mp.get_context("spawn"),
                                       initializer=worker_init)
    return _POOL


def worker_init() -> None:
    """Set up a worker process (this pool's, or another runner's such as ``bench.matrix``'s):
    passive OpenMP waiting, torch loaded, one thread."""
    from common.threads import passive_wait, set_threads

    passive_wait()
    try:
        import torch  # noqa: F401  (now, so that a task finds it on one thread)
    except ImportError:  # pragma: no cover - torch is a dependency
        pass
    set_threads(1)


def shutdown_pool() -> None:
    global _POOL
    if _POOL is not None:
        _POOL.shutdown()
        _POOL = None


def concat(parts: list[Rollouts]) -> Rollouts:
    """Rollouts of consecutive start blocks as one (episode order kept)."""
    if len(parts) == 1:
        return parts[0]
    cat = lambda k: np.concatenate([getattr(p, k) for p in parts])
    offsets = [np.zeros(1, dtype=np.int64)]
    base = 0
    for p in parts:
        offsets.append(p.offsets[1:] + base)
        base += int(p.offsets[-1])
    meta = dict(parts[0].meta)
    for k in ("episodes", "vessel_steps", "recorded_steps"):
        meta[k] = int(sum(p.meta[k] for p in parts))
    for k in ("run_s", "drive_s", "beside_s", "build_s"):
        meta[k + "_parts"] = [p.meta[k] for p in parts]
    meta["cpu_s_parts"] = [p.meta["cpu_s"] for p in parts]
    beside = cat("beside") if parts[0].beside is not None else None
    return Rollouts(starts=cat("starts"), offsets=np.concatenate(offsets), outcome=cat("outcome"),
                    returns=cat("returns"), obs=cat("obs"), pose=cat("pose"), actions=cat("actions"), beside=beside,
                    reward=cat("reward"), final_obs=cat("final_obs"), final_pose=cat("final_pose"), meta=meta)


def _run_serial(env_id: str, starts: np.ndarray, drive: Controller, beside: Controller | None, *, batch: int,
                env_kwargs: dict | None, hulls_per_model: int, drive_name: str, beside_name: str | None,
                meta: dict | None) -> Rollouts:
    import envs
    from envs.batched import AsvDockingVectorEnv
    from envs.task import OUTCOME_NAMES
    from gymnasium.vector import AutoresetMode

    starts = np.asarray(getattr(starts, "starts", starts), dtype=np.float64)
    if starts.ndim != 2 or starts.shape[1] != 6 or len(starts) < 1:
        raise ValueError(f"starts must have shape (n >= 1, 6) [x, y, psi, u, v, r], got {starts.shape}")
    if int(batch) != batch or batch < 1:
        raise ValueError(f"batch must be an integer >= 1, got {batch!r}")
    if env_id not in envs.VARIANTS:
        raise ValueError(f"unknown env id {env_id!r}; known: {sorted(envs.VARIANTS)}")
    kwargs = dict(envs.VARIANTS[env_id]) if env_kwargs is None else dict(env_kwargs)
    code = {name: c for c, name in enumerate(OUTCOME_NAMES)}
    n_ep = len(starts)
    b = int(min(batch, n_ep))
    t0, c0 = time.perf_counter(), time.process_time()
    vec = AsvDockingVectorEnv(b, autoreset_mode=AutoresetMode.DISABLED, hulls_per_model=hulls_per_model, **kwargs)
    t_built = time.perf_counter()
    try:
        slot_ep = np.arange(b)
        next_ep = b
        obs, _ = vec.reset(options={"starts": list(starts[:b])})
        pose = vec.poses()
        rec_ep, rec_obs, rec_pose, rec_act, rec_bes, rec_rew = [], [], [], [], [], []
        outcome = np.zeros(n_ep, dtype=np.int8)
        returns = np.zeros(n_ep)
        final_obs = np.zeros((n_ep, 9), dtype=np.float32)
        final_pose = np.zeros((n_ep, 3), dtype=np.float32)
        ended = 0
        t_drive = t_beside = 0.0
        while ended < n_ep:
            ta = time.perf_counter()
            a = _check_out(drive(obs), b, drive_name).astype(np.float32)
            tb = time.perf_counter()
            t_drive += tb - ta
            if beside is not None:
                rec_bes.append(_check_out(beside(obs), b, beside_name or "beside").astype(np.float32))
                t_beside += time.perf_counter() - tb
            rec_ep.append(slot_ep.copy())
            rec_obs.append(obs)
            rec_pose.append(pose.astype(np.float32))
            rec_act.append(np.clip(a, -1.0, 1.0))
            obs, reward, term, trunc, info = vec.step(a)
            rec_rew.append(reward.astype(np.float32))
            live = slot_ep >= 0
            np.add.at(returns, slot_ep[live], reward[live])
            done = term | trunc
            pose = info["pose"]
            if not done.any():
                continue
            fin = np.flatnonzero(done & live)
            eps = slot_ep[fin]
            outcome[eps] = [code[o] for o in info["outcome"][fin]]
            final_obs[eps] = obs[fin]
            final_pose[eps] = pose[fin]
            ended += len(fin)
            again = []
            for s in np.flatnonzero(done):
                if next_ep < n_ep:
                    slot_ep[s] = next_ep
                    next_ep += 1
                else:
                    slot_ep[s] = -1  # filler: replays a start, its rows are dropped
                again.append(starts[slot_ep[s]] if slot_ep[s] >= 0 else vec.starts[s])
            if ended >= n_ep:
                break
            given = [None] * b
            for s, st in zip(np.flatnonzero(done), again):
                given[s] = st
            fresh, _ = vec.reset(options={"reset_mask": done, "starts": given})
            obs = np.where(done[:, None], fresh, obs)
            pose = np.where(done[:, None], vec.poses(), pose)
        wall_run = time.perf_counter() - t_built
    finally:
        vec.close()
    ep = np.stack(rec_ep).ravel()
    keep = np.flatnonzero(ep >= 0)
    order = keep[np.argsort(ep[keep], kind="stable")]  # step-major rows: stable sort keeps time order
    counts = np.bincount(ep[keep], minlength=n_ep)
    offsets = np.zeros(n_ep + 1, dtype=np.int64)
    np.cumsum(counts, out=offsets[1:])
    flat = lambda rec, w: np.stack(rec).reshape(-1, w)[order] if w else np.stack(rec).ravel()[order]
    info_meta = {
        "format": FORMAT, "env_id": env_id, "env_kwargs": _kwargs_json(kwargs), "drive": drive_name,
        "beside": (beside_name or "beside") if beside is not None else None, "batch": b,
        "hulls_per_model": hulls_per_model,
        "episodes": n_ep, "vessel_steps": int(len(ep)), "recorded_steps": int(offsets[-1]),
        "wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0, "build_s": t_built - t0,
        "run_s": wall_run, "drive_s": t_drive, "beside_s": t_beside, **(meta or {}),
    }
    return Rollouts(starts=starts.copy(), offsets=offsets, outcome=outcome, returns=returns,
                    obs=flat(rec_obs, 9).astype(np.float32), pose=flat(rec_pose, 3),
                    actions=flat(rec_act, 5), beside=flat(rec_bes, 5) if beside is not None else None,
                    reward=flat(rec_rew, 0), final_obs=final_obs, final_pose=final_pose, meta=info_meta)


def relabel(ro: Rollouts, controller: Controller, name: str, chunk: int = 65_536) -> Rollouts:
    """The same rollouts with ``controller`` beside the driver, evaluated on the stored observations.

    No simulation: a controller that does not act cannot change the trajectory, so the
    tree beside the policy on a stored policy run costs only its predictions.
    """
    out = np.empty((len(ro.obs), 5), dtype=np.float32)
    for lo in range(0, len(ro.obs), chunk):
        part = ro.obs[lo:lo + chunk]
        out[lo:lo + chunk] = _check_out(controller(part), len(part), name)
    return dataclasses.replace(ro, beside=out, meta={**ro.meta, "beside": name})


def _kwargs_json(kwargs: dict) -> dict:
    from bench.starts import jsonable

    return {k: jsonable(v) for k, v in kwargs.items()}


def policy_and_tree(policy: Controller, tree: Controller, starts, env_id: str, **kw) -> tuple[Rollouts, Rollouts]:
    """The paper's two runs from the same starts: policy drives (tree beside), tree drives (policy beside).

    ``run`` keyword arguments pass through (``workers``, ``batch``, ``env_kwargs``, ...)."""
    meta = kw.pop("meta", {})
    a = run(env_id, starts, policy, tree, drive_name="policy", beside_name="tree", meta=meta, **kw)
    b = run(env_id, starts, tree, policy, drive_name="tree", beside_name="policy", meta=meta, **kw)
    return a, b


def load_teacher(spec: str, env_id: str = "AsvDocking-v0"):
    """(controller, info): a policy file (``agents.load_policy``), ``"scripted"`` for the scripted
    baseline (``bench.scripted.ScriptedDockingController``: a teacher that docks, for checking the
    machinery while no trained policy does), or a controller from outside dockbench
    (``sb3:MODEL.zip``, ``MODULE:ATTR``, ``FILE.py:ATTR``; ``bench.controllers``), probed on real
    observations of ``env_id`` first (``bench.controllers.ControllerError`` naming the problem)."""
    from bench import controllers

    if controllers.is_external(spec):
        return controllers.load(spec, env_id)
    if spec == "scripted":
        import envs
        from bench.scripted import ScriptedDockingController
        from envs.docking import AsvDockingEnv

        env = AsvDockingEnv(**envs.VARIANTS[env_id])
        ctl = ScriptedDockingController(env.sim.model)
        env.close()
        return ctl, {"policy": "scripted", "env_id": env_id}
    import agents

    policy = agents.load_policy(spec)
    return policy, {"policy": str(spec), "env_id": policy.info.get("env_id"), "frames": policy.info.get("frames"),
                    "policy_git_revision": policy.info.get("git_revision")}


def load_tree(path: str | Path):
    from lmt import LinearModelTree

    return LinearModelTree.load(path)


def main(argv: list[str] | None = None) -> int:
    from bench import scores as scores_lib
    from bench import starts as starts_lib
    from common.provenance import provenance

    p = argparse.ArgumentParser(prog="dockbench evaluate",
                                description="Run the policy (and a tree) from the fixed starts; Table I scores.")
    p.add_argument("--policy", required=True, help="policy file (agents.load_policy), 'scripted', sb3:MODEL.zip, "
                   "MODULE:ATTR or FILE.py:ATTR (a controller obs (B, 9) → actions (B, 5); bench/controllers.py)")
    p.add_argument("--tree", default=None, help="LinearModelTree JSON (lmt), or MODULE:ATTR / FILE.py:ATTR (an object "
                   "with predict(X) → (n, 5)); without it only the policy runs")
    p.add_argument("--target", choices=TARGETS, default=None, help="tree outputs (default: from its output names)")
    p.add_argument("--env", default=None, help="env id (default: the start set's, else the policy's)")
    p.add_argument("--starts", default=None, help="start-set file (default: results/starts/<env>.json)")
    p.add_argument("--n", "--episodes", dest="n", type=int, default=None, help="use only the first N starts")
    p.add_argument("--batch", type=int, default=256, help="vessels simulated at once (over all workers)")
    p.add_argument("--workers", type=int, default=2, help="processes (default 2: this machine's cores)")
    p.add_argument("--cut", type=int, default=800, help="score fidelity on steps < CUT (paper: 800)")
    p.add_argument("--out", required=True, help="directory for scores.md / scores.json (and rollouts)")
    p.add_argument("--save-rollouts", nargs="?", const="", default=None, metavar="DIR",
                   help="also write rollouts_<driver>.npz, to DIR (default: --out); `dockbench view DIR` shows them")
    args = p.parse_args(argv)

    from bench.controllers import ControllerError, tree_controller

    try:  # a controller that cannot be scored is refused before any run, and nothing is written
        policy, pinfo = load_teacher(args.policy, args.env or "AsvDocking-v0")
    except ControllerError as exc:
        print(f"dockbench evaluate: {exc}", file=sys.stderr)
        return 2
    env_id = args.env or pinfo.get("env_id") or "AsvDocking-v0"
    sset = starts_lib.load(args.starts or env_id)
    if sset.env_id != env_id:
        raise ValueError(f"start set {sset.path} is for {sset.env_id!r}, not {env_id!r}")
    starts = sset.starts if args.n is None else sset.starts[: args.n]
    meta = {"starts_path": sset.path, "starts_seed": sset.seed, "starts_sha256": sset.sha256,
            "policy": str(args.policy), "policy_frames": pinfo.get("frames"), "tree": args.tree}
    out = Path(args.out)
    cmd = ["dockbench", "evaluate", *(argv if argv is not None else sys.argv[1:])]
    if args.tree is None:
        try:  # a controller of one's own is checked on every call: one that fails later ends the run here
            ro = run(env_id, starts, policy, batch=args.batch, env_kwargs=sset.env_kwargs, drive_name="policy",
                     meta=meta, workers=args.workers)
        except ControllerError as exc:
            print(f"dockbench evaluate: {exc}", file=sys.stderr)
            return 2
        rates = scores_lib.outcome_rates(ro)
        prov = provenance(cmd, **meta)
        result = {"provenance": prov, "env_id": env_id, "episodes": len(starts), "policy": rates,
                  "timing_s": {"policy_run": ro.meta["wall_s"]}}
        from common.io import markdown_table, write_atomic, write_json

        write_json(out / "scores.json", result)
        # rates with their 95 % Wilson interval (outcome_rates' "<outcome>_ci", also in scores.json)
        md = (f"# {env_id}: policy on {len(starts)} starts\n\n"
              + markdown_table(["docked", "crashed", "timeout", "mean steps"],
                               [[scores_lib.pct(rates[o + "_rate"], rates[o + "_ci"]) for o in scores_lib.OUTCOMES]
                                + [f"{rates['mean_steps']:.0f}"]])
              + "\n\nRates with their 95 % Wilson interval in brackets."
              + f"\n\nRegenerate: `{prov['command']}` (git {prov['git_revision']}, {prov['date_utc']}).\n")
        write_atomic(out / "scores.md", md)
        print(md)
        if args.save_rollouts is not None:
            ro.save(Path(args.save_rollouts or out) / "rollouts_policy.npz")
        return 0
    try:  # a tree of one's own is probed before any run, and checked on every call as the policy is
        tree = tree_controller(args.tree, args.target, env_id)
        ro_p, ro_t = policy_and_tree(policy, tree, starts, env_id, batch=args.batch, env_kwargs=sset.env_kwargs,
                                     meta=meta, workers=args.workers)
    except ControllerError as exc:
        print(f"dockbench evaluate: {exc}", file=sys.stderr)
        return 2
    sc = scores_lib.score(ro_p, ro_t, cut=args.cut)
    scores_lib.write(out, sc, provenance(cmd, **meta), title=f"{env_id}: tree vs policy on {len(starts)} starts")
    print(scores_lib.to_markdown(sc))
    if args.save_rollouts is not None:
        ro_p.save(Path(args.save_rollouts or out) / "rollouts_policy.npz")
        ro_t.save(Path(args.save_rollouts or out) / "rollouts_tree.npz")
    return 0


if __name__ == "__main__":
    sys.exit(main())
