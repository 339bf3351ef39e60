"""Where a tree's timeouts end: the starts on which the tree runs out of time and the policy
docks, each with its final distance to the berth, speed and heading error, and the leaves that
held the vessel over its last 200 steps (and each such leaf's box as a rule).

Usage: ``python scripts/tree_timeouts.py TREE.json ... [--policy agents/trained/policy.pt]
[--starts results/starts/AsvDocking-v0.json] [--out FILE.json]``. Prints one summary line per
tree and writes every episode's row, with the command, revision and CPU, to ``--out``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

# Run by path: the checkout's packages first, so that it works without an install too.
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

LAST = 200  # steps before the time limit whose leaves are listed


def leaf_rule(tree, x) -> str:
    """The box of the leaf that state x falls in: the tests on its path, 'feature <= t and …'."""
    from envs.episodes import OBS_NAMES

    return " and ".join(f"{OBS_NAMES[r.feature]} {r.op} {r.threshold:.4g}" for r in tree.decision_rules(x)) or "the root"


def timeouts(tree, ro, ro_policy) -> list[dict]:
    import numpy as np

    names, policy = ro.outcome_names(), ro_policy.outcome_names()
    rows = []
    for e in np.flatnonzero((names == "timeout") & (policy == "docked")):
        lo, hi = int(ro.offsets[e]), int(ro.offsets[e + 1])
        f = ro.final_obs[e].astype(np.float64)
        last = np.ascontiguousarray(ro.obs[max(lo, hi - LAST):hi], dtype=np.float64)
        rows.append({"start": int(e), "distance_m": round(float(np.hypot(f[0], f[1])), 2),
                     "speed_m_s": round(float(np.hypot(f[3], f[4])), 3),
                     "heading_error_deg": round(float(np.degrees(f[2])), 1), "d_o_m": round(float(f[7]), 2),
                     "last_leaves": sorted(set(tree.apply(last).tolist()))})
    return rows


def main(argv: list[str] | None = None) -> int:
    import numpy as np

    from agents.policy import load_policy
    from bench import rollouts
    from bench import starts as start_sets
    from common.io import write_json
    from common.provenance import provenance
    from lmt import load

    p = argparse.ArgumentParser(prog="python scripts/tree_timeouts.py", description=__doc__.split("\n")[0])
    p.add_argument("trees", nargs="+", type=Path)
    p.add_argument("--policy", default="agents/trained/policy.pt")
    p.add_argument("--starts", default="results/starts/AsvDocking-v0.json")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args(argv)
    start_set = start_sets.load(args.starts)
    env_id = start_set.env_id
    ro_p = rollouts.run(env_id, start_set, load_policy(args.policy), drive_name="policy", workers=args.workers,
                        env_kwargs=start_set.env_kwargs)
    report = {"provenance": provenance(["python", "scripts/tree_timeouts.py", *(sys.argv[1:] if argv is None else argv)]),
              "policy": args.policy, "starts": args.starts, "last_steps": LAST, "trees": {}}
    for path in args.trees:
        tree = load(path)
        ro = rollouts.run(env_id, start_set, rollouts.TreeController(tree), drive_name="tree", workers=args.workers,
                          env_kwargs=start_set.env_kwargs)
        rows = timeouts(tree, ro, ro_p)
        leaves = sorted({leaf for r in rows for leaf in r["last_leaves"]})
        held = {leaf: sum(leaf in r["last_leaves"] for r in rows) for leaf in leaves}
        dist = np.array([r["distance_m"] for r in rows])
        # How fast each driver moves inside those leaves' boxes, over all its states there.
        speed, state_in = {}, {}
        for who, r in (("tree", ro), ("policy", ro_p)):
            x = np.ascontiguousarray(r.obs, dtype=np.float64)
            inside, v = tree.apply(x), np.hypot(x[:, 3], x[:, 4])
            speed[who] = {str(leaf): round(float(np.median(v[inside == leaf])), 3) if np.any(inside == leaf) else None
                          for leaf in leaves}
            if who == "tree":  # a state of each held leaf (the timeouts put the tree in every one)
                state_in = {leaf: x[np.flatnonzero(inside == leaf)[0]] for leaf in leaves}
        report["trees"][str(path)] = {"outcomes": {k: int(np.sum(ro.outcome_names() == k)) for k in
                                                   ("docked", "crashed", "timeout")},
                                      "timeouts_where_the_policy_docks": rows, "leaves_held": held,
                                      "leaf_rules": {str(leaf): leaf_rule(tree, state_in[leaf]) for leaf in leaves},
                                      "median_speed_in_leaf_m_s": speed}
        if len(rows):
            top = max(held, key=held.get)
            print(f"{path}: {len(rows)} timeouts where the policy docks; final distance median {np.median(dist):.0f} m "
                  f"({dist.min():.0f}-{dist.max():.0f} m), {int(np.sum(dist <= 10))} within 10 m; speed median "
                  f"{np.median([r['speed_m_s'] for r in rows]):.2f} m/s; leaf {top} in the last {LAST} steps of "
                  f"{held[top]}: {leaf_rule(tree, state_in[top])}; median speed there: tree {speed['tree'][str(top)]} m/s, "
                  f"policy {speed['policy'][str(top)]} m/s")
        else:
            print(f"{path}: no timeouts where the policy docks")
    if args.out is not None:
        write_json(args.out, report)
    rollouts.shutdown_pool()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
