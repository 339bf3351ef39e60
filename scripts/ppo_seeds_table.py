"""The shipped PPO recipe over training seeds: one row per seed from the run directories that
``scripts/ppo_seeds.sh`` fills, plus the shipped file, scored on the 1000 test starts.

Usage: ``python scripts/ppo_seeds_table.py RUN_DIR ... [--keep results/ppo/seeds.json]
[--shipped-eval results/ppo/eval_1000.json] [--out results/ppo/seeds]``; a candidate recipe's
runs: ``... --candidate NAME --against results/ppo/seeds.json --out results/ppo/seeds_NAME``,
which adds the candidate − recipe differences seed by seed (the same seed, CPU kind and precision),
with a paired t-interval over the seeds.
Each RUN_DIR needs ``TRAINED`` (wall seconds), ``progress.csv``, ``selection.json``,
``provenance.json`` and ``eval_1000_policy.json`` / ``eval_1000_selected_policy.json``
(``agents.outcome_rates --out``). ``--keep``: the rows of an earlier table (runs made on other
machines, whose directories are gone) stay, before the new ones, each with its own CPU.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

# Run by path: the checkout's packages first, so that it works without an install too.
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

GOAL_DOCKED, GOAL_CRASHED = 0.95, 0.02


def _verdict(ev: dict) -> str:
    """PASS / FAIL / within noise on both goals, by ``bench.scores.verdict`` on the Wilson intervals."""
    from bench.scores import verdict

    v = (verdict(ev["success_ci"], GOAL_DOCKED, below=False), verdict(ev["crash_ci"], GOAL_CRASHED))
    if v == ("met", "met"):
        return "PASS"
    if "not met" in v:
        return "FAIL"
    # the interval spans a goal: not met, and not shown missed either
    point = ev["success_rate"] >= GOAL_DOCKED and ev["crash_rate"] <= GOAL_CRASHED
    return f"within noise (point {'meets' if point else 'misses'} it)"


def _cell(ev: dict) -> tuple[str, dict]:
    """(text, record) of one evaluation (``agents.outcome_rates`` JSON, with its Wilson intervals)."""
    docked, crashed = (ev["success_rate"], tuple(ev["success_ci"])), (ev["crash_rate"], tuple(ev["crash_ci"]))
    timeout = float(ev["timeout_rate"])
    pct = lambda r: f"{100 * r[0]:.1f} [{100 * r[1][0]:.1f}, {100 * r[1][1]:.1f}]"
    row = {"docked": docked[0], "docked_ci": docked[1], "crashed": crashed[0], "crashed_ci": crashed[1],
           "timeout": timeout, "verdict": _verdict(ev)}
    return f"{pct(docked)} / {pct(crashed)} / {100 * timeout:.1f}", row


def run_row(run: Path) -> dict:
    cfg = json.loads((run / "config.json").read_text())
    with open(run / "progress.csv") as fh:
        prog = list(csv.DictReader(fh))
    sel = json.loads((run / "selection.json").read_text())
    row = {"run": run.name, "seed": cfg["seed"], "frames": int(prog[-1]["frames"]),
           "train_wall_s": float(prog[-1]["wall_s"]), "invocation_wall_s": float((run / "TRAINED").read_text()),
           "bf16": ((cfg.get("resolved") or {}).get("optim.autocast_bf16") or {}).get("used"),
           "threads": cfg["optim"]["threads"],
           "cpu": json.loads((run / "provenance.json").read_text())["machine"]["cpu"],
           "git_revision": json.loads((run / "provenance.json").read_text())["git_revision"],
           "selected": Path(sel["selected"]).name,
           "command": json.loads((run / "provenance.json").read_text()).get("command")}
    for which in ("policy", "selected_policy"):
        ev = json.loads((run / f"eval_1000_{which}.json").read_text())
        row[f"{which}_frames"] = ev.get("policy_frames")
        row[f"{which}_text"], row[which] = _cell(ev)
    return row


def _overrides(commands: list[str]) -> list[str]:
    """The recipe overrides the runs' ``dockbench train`` commands share (what ``ppo_seeds.sh`` takes
    after ``--``): their key=value words but the seed and the script's own."""
    own = ("seed=", "logging.progress_bar=")
    sets = [[w for w in c.split() if "=" in w and not w.startswith("--") and not w.startswith(own)] for c in commands]
    if any(x != sets[0] for x in sets):
        raise ValueError(f"the runs were trained with different overrides: {sets}")
    return sets[0] if sets else []


def _kind(r: dict) -> tuple:
    """What makes two runs of one seed comparable: the learner's precision and the CPU's vector ISA."""
    return bool(r["bf16"]), "avx512f" in r["cpu"]["isa"]


def against_recipe(rows: list[dict], recipe_rows: list[dict]) -> tuple[str, list[dict]]:
    """Markdown and records of candidate − recipe, selected files on the test starts, for every seed
    both have run on the same kind of machine (``_kind``), with a paired t-interval over those seeds."""
    from common.stats import t_interval

    pairs = []
    for r in rows:
        same = [q for q in recipe_rows if q["seed"] == r["seed"] and _kind(q) == _kind(r)]
        if same:
            q = same[-1]
            pairs.append({"seed": r["seed"], "candidate": r["run"], "recipe": q["run"],
                          "docked_diff": r["selected_policy"]["docked"] - q["selected_policy"]["docked"],
                          "crashed_diff": r["selected_policy"]["crashed"] - q["selected_policy"]["crashed"],
                          "recipe_text": q["selected_policy_text"], "candidate_text": r["selected_policy_text"]})
    if not pairs:
        return "No seed of these runs has a recipe run on the same kind of machine to compare with.", pairs
    body = [[str(x["seed"]), x["recipe_text"], x["candidate_text"], f"{100 * x['docked_diff']:+.1f}",
             f"{100 * x['crashed_diff']:+.1f}"] for x in pairs]
    summary = []
    for key, label in (("docked_diff", "docked"), ("crashed_diff", "crashed")):
        m, lo, hi = t_interval([x[key] for x in pairs])
        summary.append(f"{label} {100 * m:+.1f} points" + ("" if lo is None else f" [{100 * lo:+.1f}, {100 * hi:+.1f}]"))
    from common.io import markdown_table

    md = "\n".join([
        "Candidate − recipe, seed by seed (selected files, the same 1000 test starts; a recipe run of the "
        "same seed with the same learner precision and vector ISA):", "",
        markdown_table(["seed", "recipe", "candidate", "docked (points)", "crashed (points)"], body), "",
        f"Mean over the {len(pairs)} seeds with a paired 95 % t-interval (seeds as the repeats): "
        + "; ".join(summary) + "."])
    return md, pairs


def main(argv: list[str] | None = None) -> int:
    from common.io import markdown_table, write_atomic, write_json
    from common.paths import committed, output
    from common.provenance import provenance

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("runs", nargs="*", type=Path)
    p.add_argument("--keep", type=Path, default=None, help="an earlier table's JSON whose rows stay")
    p.add_argument("--shipped-eval", type=Path, default=committed("results", "ppo", "eval_1000.json"))
    p.add_argument("--out", type=Path, default=output("results", "ppo", "seeds"))
    p.add_argument("--candidate", default=None, help="the runs are of this candidate recipe, not the shipped one")
    p.add_argument("--against", type=Path, default=None,
                   help="the recipe's seed table JSON to compare the candidate's runs with, seed by seed")
    args = p.parse_args(argv)
    if args.against is not None and args.candidate is None:
        p.error("--against compares a candidate recipe: give its --candidate NAME")
    kept = []
    if args.keep is not None:
        old = json.loads(args.keep.read_text())
        for r in old["runs"]:  # rows from before the CPU was recorded per run: the table's own
            kept.append({"cpu": old["provenance"]["machine"]["cpu"], **r})
    # One row per run: a run already in the kept table (the same directory name, revision,
    # CPU and wall time: the same training) is listed once, its newest reading kept.
    by_run: dict[tuple, dict] = {}
    for r in kept + [run_row(r) for r in args.runs]:
        key = (r["run"], r.get("git_revision"), r["cpu"].get("model"), r.get("train_wall_s"))
        by_run.pop(key, None)
        by_run[key] = r
    rows = list(by_run.values())
    if not rows:
        p.error("give run directories or --keep")
    shipped = json.loads(args.shipped_eval.read_text())
    ship_text, ship_row = _cell(shipped)
    prov = provenance(["python", "scripts/ppo_seeds_table.py", *(argv if argv is not None else sys.argv[1:])])
    cpu = prov["machine"]["cpu"]
    body = [[f"shipped (seed 43, {shipped.get('policy_frames', 0) / 1e6:.2f} M)", "—", "—", "—", "—", ship_text,
             ship_row["verdict"]]]
    for r in rows:
        c = r["cpu"]
        body.append([f"`{r['run']}` (seed {r['seed']})",
                     f"{c['model']}, {'AVX-512' if 'avx512f' in c['isa'] else 'AVX2' if 'avx2' in c['isa'] else 'SSE'}; "
                     f"bf16 {'on' if r['bf16'] else 'off'}, {r['threads']} learner threads",
                     f"{r['train_wall_s'] / 60:.1f} min, {r['frames'] / 1e6:.2f} M",
                     f"{r['policy_text']} ({r['policy']['verdict']})",
                     f"`{r['selected']}` ({(r['selected_policy_frames'] or 0) / 1e6:.2f} M)",
                     r["selected_policy_text"], r["selected_policy"]["verdict"]])
    commands = list(dict.fromkeys(r.get("command", "") for r in rows if r.get("command")))
    if args.candidate is not None:
        title = f"A candidate PPO recipe over training seeds: {args.candidate}"
        lead = (f"The candidate `{args.candidate}`: `dockbench train` with the overrides in its runs' commands "
                f"({'; '.join(f'`{c}`' for c in commands)}), one seed at a time, ")
    else:
        title = "The shipped PPO recipe over training seeds"
        lead = "Plain `dockbench train seed=S` (the defaults are the shipped recipe), one seed at a time, "
    comparison, pairs = "", []
    if args.against is not None:
        comparison, pairs = against_recipe(rows, json.loads(args.against.read_text())["runs"])
    regen = (f"bash scripts/ppo_seeds.sh {' '.join(dict.fromkeys(str(r['seed']) for r in rows))}" if args.candidate is None
             else f"bash scripts/ppo_seeds.sh --name {args.candidate} "
                  f"{' '.join(dict.fromkeys(str(r['seed']) for r in rows))} -- {' '.join(_overrides(commands))}")
    md = "\n".join([
        f"# {title}", "",
        lead +
        "each with the machine to itself; the CPU and the learner's precision of each run beside it "
        "(`optim.autocast_bf16=auto` turns bf16 on only where the CPU runs it natively, so a seed "
        "trains other bits on another CPU). The file to ship is chosen by "
        "`agents.select` on 300 selection starts (seed 50000); every file is scored on the 1000 test "
        "starts (seed 100000): docked / crashed / timeout in %, with 95 % Wilson intervals. Goal: "
        "≥ 95 % docked and ≤ 2 % crashed, PASS only when the whole interval meets it. Wall time is "
        "the run's own clock (`progress.csv`): other jobs on the same cores slow it.", "",
        markdown_table(["run", "CPU, learner", "training (wall, frames)", "final file", "selected file", "selected: on the test starts",
                        "selected: goal"], body), "",
        *([comparison, ""] if comparison else []),
        f"Regenerate: `{regen}` on each "
        f"row's CPU, then `{prov['command']}` (git {prov['git_revision']}, {prov['date_utc']}; "
        f"table made on {cpu['model']}). The runs' own revisions: "
        + ", ".join(f"{r['run']} {r.get('git_revision', '')[:12] or 'not recorded'}" for r in rows) + ".", ""])
    write_json(args.out.with_suffix(".json"), {"provenance": prov, "shipped": ship_row, "runs": rows,
                                               **({"candidate": args.candidate} if args.candidate else {}),
                                               **({"against_recipe": pairs} if args.against is not None else {})})
    write_atomic(args.out.with_suffix(".md"), md)
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
