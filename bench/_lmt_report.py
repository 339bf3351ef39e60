"""Goals and report of the LMT benchmark (bench.bench_lmt): each goal PASS / FAIL / MISSING from
the run's rows, the fit and latency tables, and ``benchmark.md`` + ``benchmark.json``."""

from __future__ import annotations

import json
import os
from dataclasses import asdict
from pathlib import Path

import numpy as np

from bench._lmt_data import OUTPUT_NAMES, SCHEMA
from bench._lmt_fits import warmup_seconds
from bench._lmt_run import GROUPS, Runner
from common.io import write_atomic

#: How the tables name each method.
METHOD_LABEL = {
    "lmt": "LMT (ours)",
    "cart": "sklearn CART (constant leaves)",
    "lightgbm": "LightGBM linear_tree (5 models, 2 rounds)",
    "linear-tree": "linear-tree 0.3.5",
    "naive-lmt": "naive LMT (lstsq per candidate)",
    "lmt-nojitter": "LMT (ours), jitter 0",
}


# --------------------------------------------------------------------------
# goals
# --------------------------------------------------------------------------
def _find(rows, method, n, leaves=None, depth=None):
    for r in rows.values():
        if r.get("method") != method or r.get("n_train") != n:
            continue
        if leaves is not None and r.get("leaves_target") != leaves:
            continue
        if depth is not None and r.get("depth") != depth:
            continue
        return r
    return None


def _t(r: dict) -> float:
    """Fit time used by the goals: process CPU time of the (single-threaded)
    fit, which time-slicing on a shared machine does not inflate; wall time
    where CPU time was not recorded."""
    v = r.get("cpu_s")
    return float(r["fit_s"] if v is None else v)


def _tie(r: float) -> str:
    return (" (within 0.5 %: the same least-squares objective, in effect a tie)"
            if abs(r - 1.0) < 0.005 else "")


def evaluate_goals(runner: Runner, extrap: list[dict]) -> list[dict]:
    """The benchmark's goals, each from rows of this run (PASS / FAIL / MISSING).
    Times are CPU seconds of one-thread fits (wall seconds in the detail)."""
    s, rows = runner.s, runner.rows
    n, L = max(s.samples), s.goal_leaves
    goals = []

    def add(name, ok, ratio, detail):
        goals.append({"goal": name, "status": "MISSING" if ok is None else ("PASS" if ok else "FAIL"),
                      "ratio": ratio, "detail": detail})

    lmt = _find(rows, "lmt", n, L)
    cart = _find(rows, "cart", n, L)
    lgbm = _find(rows, "lightgbm", n, L)
    if lmt and cart:
        r = _t(lmt) / _t(cart)
        add(f"fit time LMT ≤ CART ({L} leaves, n={n})", r <= 1.0, r,
            f"CPU: LMT {_t(lmt):.2f} s / CART {_t(cart):.2f} s = {r:.3f} (wall: {lmt['fit_s']:.2f} s / "
            f"{cart['fit_s']:.2f} s = {lmt['fit_s'] / cart['fit_s']:.3f})")
    else:
        add(f"fit time LMT ≤ CART ({L} leaves, n={n})", None, None, "row missing")

    lo_depth = int(np.floor(np.log2(L)))
    lt = _find(rows, "linear-tree", n, depth=lo_depth)
    lt_is_est = False
    if lt is None:
        lt = next((e for e in extrap if e["n_train"] == n and e["depth"] == lo_depth), None)
        lt_is_est = lt is not None
    if lmt and lt:
        r = _t(lt) / _t(lmt)
        how = (f"linear-tree depth {lo_depth} ({2 ** lo_depth} leaves, fewer than {L}: in its favour) "
               + ("EXTRAPOLATED to n=%d by %s" % (n, lt["extrap_method"]) if lt_is_est else "measured"))
        add(f"LMT ≥ 100× faster than linear-tree ({L} leaves, n={n})", r >= 100.0, r,
            f"{how}: CPU {_t(lt):.0f} s / LMT {_t(lmt):.2f} s = {r:.0f}× (wall: {lt['fit_s']:.0f} s / "
            f"{lmt['fit_s']:.2f} s = {lt['fit_s'] / lmt['fit_s']:.0f}×)")
        if lt_is_est and lt.get("lower_bound_s"):
            rb = lt["lower_bound_s"] / _t(lmt)
            add(f"  (strict) LMT ≥ 100× faster than linear-tree's measured lower bound", rb >= 100.0, rb,
                f"{lt['lower_bound_from']} (CPU {lt['lower_bound_s']:.0f} s) ≤ its depth-{lo_depth} time: "
                f"{rb:.0f}×")
    else:
        why = runner.skipped.get("linear-tree", "row missing")
        add(f"LMT ≥ 100× faster than linear-tree ({L} leaves, n={n})", None, None, why)

    if lmt and lgbm:
        r = lmt["mae_mean"] / lgbm["mae_mean"]
        add(f"MAE LMT < LightGBM linear_tree ({L} leaves, n={n})", r < 1.0, r,
            f"LMT {lmt['mae_mean']:.6f} / LightGBM {lgbm['mae_mean']:.6f} = {r:.4f}{_tie(r)}")
    else:
        add(f"MAE LMT < LightGBM linear_tree ({L} leaves, n={n})", None, None, "row missing")

    lts = runner.lineartree_rows()
    if lts:
        for r_lt in lts:
            ours = _find(rows, "lmt", r_lt["n_train"], int(r_lt["n_leaves"]))
            name = (f"MAE LMT < linear-tree at equal leaves ({r_lt['n_leaves']} leaves = its depth "
                    f"{r_lt['depth']}, n={r_lt['n_train']})")
            if ours is None:
                add(name, None, None, "LMT row missing")
                continue
            r = ours["mae_mean"] / r_lt["mae_mean"]
            add(name, r < 1.0, r, f"LMT {ours['mae_mean']:.6f} / linear-tree {r_lt['mae_mean']:.6f} = "
                                  f"{r:.4f}{_tie(r)}")
    else:
        add("MAE LMT < linear-tree at equal leaves", None, None,
            runner.skipped.get("linear-tree", "row missing"))

    single, batch = rows.get("lat_lmt_single"), rows.get("lat_lmt_batch")
    add("single-state predict + explain ≤ 10 µs (median)",
        None if single is None else single["median_us"] <= 10.0,
        None if single is None else single["median_us"] / 10.0,
        "missing" if single is None else f"{single['median_us']:.2f} µs (timer overhead "
                                         f"{single.get('timer_overhead_us', float('nan')):.2f} µs included)")
    add("batched predict + explain ≤ 0.5 µs per state",
        None if batch is None else batch["median_us"] <= 0.5,
        None if batch is None else batch["median_us"] / 0.5,
        "missing" if batch is None else f"{batch['median_us']:.3f} µs/state, batch {batch.get('batch')}")
    return goals


# --------------------------------------------------------------------------
# report
# --------------------------------------------------------------------------
def _f(x, fmt="{:.3g}"):
    if x is None:
        return "—"
    if isinstance(x, float) and not np.isfinite(x):
        return "—"
    return fmt.format(x)


def fit_table(runner: Runner, extrap: list[dict]) -> str:
    order = {"lmt": 0, "cart": 1, "lightgbm": 2, "linear-tree": 3, "lmt-nojitter": 4, "naive-lmt": 5}
    rows = [r for r in runner.rows.values() if r.get("group") in GROUPS[:5] and "method" in r]
    rows += extrap
    rows.sort(key=lambda r: (r["n_train"], r["leaves_target"], order.get(r["method"], 9),
                             r.get("depth", 0)))
    head = ("| n train | leaves (target) | method | leaves grown | depth min–max | fit s (wall) "
            "| fit s (CPU) | threads | MAE mean | MAE per output (" + ", ".join(OUTPUT_NAMES) + ") | note |")
    lines = [head, "|" + "---|" * 11]
    for r in rows:
        label = METHOD_LABEL.get(r["method"], r["method"])
        note = []
        if r["method"] == "linear-tree":
            label += f" depth {r['depth']}"
            if r.get("extrapolated"):
                note.append(f"EXTRAPOLATED fit time, not fitted (see 'linear-tree extrapolation'; "
                            f"CPU lower bound {r['lower_bound_s']:.0f} s, ratio method "
                            f"{_f(r.get('ratio_estimate_s'), '{:.0f}')} s)")
        if r.get("method") == "lightgbm" and "first_round_tree_constant" in r:
            note.append(f"round-1 tree constant: {r['first_round_tree_constant']}")
        if r.get("method") == "naive-lmt":
            note.append(f"same splits as LMT jitter 0: {r['same_splits_as_lmt']} "
                        f"({r['n_splits_compared']} compared); train loss {r['train_loss']:.6g}")
        if r.get("method") == "lmt-nojitter" and "train_loss" in r:
            note.append(f"train loss {r['train_loss']:.6g}")
        if r.get("computed", {}).get("rev") not in (None, runner.rev["rev"]):
            note.append(f"computed at {r['computed']['rev'][:8]}")
        depth = ("—" if r.get("depth_min") is None else f"{r['depth_min']}–{r['depth_max']}")
        per = r.get("mae_per_output")
        lines.append("| " + " | ".join([
            str(r["n_train"]), str(r["leaves_target"]), label,
            "—" if r.get("n_leaves") is None else str(r["n_leaves"]),
            depth, _f(r.get("fit_s"), "{:.3g}"), _f(r.get("cpu_s"), "{:.3g}"), str(r.get("threads", 1)),
            _f(r.get("mae_mean"), "{:.5f}"),
            "—" if not per else ", ".join(f"{e:.5f}" for e in per),
            "; ".join(note)]) + " |")
    return "\n".join(lines)


def latency_table(runner: Runner) -> str:
    names = ["lat_lmt_single", "lat_lmt_batch", "lat_lmt_c", "lat_torch", "lat_ig", "lat_kernel_shap", "lat_lime"]
    lines = ["| method | median µs/state | p10–p90 µs | states timed | threads | how |",
             "|---|---|---|---|---|---|"]
    for nm in names:
        r = runner.rows.get(nm)
        if r is None or "median_us" not in r:
            continue
        lines.append(f"| {r['method']} | {_f(r['median_us'], '{:.4g}')} | "
                     f"{_f(r['p10_us'], '{:.4g}')}–{_f(r['p90_us'], '{:.4g}')} | {r['n_states']} | 1 | "
                     f"{r.get('call', '')}{'; ' + r['model'] if r.get('model') else ''} |")
    return "\n".join(lines)


def goals_lines(goals: list[dict]) -> list[str]:
    return [f"{g['status']}: {g['goal']} — {g['detail']}" for g in goals]


def write_report(runner: Runner, extrap, goals, out: Path, command: str, machine: dict, versions: dict,
                 started: str) -> tuple[str, dict]:
    s = runner.s
    machine = {**machine, "loadavg_end": list(os.getloadavg())}
    lt_versions = next((r.get("versions") for r in runner.lineartree_rows()), None)
    naive = [r for r in runner.rows.values() if r.get("method") == "naive-lmt"]
    nojit = {r["leaves_target"]: r for r in runner.rows.values() if r.get("method") == "lmt-nojitter"}
    md = [f"# LMT benchmark{' (quick mode: tiny sizes, not the real numbers)' if s.quick else ''}",
          "",
          f"- command: `{command}`",
          f"- date: {started} (UTC start), git {runner.rev['revision']}"
          f"{'; lmt/ or bench_lmt code differs from it' if runner.rev['dirty_benchmark_code'] else ' (lmt/ and bench_lmt code clean)' if runner.rev['dirty'] else ''}",
          f"- seed {s.seed}; target MLP 9→400→400→5 (ReLU, ReLU, tanh), torch default init after "
          f"manual_seed({s.seed}) (Σ|w| = {runner.data.mlp_checksum:.4f}); inputs U[-1,1]^9; "
          f"train sizes {s.samples} (nested), test {s.n_test} held out",
          f"- machine: {machine['cpu_count']} CPUs ({machine['cpu_model']}), torch threads "
          f"{machine['torch_threads']}, every peer on 1 thread; load average start "
          f"{machine['loadavg_start'][0]:.2f}, end {machine['loadavg_end'][0]:.2f} (machine shared)",
          f"- versions: " + ", ".join(f"{k} {v}" for k, v in versions.items()) +
          (f"; linear-tree venv: " + ", ".join(f"{k} {v}" for k, v in lt_versions.items()) if lt_versions else ""),
          f"- rows computed by this invocation: {sum(not r.get('from_cache') for r in runner.rows.values())}"
          f" of {len(runner.rows)}; the others come from the row cache (each row's git revision, date "
          f"and load average are in benchmark.json; the table notes rows made at another revision)",
          f"- min_samples_leaf = {s.min_samples_leaf} for every tree; Y test std per output "
          + ", ".join(f"{v:.4f}" for v in runner.data.Y_test.std(axis=0)),
          "", "## Fit time and test MAE", "", fit_table(runner, extrap), "",
          "## Explanation latency per state", "", latency_table(runner), "",
          "## Goals (ratios from this run)", "",
          "Times in the goals are process CPU seconds of one-thread fits (wall seconds in parentheses): "
          "the machine is shared by other jobs, and time-slicing inflates wall time, not CPU time.", "", *[f"- {ln}" for ln in goals_lines(goals)], ""]
    if naive:
        md += ["## Sufficient statistics vs refit per candidate", ""]
        for r in naive:
            o = nojit.get(r["leaves_target"])
            if o:
                rel = abs(o["train_loss"] - r["train_loss"]) / max(abs(r["train_loss"]), 1e-300)
                md.append(f"- {r['leaves_target']} leaves on {r['n_train']} samples, jitter off, ridge 0: "
                          f"naive {_t(r):.2f} s vs LMT {_t(o):.4f} s (CPU) = {_t(r) / _t(o):.0f}× "
                          f"faster; same splits: {r['same_splits_as_lmt']}; train-loss relative "
                          f"difference {rel:.2e}")
        md.append("")
    if runner.skipped:
        md += ["## Skipped", "", *[f"- {k}: {v}" for k, v in runner.skipped.items()], ""]
    if extrap:
        md += ["## linear-tree extrapolation", "",
               "linear-tree runs at depth 9/10 on the largest size are not fitted (too slow here); "
               "their fit time is estimated as follows and never used silently:", ""]
        for e in extrap:
            c = e["cpu_detail"]
            md.append(f"- depth {e['depth']}, n={e['n_train']}: CPU {e['cpu_s']:.0f} s (wall {e['fit_s']:.0f} s) "
                      f"by {e['extrap_method']}, CPU coef "
                      f"{json.dumps({k: float(f'{v:.3g}') for k, v in c['coef'].items()})}, residuals on "
                      f"measured runs (CPU s) {json.dumps({k: round(v, 1) for k, v in c['residuals_s'].items()})}; "
                      f"ratio method {_f(c.get('ratio_estimate_s'), '{:.0f}')} s; strict lower bound "
                      f"{c['lower_bound_s']:.0f} s ({e['lower_bound_from']}); tree assumed: "
                      f"{e['assumed_K']} nodes searched, {e['leaves_assumed']} leaves (as measured on the "
                      f"smallest size)")
        md.append("")
    md += ["## How each peer is run", "",
           "- LMT: `lmt.LinearModelTree(max_leaves=L, min_samples_leaf=M, random_state=seed)`, other "
           "settings at their defaults (recorded per row in benchmark.json); a warm-up fit compiles its "
           f"kernels before timing ({_warm_text(runner)}, not counted).",
           "- CART: `DecisionTreeRegressor(max_leaf_nodes=L, min_samples_leaf=M)`, exact splits, one "
           "multi-output tree on standardised outputs.",
           "- LightGBM: one booster per output, `linear_tree=True, num_leaves=L, min_data_in_leaf=M, "
           "num_threads=1, deterministic=True`, 2 rounds with learning rates [1e-12, 1] (the first "
           "round's tree is always constant; the table's note checks it); fit time = sum over the 5 "
           "outputs, Dataset binning included.",
           "- linear-tree 0.3.5 in its own venv (`.venv-lineartree`, scikit-learn 1.5.2, see "
           f"bench/peers/README.md), run as a subprocess with .npy exchange: `LinearTreeRegressor("
           f"LinearRegression(), max_depth=d, min_samples_leaf=M, min_samples_split=max(6, 2M), "
           f"max_bins={s.lineartree_max_bins})` on Y standardised × {s.lineartree_y_gain:g} (it rounds "
           "split losses to 5 decimals); depth d gives at most 2^d leaves (it has no leaf limit).",
           "- naive LMT: this script's `naive_lmt_fit`, the same grid and growth as the LMT with both "
           "jitters 0, refitting `np.linalg.lstsq` for each candidate on each side.",
           f"- explainers explain the MLP itself; Kernel SHAP on {s.lat_shap_states} states, LIME on "
           f"{s.lat_lime_states} states, IG on {s.lat_ig_states}, torch on {s.lat_torch_states}, LMT "
           f"single on {s.lat_single_states} and batched on {s.lat_batch_states} (test states).", ""]
    text = "\n".join(md)
    blob = {"schema": SCHEMA, "command": command, "started_utc": started, "git": runner.rev,
            "machine": machine, "versions": versions, "lineartree_versions": lt_versions,
            "settings": asdict(s), "data": {"key": runner.data.key, "mlp_abs_sum": runner.data.mlp_checksum},
            "rows": runner.rows, "extrapolated": extrap, "goals": goals, "skipped": runner.skipped,
            "lmt_warmup_compile_s": warmup_seconds()}
    out.mkdir(parents=True, exist_ok=True)
    write_atomic(out / "benchmark.md", text)
    write_atomic(out / "benchmark.json", json.dumps(blob, indent=1, default=_json_default))
    return text, blob


def _warm_text(runner: Runner) -> str:
    t = warmup_seconds()
    if t is not None:
        return f"{t:.2f} s this run"
    w = [r["warmup_compile_s"] for r in runner.rows.values() if r.get("warmup_compile_s") is not None]
    return f"{max(w):.2f} s when the rows were computed" if w else "not run"


def _json_default(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)
