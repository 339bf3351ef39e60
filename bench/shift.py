"""``dockbench shift``: how faithful a surrogate stays when the task changes under it.

A tree distilled in one setting (calm water, say) runs beside its policy on every variant's
fixed starts, both ways (the policy drives with the tree beside, the tree drives with the
policy beside, as in Table I). For each tree and variant it reports, with intervals:

* **fidelity**: the largest per-output MAE on the policy's trajectories, % of range (95 %
  bootstrap over episodes), steps < ``--cut``;
* **the crash and docking gaps**, tree − policy on the same starts (Newcombe's paired interval);
* **the monitor's alarm** on the tree's own trajectories (|tree − policy| beyond the
  monitor's default threshold, 10 % of an output's range, on any output, ``bench.monitor``):
  how often it fires (share of steps, and of steps in episodes the tree docks: the false
  alarms), and whether it fires before the crashes the tree causes: of the starts the policy
  docks and the tree crashes from, the share with an alarm in the ``--warn`` steps before the
  crash, and the median lead time from the first alarm of that window to the crash.

Results go to ``--out`` (``shift.md``, ``shift.json``, ``shift.png``: fidelity and crash gap
against level), each (tree, variant) cell cached as ``cells/<tree>__<env_id>.json`` so a run
resumes.

    dockbench shift --policy agents/trained/policy.pt --tree calm=results/benchmark/tree.json \\
        --out results/matrix/shift [--levels easy,medium,hard] [--n 300]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from bench import rollouts
from bench import scores as scores_lib
from bench import starts as starts_lib
from bench.monitor import DEFAULT_THRESHOLD
from bench.suite import cached_cell, file_digest, parse_named, variants
from common.io import markdown_table, write_atomic, write_json
from common.provenance import provenance

LEVEL_ORDER = ("easy", "medium", "hard", "held out")


def alarm_stats(ro_tree, warn: int, threshold=None, ro_policy=None) -> dict:
    """The monitor's alarm on a tree-driven run (policy beside): rates and warning before crashes.

    ``threshold``: (5,) physical units (default the monitor's). ``ro_policy``: the policy-driven
    run from the same starts; with it, only the crashes the tree causes (the policy docks
    from that start) count as the ones to warn of, else every tree crash does."""
    thr = DEFAULT_THRESHOLD["physical"] if threshold is None else np.asarray(threshold, dtype=np.float64)
    if ro_tree.meta.get("drive") != "tree" or ro_tree.beside is None:
        raise ValueError("alarm_stats needs the tree-driven run with the policy beside it")
    dev = scores_lib.physical(np.clip(ro_tree.actions, -1, 1)) - scores_lib.physical(np.clip(ro_tree.beside, -1, 1))
    alarm = np.any(np.abs(dev) > thr, axis=1)
    names = ro_tree.outcome_names()
    crashed = names == "crashed"
    if ro_policy is not None:
        if not np.array_equal(ro_policy.starts, ro_tree.starts):
            raise ValueError("the two runs must use the same starts, in the same order")
        crashed &= ro_policy.outcome_names() == "docked"
    ep = ro_tree.episode_of_row
    docked_rows = np.isin(ep, np.flatnonzero(names == "docked"))
    warned, leads = [], []
    for e in np.flatnonzero(crashed):
        lo, hi = ro_tree.offsets[e], ro_tree.offsets[e + 1]  # the episode's rows; the crash follows the last
        window = alarm[max(lo, hi - warn):hi]
        warned.append(bool(window.any()))
        if window.any():
            leads.append(int(len(window) - np.argmax(window)))  # steps from the first alarm in it to the crash
    return {"steps": int(len(alarm)), "alarm_rate": float(alarm.mean()) if len(alarm) else None,
            "false_alarm_rate": float(alarm[docked_rows].mean()) if docked_rows.any() else None,
            "crashes_to_warn": int(crashed.sum()), "warned": int(sum(warned)),
            "warned_rate": float(np.mean(warned)) if warned else None,
            "median_lead_steps": float(np.median(leads)) if leads else None, "warn_window_steps": int(warn),
            "threshold_physical": [float(t) for t in thr]}


def _cell(out: Path, policy_spec: str, name: str, tree_spec: str, env_id: str, args) -> dict:
    sset = starts_lib.load(env_id)
    starts = sset.starts if args.n is None else sset.starts[: args.n]

    def compute() -> dict:
        from bench.controllers import tree_controller

        policy, _ = rollouts.load_teacher(policy_spec, env_id)
        tree = tree_controller(tree_spec, None, env_id)
        ro_p, ro_t = rollouts.policy_and_tree(policy, tree, starts, env_id, batch=args.batch,
                                              env_kwargs=sset.env_kwargs, workers=args.workers)
        sc = scores_lib.score(ro_p, ro_t, cut=args.cut)
        fid = sc["policy_trajectories"]
        return {"env_id": env_id, "tree": name,
                "max_mae_pct": fid["max_mae_pct"], "max_mae_pct_ci": fid.get("max_mae_pct_ci"),
                "policy": sc["policy"], "tree_rates": sc["tree"],
                "crash_gap_points": sc["crash_gap_points"], "crash_gap_ci_points": sc["crash_gap_ci_points"],
                "dock_gap_points": sc["dock_gap_points"], "dock_gap_ci_points": sc["dock_gap_ci_points"],
                "alarm": alarm_stats(ro_t, args.warn, ro_policy=ro_p)}

    key = {"policy": policy_spec, "policy_sha256": file_digest(policy_spec), "tree": tree_spec,
           "tree_sha256": file_digest(tree_spec), "starts_sha256": sset.sha256, "n": len(starts), "cut": args.cut,
           "warn": args.warn}
    return cached_cell(out / "cells" / f"{name}__{env_id}.json", key, compute)


def _fmt(v, ci, fmt="{:.2f}"):
    """``v`` (and ``[lo, hi]``) in ``fmt``; "n/a" for None."""
    if v is None:
        return "n/a"
    return fmt.format(v) if ci is None else f"{fmt.format(v)} [{fmt.format(ci[0])}, {fmt.format(ci[1])}]"


def summary_md(rows: list[dict], trees: list[str], prov: dict, args) -> str:
    head = ["level", "env id", "tree", "max MAE % of range", "crash gap, points", "docking gap, points",
            "alarm, % of steps", "false alarm, %", "tree-caused crashes warned"]
    table = []
    for r in rows:
        for name in trees:
            c = r["cells"][name]
            a = c["alarm"]
            warned = "none to warn of" if not a["crashes_to_warn"] else \
                (f"{a['warned']} of {a['crashes_to_warn']}"
                 + (f", lead {a['median_lead_steps']:.0f} steps" if a["median_lead_steps"] is not None else ""))
            table.append([r["level"], f"`{r['env_id']}`", name, _fmt(c["max_mae_pct"], c["max_mae_pct_ci"]),
                          _fmt(c["crash_gap_points"], c["crash_gap_ci_points"], "{:+.1f}"),
                          _fmt(c["dock_gap_points"], c["dock_gap_ci_points"], "{:+.1f}"),
                          _fmt(None if a["alarm_rate"] is None else 100 * a["alarm_rate"], None, "{:.1f}"),
                          _fmt(None if a["false_alarm_rate"] is None else 100 * a["false_alarm_rate"], None, "{:.1f}"),
                          warned])
    by_level = []
    for name in trees:
        for lv in LEVEL_ORDER:
            cells = [r["cells"][name] for r in rows if r["level"] == lv]
            if not cells:
                continue
            mae = np.mean([c["max_mae_pct"] for c in cells])
            gap = np.mean([c["crash_gap_points"] for c in cells])
            alarm = np.mean([c["alarm"]["alarm_rate"] for c in cells])
            n_w = sum(c["alarm"]["crashes_to_warn"] for c in cells)
            w = sum(c["alarm"]["warned"] for c in cells)
            by_level.append([name, lv, f"{mae:.2f}", f"{gap:+.1f}", f"{100 * alarm:.1f}",
                             f"{w} of {n_w}" if n_w else "none to warn of"])
    step_s = 0.25  # the env's control step (frame_skip 5 x 0.05 s)
    return (f"# Surrogates under distribution shift: {', '.join(trees)}\n\n"
            + markdown_table(["tree", "level", "mean max MAE %", "mean crash gap, points", "mean alarm, % of steps",
                              "tree-caused crashes warned"], by_level)
            + "\n\n## Every variant\n\n" + markdown_table(head, table)
            + f"\n\nFidelity: on the policy-driven trajectories, steps < {args.cut}, the largest of the five "
              f"outputs' MAE, 95 % bootstrap over episodes. Gaps: tree − policy on the same starts, Newcombe's "
              f"95 % paired interval. Alarm: |tree − policy| > 10 % of an output's range on any output, on the "
              f"tree-driven trajectories; a tree-caused crash (the policy docks from that start) counts as "
              f"warned when the alarm fired in its last {args.warn} steps ({args.warn * step_s:.0f} s); the lead "
              f"is from the first alarm in that window to the crash.\n"
            + f"\nRegenerate: `{prov['command']}` (git {prov['git_revision']}, CPU "
              f"{prov['machine']['cpu'].get('model')}, {prov['date_utc']}).\n")


def plot(out: Path, rows: list[dict], trees: list[str]) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    levels = [lv for lv in LEVEL_ORDER if any(r["level"] == lv for r in rows)]
    for k, name in enumerate(trees):
        for ax, key, ci_key in ((axes[0], "max_mae_pct", "max_mae_pct_ci"),
                                (axes[1], "crash_gap_points", "crash_gap_ci_points")):
            xs, ys, lo, hi = [], [], [], []
            for j, r in enumerate(rows):
                c = r["cells"][name]
                # trees side by side within a level, the level's variants spread a little
                x = levels.index(r["level"]) + (k - (len(trees) - 1) / 2) * 0.2 + 0.03 * (j % 5 - 2)
                xs.append(x)
                ys.append(c[key])
                ci = c[ci_key] or [c[key], c[key]]
                lo.append(c[key] - ci[0])
                hi.append(ci[1] - c[key])
            ax.errorbar(xs, ys, yerr=[lo, hi], fmt="o", capsize=3, label=name)
    for ax, title in ((axes[0], "fidelity: max MAE, % of range"), (axes[1], "crash gap, tree − policy (points)")):
        ax.set_xticks(range(len(levels)), levels)
        ax.set_title(title)
        ax.grid(alpha=0.3)
    axes[1].axhline(0, color="k", lw=0.8)
    axes[0].legend()
    fig.tight_layout()
    path = out / "shift.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="dockbench shift", description=__doc__.split("\n\n")[0])
    p.add_argument("--policy", required=True, help="the teacher (as for dockbench evaluate --policy)")
    p.add_argument("--tree", action="append", required=True, metavar="NAME=TREE",
                   help="a surrogate to score (repeat): a tree file or MODULE:ATTR")
    p.add_argument("--levels", default="easy,medium,hard")
    p.add_argument("--n", type=int, default=None, help="only the first N starts of each set (default all)")
    p.add_argument("--cut", type=int, default=800, help="fidelity on steps < CUT (paper: 800)")
    p.add_argument("--warn", type=int, default=40, help="steps before a crash in which an alarm warns of it")
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    try:
        trees = parse_named(args.tree)
        todo = variants([s for s in args.levels.split(",") if s])
        for name, v, lo in (("--n", args.n, 1), ("--cut", args.cut, 1), ("--warn", args.warn, 1)):
            if v is not None and (int(v) != v or v < lo):
                raise ValueError(f"{name} must be an integer >= {lo}, got {v}")
        from bench.controllers import tree_controller

        rollouts.load_teacher(args.policy, "AsvDocking-v0")  # refused before any run
        for _, spec in trees:
            tree_controller(spec, None, "AsvDocking-v0")
    except Exception as exc:  # noqa: BLE001 - one line naming the problem, nothing written
        print(f"dockbench shift: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out)
    rows = []
    for level, env_id in todo:
        cells = {name: _cell(out, args.policy, name, spec, env_id, args) for name, spec in trees}
        rows.append({"level": level, "env_id": env_id, "cells": cells})
        print(f"{env_id}: " + ", ".join(f"{n} MAE {c['max_mae_pct']:.2f} % gap {c['crash_gap_points']:+.1f}"
                                        for n, c in cells.items()), flush=True)
    cmd = ["dockbench", "shift", *(argv if argv is not None else sys.argv[1:])]
    prov = provenance(cmd, policy=args.policy, trees=dict(trees))
    names = [n for n, _ in trees]
    write_json(out / "shift.json", {"provenance": prov, "rows": [
        {"level": r["level"], "env_id": r["env_id"], **{n: {k: v for k, v in r["cells"][n].items() if k != "key"}
                                                        for n in names}} for r in rows]})
    write_atomic(out / "shift.md", summary_md(rows, names, prov, args))
    plot(out, rows, names)
    print((out / "shift.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
