"""Outcome rates of a policy: docking success, crash and timeout rates from fixed seeded starts.

What training evaluates on (``agents.trainer``), what selection and shipping score with
(``agents.select``, ``agents.ship``), and the ``--by-region`` breakdown of where it fails.

Starts come from ``envs.starts.draw_starts(env_id, n, seed)``: start k is exactly the
start that ``gymnasium.make(env_id).reset(seed=seed + k)`` draws.

Usage: ``python -m agents.outcome_rates POLICY.pt --episodes 1000 --seed 100000 [--out FILE.json]``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable

import numpy as np
from gymnasium.vector import AutoresetMode

from envs.starts import draw_starts  # noqa: F401  (re-exported: agents.outcome_rates.draw_starts)

from .torchrl_env import make_vec_env

OUTCOMES = ("docked", "crashed", "timeout")
TRAINING_ONLY_KWARGS = ("max_start_distance", "min_start_distance", "max_episode_steps")


class Evaluator:
    """Runs a NumPy policy (B, 9) → (B, 5) from fixed starts until every vessel's first episode ends."""

    def __init__(self, env_id: str, starts: np.ndarray, kwargs: dict | None = None, task: dict | None = None,
                 batch: int = 64):
        self.env_id, self.kwargs, self.task = env_id, dict(kwargs or {}), dict(task or {})
        self.starts = np.asarray(starts, dtype=np.float64)
        if self.starts.ndim != 2 or self.starts.shape[1] != 6:
            raise ValueError(f"starts must have shape (n, 6), got {self.starts.shape}")
        self.batch = int(min(batch, len(self.starts)))
        self._vecs: dict[int, object] = {}

    def _vec(self, m: int):
        if m not in self._vecs:
            self._vecs[m] = make_vec_env(m, self.env_id, self.kwargs, self.task,
                                         autoreset_mode=AutoresetMode.NEXT_STEP)
        return self._vecs[m]

    def run(self, policy: Callable[[np.ndarray], np.ndarray]) -> dict:
        t0 = time.perf_counter()
        outcomes, returns, lengths, finals = [], [], [], []
        for lo in range(0, len(self.starts), self.batch):
            chunk = self.starts[lo:lo + self.batch]
            m = len(chunk)
            vec = self._vec(m)
            obs, _ = vec.reset(options={"starts": list(chunk)})
            done = np.zeros(m, dtype=bool)
            ret, length = np.zeros(m), np.zeros(m, dtype=np.int64)
            outcome = np.full(m, "running", dtype=object)
            final = np.zeros_like(obs, dtype=np.float64)
            while not done.all():
                obs, reward, terminated, truncated, info = vec.step(policy(obs))
                live = ~done
                ret[live] += reward[live]
                length[live] += 1
                ended = (terminated | truncated) & live
                outcome[ended] = info["outcome"][ended]
                final[ended] = obs[ended]  # NEXT_STEP autoreset: the episode's last observation
                done |= ended
            outcomes.extend(outcome.tolist())
            returns.extend(ret.tolist())
            lengths.extend(length.tolist())
            finals.extend(np.round(final, 4).tolist())
        return _summary(outcomes, returns, lengths, finals, time.perf_counter() - t0)

    def close(self) -> None:
        for vec in self._vecs.values():
            vec.close()
        self._vecs.clear()


class MixEvaluator:
    """``Evaluator``s of several ids run as one: the summary pools their episodes (in the
    given order) and ``per_id`` holds each id's own rates."""

    def __init__(self, evaluators: dict[str, Evaluator]):
        if not evaluators:
            raise ValueError("MixEvaluator needs at least one Evaluator")
        self.evaluators = dict(evaluators)

    def run(self, policy: Callable[[np.ndarray], np.ndarray]) -> dict:
        t0 = time.perf_counter()
        parts = {k: ev.run(policy) for k, ev in self.evaluators.items()}
        pooled = _summary(*([x for r in parts.values() for x in r[key]]
                            for key in ("outcomes", "returns", "lengths", "final_observations")),
                          time.perf_counter() - t0)
        pooled["per_id"] = {k: {key: r[key] for key in ("episodes", "success_rate", "crash_rate", "timeout_rate")}
                            for k, r in parts.items()}
        return pooled

    def close(self) -> None:
        for ev in self.evaluators.values():
            ev.close()


def _summary(outcomes: list, returns: list, lengths: list, finals: list, wall_s: float) -> dict:
    """Rates with their 95 % Wilson intervals, means and the per-episode lists."""
    from common import stats

    outcomes_arr = np.array(outcomes)
    n = len(outcomes)
    rates = {f"{o}_rate": float(np.mean(outcomes_arr == o)) for o in OUTCOMES}
    # 95 % Wilson interval of each rate, [lo, hi]
    ci = {o: list(stats.wilson(int(np.sum(outcomes_arr == o)), n)) if n else None for o in OUTCOMES}
    return {
        "episodes": n,
        "success_rate": rates["docked_rate"],
        "crash_rate": rates["crashed_rate"],
        "timeout_rate": rates["timeout_rate"],
        "success_ci": ci["docked"],
        "crash_ci": ci["crashed"],
        "timeout_ci": ci["timeout"],
        "mean_return": float(np.mean(returns)),
        "mean_length": float(np.mean(lengths)),
        "wall_s": wall_s,
        "outcomes": outcomes,
        "returns": [round(r, 4) for r in returns],
        "lengths": [int(x) for x in lengths],
        "final_observations": finals,  # (n, 9): x̃, ỹ, ψ̃, u, v, r, l, d_o, ψ̃_o at each episode's end
    }


def start_regions(starts: np.ndarray, harbour="trondheim", depth: float = 200.0, above_tip: float = 40.0) -> np.ndarray:
    """Name of each start's region: ``"slip <pier>"`` (behind a pier, where the straight line to the
    berth runs through it: ``agents.torchrl_env.slip_regions`` widened to ``depth`` m and
    ``above_tip`` m past the pier's tip) or ``"open water"``."""
    from envs.harbour import get_harbour

    from .torchrl_env import slip_regions

    h = get_harbour(harbour)
    xy = np.asarray(starts, dtype=np.float64)[:, :2]
    out = np.full(len(xy), "open water", dtype=object)
    for name, (x0, y0, x1, y1) in slip_regions(h, depth, named=True):
        inside = (xy[:, 0] >= x0) & (xy[:, 0] <= x1) & (xy[:, 1] >= y0) & (xy[:, 1] <= y1 + above_tip)
        out[inside] = f"slip {name}"
    return out


def near_timeouts(outcomes, final_obs) -> np.ndarray:
    """Mask of the timeouts whose last observation lies within 30 m of the berth."""
    f = np.asarray(final_obs, dtype=np.float64)
    return (np.asarray(outcomes) == "timeout") & (np.hypot(f[:, 0], f[:, 1]) < 30.0)


def region_table(starts: np.ndarray, outcomes, final_obs, harbour="trondheim") -> list[dict]:
    """Outcome rates by start region, plus the timeouts that end within 30 m of the berth."""
    regions = start_regions(starts, harbour)
    outcomes = np.asarray(outcomes)
    rows = []
    for r in sorted(set(regions.tolist()), key=lambda n: (n != "open water", n)):
        m = regions == r
        rows.append({"region": r, "starts": int(m.sum()),
                     **{o: float(np.mean(outcomes[m] == o)) for o in OUTCOMES}})
    f = np.asarray(final_obs, dtype=np.float64)
    near = near_timeouts(outcomes, f)
    row = {"region": "timeouts ending < 30 m from the berth", "starts": int(near.sum())}
    if near.any():  # where the closed loop comes to rest (berth in the body frame, paper eq. 2)
        g = f[near]
        row["median_rest"] = {"x_tilde_m": float(np.median(g[:, 0])), "y_tilde_m": float(np.median(g[:, 1])),
                              "abs_psi_tilde_deg": float(np.degrees(np.median(np.abs(g[:, 2])))),
                              "speed_m_s": float(np.median(np.hypot(g[:, 3], g[:, 4])))}
    rows.append(row)
    return rows


def resting_actions(policy: Callable[[np.ndarray], np.ndarray], outcomes, final_obs) -> dict | None:
    """Median |action| per output at the last observation of the timeouts that end within 30 m
    of the berth: near 0 means the deterministic policy has no command there (it hovers)."""
    f = np.asarray(final_obs, dtype=np.float32)
    near = near_timeouts(outcomes, f)
    if not near.any():
        return None
    from envs.vessel import OUTPUT_NAMES

    a = np.abs(np.asarray(policy(f[near])))
    return {name: float(v) for name, v in zip(OUTPUT_NAMES, np.median(a, axis=0))}


def main(argv: list[str] | None = None) -> int:
    from common.io import write_json
    from common.provenance import provenance

    from .policy import load_policy

    p = argparse.ArgumentParser(prog="python -m agents.outcome_rates", description=__doc__.split("\n")[0])
    p.add_argument("policy")
    p.add_argument("--episodes", type=int, default=1000)
    p.add_argument("--seed", type=int, default=100_000)
    p.add_argument("--env", default=None, help="env id (default: the policy file's)")
    p.add_argument("--batch", type=int, default=100)
    p.add_argument("--out", default=None, help="JSON file for the result")
    p.add_argument("--by-region", action="store_true",
                   help="also print outcome rates by start region (open water, behind each pier)")
    args = p.parse_args(argv)
    policy = load_policy(args.policy)
    env_id = args.env or policy.info["env_id"]
    cfg = policy.info.get("config", {}).get("env", {})
    kwargs, task = cfg.get("kwargs", {}), cfg.get("task", {})
    # Scored on the env as users get it: kwargs that only shaped training (start range, episode
    # length) are dropped; those that define the variant (current, wind, harbour...) are kept.
    kwargs = {k: v for k, v in kwargs.items() if k not in TRAINING_ONLY_KWARGS}
    starts = draw_starts(env_id, args.episodes, args.seed, kwargs, task)
    ev = Evaluator(env_id, starts, kwargs, task, batch=args.batch)
    res = ev.run(policy)
    ev.close()
    summary = {k: v for k, v in res.items() if k not in ("outcomes", "returns", "lengths", "final_observations")}
    print(json.dumps({"policy": args.policy, "env_id": env_id, "seed": args.seed, **summary}, indent=2))
    if args.by_region:
        harbour = {**cfg.get("kwargs", {}), **kwargs}.get("harbour", "trondheim")
        for row in region_table(starts, res["outcomes"], res["final_observations"], harbour):
            rates = " ".join(f"{o} {row[o]:.3f}" for o in OUTCOMES if o in row)
            print(f"{row['region']:40s} n={row['starts']:5d} {rates}")
            if "median_rest" in row:
                rest = row["median_rest"]
                acts = resting_actions(policy, res["outcomes"], res["final_observations"])
                print(f"{'  median rest (berth in body frame)':40s} x~ {rest['x_tilde_m']:.1f} m, y~ {rest['y_tilde_m']:.1f} m, "
                      f"|psi~| {rest['abs_psi_tilde_deg']:.1f} deg, U {rest['speed_m_s']:.2f} m/s")
                print(f"{'  median |action| there':40s} " + ", ".join(f"{k} {v:.2f}" for k, v in acts.items()))
    if args.out:
        write_json(args.out, {**provenance(), "policy": args.policy, "policy_frames": policy.info.get("frames"),
                              "env_id": env_id, "seed": args.seed, "starts_rule": "start k = reset(seed=seed+k)",
                              **res, "starts": starts.tolist()})
    return 0


if __name__ == "__main__":
    sys.exit(main())
