"""``dockbench suite``: controllers on every registered variant, from the fixed start sets.

One table per suite: for each variant (grouped by level, the held-out ones marked) and
each controller, the docked / crashed / timeout rates with their 95 % Wilson intervals,
the goal of the variant's level and whether the whole interval meets it. With two
controllers, their paired differences on the same starts (Newcombe's interval, exact
McNemar p) say where one is better beyond noise.

Each (controller, variant) cell is written as ``cells/<name>__<env_id>.json`` when it is
done (atomically), so an interrupted suite resumes where it stopped; a cell whose start
set or controller file has changed is run again.

    dockbench suite --policy calm=agents/trained/policy.pt --policy general=runs/g/policy.pt \\
        --out results/suite [--levels easy,medium,hard] [--n 1000]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path

import numpy as np

from bench import rollouts
from bench import scores as scores_lib
from bench import starts as starts_lib
from common.io import markdown_table, write_atomic, write_json
from common.provenance import provenance

#: goals of a policy at each level (docked at least, crashed at most; None: no goal)
GOALS = {"easy": (0.95, 0.02), "medium": (0.95, 0.02), "hard": (0.90, None), "held out": (0.80, None)}


def parse_named(items: list[str]) -> list[tuple[str, str]]:
    """``NAME=SPEC`` items (or a bare SPEC, named after its file's stem) → (name, spec) pairs."""
    out = []
    for item in items:
        name, sep, spec = item.partition("=")
        if not sep:
            name, spec = Path(item).stem, item
        if not name.isidentifier():
            raise ValueError(f"NAME=SPEC: NAME must be a word (letters, digits, _), got {name!r}")
        out.append((name, spec))
    names = [n for n, _ in out]
    if len(set(names)) != len(names):
        raise ValueError(f"the names must differ, got {names}")
    return out


def variants(levels: list[str]) -> list[tuple[str, str]]:
    """(level, env_id) of every registered id in ``levels``, the held-out ids labelled "held out"."""
    import envs

    out = []
    for lv in levels:
        if lv not in envs.LEVELS:
            raise ValueError(f"unknown level {lv!r}; levels: {sorted(envs.LEVELS)}")
        out += [("held out" if i in envs.HELD_OUT else lv, i) for i in envs.LEVELS[lv]]
    return out


def file_digest(spec: str) -> str | None:
    """The first 16 hex digits of a file's SHA-256 (None when the spec is not a file)."""
    p = Path(spec)
    return hashlib.sha256(p.read_bytes()).hexdigest()[:16] if p.is_file() else None


def cached_cell(path: Path, key: dict, compute) -> dict:
    """The cell stored at ``path`` if it was computed for ``key`` (same controllers, files and
    starts), else ``compute()`` with ``key`` added, written atomically."""
    if path.is_file():
        cached = json.loads(path.read_text())
        if cached.get("key") == key:
            return cached
    cell = {"key": key, **compute()}
    write_json(path, cell)
    return cell


def _cell(out: Path, name: str, spec: str, env_id: str, n: int | None, batch: int, workers: int) -> dict:
    """One controller on one variant's start set."""
    sset = starts_lib.load(env_id)
    starts = sset.starts if n is None else sset.starts[:n]

    def compute() -> dict:
        policy, _ = rollouts.load_teacher(spec, env_id)
        ro = rollouts.run(env_id, starts, policy, batch=batch, env_kwargs=sset.env_kwargs, drive_name="policy",
                          workers=workers)
        return {"env_id": env_id, "policy": name, "rates": scores_lib.outcome_rates(ro),
                "outcomes": ro.outcome_names().tolist(), "wall_s": ro.meta["wall_s"]}

    key = {"spec": spec, "spec_sha256": file_digest(spec), "starts_sha256": sset.sha256, "n": len(starts)}
    return cached_cell(out / "cells" / f"{name}__{env_id}.json", key, compute)


def verdict(rates: dict, level: str) -> str:
    """"met" when the whole interval meets the level's goal, "not met" when one misses it
    entirely, else "within noise"."""
    docked_goal, crash_goal = GOALS[level]
    parts = [scores_lib.verdict(rates["docked_ci"], docked_goal, below=False)]
    if crash_goal is not None:
        parts.append(scores_lib.verdict(rates["crashed_ci"], crash_goal, below=True))
    if all(p == "met" for p in parts):
        return "met"
    return "not met" if "not met" in parts else "within noise"


def summary_md(rows: list[dict], names: list[str], prov: dict) -> str:
    from common import stats

    head = ["level", "env id"]
    for name in names:
        head += [f"{name} docked", f"{name} crashed", f"{name} goal"]
    table = []
    for r in rows:
        line = [r["level"], f"`{r['env_id']}`"]
        for name in names:
            rt = r["cells"][name]["rates"]
            line += [scores_lib.pct(rt["docked_rate"], rt["docked_ci"]),
                     scores_lib.pct(rt["crashed_rate"], rt["crashed_ci"]), verdict(rt, r["level"])]
        table.append(line)
    goals = "; ".join(f"{lv}: docked ≥ {d:.0%}" + ("" if c is None else f", crashed ≤ {c:.0%}")
                      for lv, (d, c) in GOALS.items())
    md = (f"# The suite: {', '.join(names)} on every variant\n\n" + markdown_table(head, table)
          + f"\n\nRates on each variant's fixed start set, with their 95 % Wilson interval in brackets. "
            f"Goals: {goals}. met: the whole interval meets the goal; not met: an interval misses it entirely.\n")
    if len(names) == 2:
        a, b = names
        ptable = []
        for r in rows:
            cmp = stats.compare_outcomes(np.array(r["cells"][a]["outcomes"]), np.array(r["cells"][b]["outcomes"]))
            fmt = lambda d: f"{100 * d['diff']:+.1f} [{100 * d['ci'][0]:+.1f}, {100 * d['ci'][1]:+.1f}] (p {d['p_mcnemar']:.2g})"  # noqa: E731
            ptable.append([r["level"], f"`{r['env_id']}`", fmt(cmp["docked"]), fmt(cmp["crashed"])])
        md += (f"\n## {a} − {b}, paired on the same starts\n\n"
               + markdown_table(["level", "env id", "docked, points", "crashed, points"], ptable)
               + "\n\nNewcombe's 95 % interval of the paired difference, exact McNemar p-value.\n")
    md += (f"\nRegenerate: `{prov['command']}` (git {prov['git_revision']}, CPU {prov['machine']['cpu'].get('model')}, "
           f"{prov['date_utc']}). The outcomes are exact: the same on any batch size and worker count.\n")
    return md


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="dockbench suite", description=__doc__.split("\n\n")[0])
    p.add_argument("--policy", action="append", required=True, metavar="NAME=SPEC",
                   help="a controller to score (repeat; SPEC as for dockbench evaluate --policy)")
    p.add_argument("--levels", default="easy,medium,hard", help="levels whose ids to run (default all)")
    p.add_argument("--n", type=int, default=None, help="only the first N starts of each set (default all)")
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", required=True, help="directory for suite.md / suite.json and the cells")
    args = p.parse_args(argv)
    try:
        policies = parse_named(args.policy)
        todo = variants([s for s in args.levels.split(",") if s])
        if args.n is not None and args.n < 1:
            raise ValueError(f"--n must be >= 1, got {args.n}")
        for _, spec in policies:  # refused before any run
            rollouts.load_teacher(spec, "AsvDocking-v0")
    except Exception as exc:  # noqa: BLE001 - one line naming the problem, nothing written
        print(f"dockbench suite: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out)
    rows = []
    for level, env_id in todo:
        cells = {name: _cell(out, name, spec, env_id, args.n, args.batch, args.workers) for name, spec in policies}
        rows.append({"level": level, "env_id": env_id, "cells": cells})
        print(f"{env_id}: " + ", ".join(f"{n} {100 * c['rates']['docked_rate']:.1f}/{100 * c['rates']['crashed_rate']:.1f}"
                                        for n, c in cells.items()), flush=True)
    cmd = ["dockbench", "suite", *(argv if argv is not None else sys.argv[1:])]
    prov = provenance(cmd, policies=dict(policies))
    names = [n for n, _ in policies]
    write_json(out / "suite.json", {"provenance": prov, "goals": GOALS,
                                    "rows": [{"level": r["level"], "env_id": r["env_id"],
                                              **{n: r["cells"][n]["rates"] for n in names}} for r in rows]})
    write_atomic(out / "suite.md", summary_md(rows, names, prov))
    print((out / "suite.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
