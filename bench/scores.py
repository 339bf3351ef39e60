"""Scores of a tree against the policy, as in the paper's Table I and §IV.

Fidelity: the error e = tree − policy per output in physical units (f1, f2, f3 in kN,
α1, α2 in deg: ``envs.vessel.action_to_command`` of both controllers' normalised,
clipped actions on the same observation). Per output: MAE = mean |e|, std = the
standard deviation of e (the paper's "error standard deviation"), RMSE, and MAE and
std in % of the output's range (÷ (upper − lower): 170 kN, 170 kN, 100 kN, 180°, 180°;
the paper: 15.84 kN ÷ 170 kN = 9.3 %). Rows are the steps t < ``cut`` (paper: 800,
"to prevent the repeating states after berthing to skew the evaluation").

* ``policy_trajectories``: where the policy drives (the tree rides beside), the
  paper's Table I;
* ``tree_trajectories``: where the tree drives and the policy labels each state it
  visits (what matters when the tree is used as the controller).

Outcomes: docked / crashed / timeout rates for both drivers on the same starts and
the paired 3 × 3 table (policy outcome × tree outcome, counts), e.g. "policy docks,
tree crashes". Tables list outputs in the paper's order f1, f2, α1, α2, f3 (the
action vector is [f1, f2, f3, α1, α2]).

Intervals (``common.stats``, all 95 %): each rate has its Wilson interval
(``<outcome>_ci``); the tree − policy crash and docking gaps, measured on the same
starts, have Newcombe's paired interval and the exact McNemar p-value; each MAE has an
interval from a bootstrap over episodes (``mae_ci``, ``mae_pct_ci``, ``max_mae_pct_ci``:
states of one episode are correlated, so whole episodes are resampled). A goal is
reported as met only when the whole interval meets it, as missed only when the whole
interval misses it, and otherwise as "within noise".
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

#: Paper order of Table I's rows (indices into the action vector [f1, f2, f3, α1, α2]).
PAPER_ORDER = (0, 1, 3, 4, 2)
OUTPUTS = ("f1", "f2", "f3", "alpha1", "alpha2")
LABELS = {"f1": "f1 (kN)", "f2": "f2 (kN)", "f3": "f3 (kN)", "alpha1": "α1 (deg)", "alpha2": "α2 (deg)"}
#: The paper's Table I (681 leaves): MAE, error std, in kN / deg.
PAPER_TABLE_I = {"f1": (15.84, 25.6), "f2": (14.23, 21.7), "alpha1": (16.61, 23.49), "alpha2": (13.75, 20.62),
                 "f3": (9.08, 15.9)}
OUTCOMES = ("docked", "crashed", "timeout")
DEFAULT_CUT = 800
#: Episode-bootstrap resamples and seed for the MAE intervals (fixed: a rescoring gives the same interval).
N_BOOT, BOOT_SEED = 2000, 0
#: The benchmark's goal on the crash gap, tree − policy, points (the paper's gap is ≈ +3).
CRASH_GAP_GOAL = 1.0


def ranges() -> np.ndarray:
    """(5,) upper − lower of each output in report units (kN, deg), action order."""
    from envs import vessel

    return vessel.OUTPUT_HIGH - vessel.OUTPUT_LOW


def physical(actions: np.ndarray) -> np.ndarray:
    """Normalised actions (…, 5) → [f1, f2, f3 (kN), α1, α2 (deg)]."""
    from envs import vessel

    return vessel.action_to_command(np.asarray(actions, dtype=np.float64)) * vessel.OUTPUT_SCALE


def fidelity(teacher: np.ndarray, student: np.ndarray, episode: np.ndarray | None = None) -> dict:
    """Per-output error statistics of ``student`` − ``teacher`` (normalised actions (n, 5)).

    With ``episode`` (n,), the episode of each row, each output also gets ``mae_ci`` and
    ``mae_pct_ci`` ([lo, hi], 95 % episode bootstrap, ``common.stats.episode_bootstrap``)
    and the whole ``max_mae_pct_ci`` (the max over outputs, resampled jointly).
    """
    from common import stats

    teacher, student = np.asarray(teacher), np.asarray(student)
    if teacher.shape != student.shape or teacher.ndim != 2 or teacher.shape[1] != 5:
        raise ValueError(f"teacher and student must be (n, 5) action arrays of one shape, got "
                         f"{teacher.shape} and {student.shape}")
    if episode is not None and np.shape(episode) != (len(teacher),):
        raise ValueError(f"episode must give one episode id per row ({len(teacher)},), got {np.shape(episode)}")
    n = len(teacher)
    out = {"n": int(n)}
    if n == 0:
        for name in OUTPUTS:
            out[name] = {k: None for k in ("mae", "std", "rmse", "mae_pct", "std_pct")}
            if episode is not None:
                out[name].update(mae_ci=None, mae_pct_ci=None)
        out["max_mae_pct"] = None
        if episode is not None:
            out["max_mae_pct_ci"] = None
        return out
    e = physical(student) - physical(teacher)
    rng = ranges()
    mae, std, rmse = np.abs(e).mean(0), e.std(0), np.sqrt((e**2).mean(0))
    for j, name in enumerate(OUTPUTS):
        out[name] = {"mae": float(mae[j]), "std": float(std[j]), "rmse": float(rmse[j]),
                     "mae_pct": float(100 * mae[j] / rng[j]), "std_pct": float(100 * std[j] / rng[j])}
    out["max_mae_pct"] = float(max(out[name]["mae_pct"] for name in OUTPUTS))
    if episode is not None:
        b = stats.episode_bootstrap(np.abs(e), episode, n_boot=N_BOOT, seed=BOOT_SEED, scale=rng / 100.0)
        for j, name in enumerate(OUTPUTS):
            out[name]["mae_ci"] = [float(b["lo"][j]), float(b["hi"][j])]
            out[name]["mae_pct_ci"] = [float(100 * b["lo"][j] / rng[j]), float(100 * b["hi"][j] / rng[j])]
        out["max_mae_pct_ci"] = [b["max_lo"], b["max_hi"]]
        out["mae_ci_method"] = f"95 % percentile bootstrap over {b['n_episodes']} episodes, {N_BOOT} resamples"
    return out


def _roles(ro, teacher_name: str = "policy"):
    """(teacher actions, student actions) of a run, whichever drove."""
    if ro.beside is None:
        raise ValueError("these rollouts have no second controller beside the driver: nothing to compare")
    if ro.meta.get("drive") == teacher_name:
        return ro.actions, ro.beside
    if ro.meta.get("beside") == teacher_name:
        return ro.beside, ro.actions
    raise ValueError(f"neither the driver nor the controller beside it is named {teacher_name!r} "
                     f"(drive={ro.meta.get('drive')!r}, beside={ro.meta.get('beside')!r})")


def fidelity_on(ro, cut: int | None = DEFAULT_CUT, teacher_name: str = "policy") -> dict:
    """Fidelity on the rows of a run with step index < ``cut`` (None: every row), MAE intervals by episode."""
    teacher, student = _roles(ro, teacher_name)
    episode = ro.episode_of_row
    if cut is not None:
        if int(cut) != cut or cut < 1:
            raise ValueError(f"cut must be an integer >= 1 or None, got {cut!r}")
        keep = ro.step_index < cut
        teacher, student, episode = teacher[keep], student[keep], episode[keep]
    return {"cut": cut, **fidelity(teacher, student, episode)}


def outcome_rates(ro) -> dict:
    """Counts and rates of each outcome, each rate with its 95 % Wilson interval (``<outcome>_ci``)."""
    from common import stats

    names = ro.outcome_names()
    n = len(names)
    out = {"episodes": int(n)}
    for o in OUTCOMES:
        out[f"{o}_rate"] = float(np.mean(names == o))
        out[o] = int(np.sum(names == o))
        out[f"{o}_ci"] = list(stats.wilson(out[o], n)) if n else None
    steps = ro.steps
    out["mean_steps"] = float(steps.mean())
    docked = names == "docked"
    out["median_steps_docked"] = float(np.median(steps[docked])) if docked.any() else None
    return out


def paired(ro_policy, ro_tree) -> dict:
    """Counts of (policy outcome, tree outcome) over the same starts: {"policy docked": {"tree crashed": n}}."""
    if ro_policy.starts.shape != ro_tree.starts.shape or not np.array_equal(ro_policy.starts, ro_tree.starts):
        raise ValueError("the two runs must use the same starts, in the same order")
    a, b = ro_policy.outcome_names(), ro_tree.outcome_names()
    return {f"policy {p}": {f"tree {t}": int(np.sum((a == p) & (b == t))) for t in OUTCOMES} for p in OUTCOMES}


def score(ro_policy, ro_tree, cut: int | None = DEFAULT_CUT) -> dict:
    """Table I on both drivers' trajectories, outcome rates, the paired table, the crash gap."""
    if ro_policy.meta.get("drive") != "policy" or ro_tree.meta.get("drive") != "tree":
        raise ValueError("score(ro_policy, ro_tree): the first run must be driven by 'policy', the second by 'tree'")
    from common import stats

    rp, rt = outcome_rates(ro_policy), outcome_rates(ro_tree)
    pair = paired(ro_policy, ro_tree)  # checks the starts are the same
    # tree − policy on the same starts: the paired interval, not two independent Wilson intervals
    cmp = stats.compare_outcomes(ro_tree.outcome_names(), ro_policy.outcome_names())
    return {
        "env_id": ro_policy.meta.get("env_id"), "episodes": rp["episodes"], "cut": cut,
        "policy_trajectories": fidelity_on(ro_policy, cut), "tree_trajectories": fidelity_on(ro_tree, cut),
        "policy_trajectories_all_steps": fidelity_on(ro_policy, None),
        "tree_trajectories_all_steps": fidelity_on(ro_tree, None),
        "policy": rp, "tree": rt, "paired": pair,
        "crash_gap_points": 100.0 * (rt["crashed_rate"] - rp["crashed_rate"]),
        "dock_gap_points": 100.0 * (rt["docked_rate"] - rp["docked_rate"]),
        "crash_gap_ci_points": [100.0 * v for v in cmp["crashed"]["ci"]],
        "dock_gap_ci_points": [100.0 * v for v in cmp["docked"]["ci"]],
        "crash_gap_mcnemar_p": cmp["crashed"]["p_mcnemar"], "dock_gap_mcnemar_p": cmp["docked"]["p_mcnemar"],
        "gap_ci_method": "95 % Newcombe paired interval (method 10); exact McNemar test",
        "paper_table_i": {k: {"mae": v[0], "std": v[1]} for k, v in PAPER_TABLE_I.items()},
        "timing_s": {"policy_run": ro_policy.meta.get("wall_s"), "tree_run": ro_tree.meta.get("wall_s")},
    }


def verdict(ci, goal: float, below: bool = True) -> str:
    """"met" / "not met" / "within noise" for a goal ``value ≤ goal`` (``below``) or ``≥ goal``.

    Met only when the whole interval ``ci`` = [lo, hi] meets the goal, not met only when the
    whole interval misses it; otherwise the sample cannot tell.
    """
    if ci is None or ci[0] is None or ci[1] is None:
        return "within noise"
    lo, hi = ci
    if below:
        return "met" if hi <= goal else ("not met" if lo > goal else "within noise")
    return "met" if lo >= goal else ("not met" if hi < goal else "within noise")


def pct(rate: float, ci=None) -> str:
    """A rate as "98.4 % [97.5, 99.0]" (the 95 % interval in brackets, when given)."""
    txt = f"{100 * rate:.1f} %"
    return txt if ci is None else f"{txt} [{100 * ci[0]:.1f}, {100 * ci[1]:.1f}]"


def gap_text(points: float, ci=None) -> str:
    """A gap as "+0.7 points [-0.3, +1.8]"."""
    txt = f"{points:+.1f} points"
    return txt if ci is None else f"{txt} [{ci[0]:+.1f}, {ci[1]:+.1f}]"


def table_i(fid: dict, paper: bool = True) -> str:
    """Markdown Table I from a ``fidelity`` dict, rows in the paper's order (MAE intervals when present)."""
    from common.io import markdown_table

    rng = ranges()
    has_ci = fid[OUTPUTS[0]].get("mae_ci") is not None
    header = ["output", "MAE", *(["MAE 95 % CI"] if has_ci else []), "error std", "RMSE"] \
        + (["paper MAE", "paper std"] if paper else [])
    rows = []
    for j in PAPER_ORDER:
        name = OUTPUTS[j]
        f = fid[name]
        ci = ([f"[{f['mae_ci'][0]:.2f}, {f['mae_ci'][1]:.2f}] ([{f['mae_pct_ci'][0]:.2f}, "
               f"{f['mae_pct_ci'][1]:.2f}] %)"] if has_ci else [])
        row = [LABELS[name], f"{f['mae']:.2f} ({f['mae_pct']:.2f} %)", *ci,
               f"{f['std']:.2f} ({f['std_pct']:.2f} %)", f"{f['rmse']:.2f}"]
        if paper:
            pm, ps = PAPER_TABLE_I[name]
            row += [f"{pm:.2f} ({100 * pm / rng[j]:.2f} %)", f"{ps:.2f} ({100 * ps / rng[j]:.2f} %)"]
        rows.append(row)
    return markdown_table(header, rows)


def to_markdown(sc: dict, title: str | None = None) -> str:
    from common.io import markdown_table

    cut = sc["cut"]
    cut_txt = f"steps < {cut}" if cut is not None else "all steps"
    parts = [f"# {title}" if title else "# Tree vs policy", ""]
    parts += [f"## Table I: policy's own trajectories ({cut_txt}, {sc['policy_trajectories']['n']:,} states)", "",
              table_i(sc["policy_trajectories"]), "",
              f"## Tree's own trajectories, labelled by the policy ({cut_txt}, "
              f"{sc['tree_trajectories']['n']:,} states)", "", table_i(sc["tree_trajectories"], paper=False), ""]
    rows = []
    for who in ("policy", "tree"):
        r = sc[who]
        rows.append([who, *(pct(r[f"{o}_rate"], r.get(f"{o}_ci")) for o in OUTCOMES), f"{r['mean_steps']:.0f}"])
    cg, dg = sc.get("crash_gap_ci_points"), sc.get("dock_gap_ci_points")
    if cg is not None:
        v = verdict(cg, CRASH_GAP_GOAL)
        goal = (f"goal ≤ +{CRASH_GAP_GOAL:.0f} point: {v}"
                + (" (the interval spans the goal)" if v == "within noise" else ""))
        gaps = (f"Crash rate, tree minus policy: {gap_text(sc['crash_gap_points'], cg)} (95 % paired interval; "
                f"McNemar p = {sc['crash_gap_mcnemar_p']:.3g}; paper: about +3; {goal}). "
                f"Docking rate, tree minus policy: {gap_text(sc['dock_gap_points'], dg)} "
                f"(McNemar p = {sc['dock_gap_mcnemar_p']:.3g}).")
    else:  # scores written before the intervals existed
        gaps = (f"Crash rate, tree minus policy: {sc['crash_gap_points']:+.1f} points (paper: about +3). "
                f"Docking rate, tree minus policy: {sc['dock_gap_points']:+.1f} points.")
    parts += [f"## Outcomes on {sc['episodes']} starts", "",
              markdown_table(["driver", "docked", "crashed", "timeout", "mean steps"], rows), "",
              "Rates with their 95 % Wilson interval in brackets.", "", gaps, "",
              "## Paired outcomes (rows: policy, columns: tree; counts)", ""]
    prow = [[k] + [str(v) for v in sc["paired"][k].values()] for k in sc["paired"]]
    parts += [markdown_table(["", *[f"tree {o}" for o in OUTCOMES]], prow), ""]
    parts += ["MAE and std are of e = tree − policy in physical units; % = ÷ (upper − lower) of the output "
              "(170 kN, 170 kN, 180°, 180°, 100 kN). MAE 95 % CI: percentile bootstrap over episodes (whole "
              "episodes resampled: their states are correlated). Gaps: Newcombe's paired interval on the same "
              "starts and the exact McNemar test. Paper: Gjærum et al., Table I (681 leaves).", ""]
    return "\n".join(parts)


def write(out_dir: str | Path, sc: dict, provenance: dict, title: str | None = None, stem: str = "scores") -> None:
    """``<stem>.json`` (scores + provenance) and ``<stem>.md`` in ``out_dir`` (atomic writes)."""
    from common.io import write_atomic, write_json

    out = Path(out_dir)
    write_json(out / f"{stem}.json", {"provenance": provenance, **sc})
    md = to_markdown(sc, title)
    md += f"\nRegenerate: `{provenance.get('command', '')}` (git {provenance.get('git_revision', '?')}, " \
          f"{provenance.get('date_utc', '')}).\n"
    write_atomic(out / f"{stem}.md", md)
