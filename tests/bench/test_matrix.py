"""The matrix: a quick 2 × 2 matrix end to end (spawned workers), scores recomputed by hand,
a matrix killed after k cells that resumes without duplicate or missing cells, the interval
columns and stored per-start outcomes, aggregation over seeds, ties and --compare."""

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse  # noqa: E402
import csv  # noqa: E402
import importlib.util  # noqa: E402
import json  # noqa: E402
import shutil  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from bench import rollouts  # noqa: E402
from bench import matrix as mx  # noqa: E402
from bench import scores  # noqa: E402
from bench.distill import fit_on  # noqa: E402

DISTILL = ['env_kwargs={"max_episode_steps": 60}', "n_random=300", "rollout_starts=3", "starts_per_round=3",
           "heldout_starts=2", "check_starts=0", "cut=50", "batch=8",
           'tree={"max_leaves": 4, "min_samples_leaf": 10}']
# One seed, explicitly: the default (three seeds) would triple the cells and the data collections.
QUICK = dict(policy="scripted", max_leaves=[4, 8], rounds=[0, 1], min_samples_leaf=[10], n=4, cut=50, batch=8,
             distill=DISTILL, seeds=[0])


def kill_after(n: int):
    """(exception class, on_cell callback that raises it after n recorded cells, the cells seen):
    a matrix killed mid-run, as by a signal."""
    class Kill(Exception):
        pass

    seen: list[str] = []

    def on_cell(row):
        seen.append(row["cell"])
        if len(seen) == n:
            raise Kill

    return Kill, on_cell, seen


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    root = tmp_path_factory.mktemp("matrix")
    spec = mx.MatrixSpec(name="quick", **QUICK)
    rows = mx.run_matrix(spec, root=root, workers=2, log=None, command=["dockbench", "matrix", "--quick-test"])
    return spec, root, rows


def test_quick_matrix_writes_one_complete_row_per_cell(quick):
    spec, root, rows = quick
    out = root / "quick"
    on_disk = _rows(out / "cells.csv")
    want = {c["cell"] for c in spec.cells()}
    assert len(want) == 4 and sorted(r["cell"] for r in on_disk) == sorted(want)
    for r in on_disk:
        assert all(r[k] != "" for k in ("n_leaves", "fit_wall_s", "pol_max_mae_pct", "tree_max_mae_pct",
                                        "crash_gap_points", "latency_one_us", "latency_batch_us", "git_revision"))
        assert 1 <= int(r["n_leaves"]) <= int(r["max_leaves"])
        assert 0 <= int(r["depth_min"]) <= int(r["depth_max"])
        gap = 100 * (float(r["tree_crashed_rate"]) - float(r["policy_crashed_rate"]))
        assert float(r["crash_gap_points"]) == pytest.approx(gap, abs=1e-3)
        rates = [float(r[f"tree_{o}_rate"]) for o in scores.OUTCOMES]
        assert sum(rates) == pytest.approx(1.0)
    for stem in ("mae", "crash_gap", "fit_time", "depth"):
        assert (out / f"{stem}_vs_leaves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    md = (out / "summary.md").read_text()
    assert "dockbench matrix --quick-test" in md and len(_table(md, "## Cells")) == 4
    assert len(_table(md, "## Settings over seeds")) == 4  # one seed: a setting per cell
    assert json.loads((out / "spec.json").read_text())["spec"]["max_leaves"] == [4, 8]


def test_cell_scores_match_an_independent_recomputation(quick):
    """Refit one cell's tree from the shared data, relabel the policy run, score by hand."""
    spec, root, rows = quick
    out = root / "quick"
    r = next(r for r in _rows(out / "cells.csv") if r["rounds"] == "1" and r["max_leaves"] == "8")
    tree, _ = fit_on(mx.data_dir(out, "AsvDocking-v0", 0, "failed"), 1,
                     {"max_leaves": 8, "max_depth": None, "min_samples_leaf": 10}, seed=0)
    assert tree.get_n_leaves() == int(r["n_leaves"])
    ro = rollouts.Rollouts.load(out / "policy_AsvDocking-v0.npz")
    keep = ro.step_index < spec.cut
    pred = np.clip(tree.predict(ro.obs[keep].astype(np.float64)), -1, 1)
    e = np.abs(scores.physical(pred) - scores.physical(ro.actions[keep]))
    mae_pct = 100 * e.mean(0) / scores.ranges()
    for j, name in enumerate(scores.OUTPUTS):
        assert float(r[f"pol_mae_pct_{name}"]) == pytest.approx(mae_pct[j], abs=2e-3)
    assert float(r["pol_max_mae_pct"]) == pytest.approx(mae_pct.max(), abs=2e-3)
    docked = np.mean(ro.outcome_names() == "docked")
    assert float(r["policy_docked_rate"]) == pytest.approx(docked)


def test_killed_matrix_resumes_without_duplicate_or_missing_cells(quick, tmp_path):
    spec0, root0, _ = quick
    spec = mx.MatrixSpec(name="killed", **QUICK)
    out = tmp_path / "killed"
    out.mkdir()
    # The shared data and policy run are the quick matrix's (same fixed spec): copy, don't recollect.
    shutil.copytree(root0 / "quick" / "data", out / "data")
    shutil.copy(root0 / "quick" / "policy_AsvDocking-v0.npz", out)
    data_stamp = (mx.data_dir(out, "AsvDocking-v0", 0, "failed") / "data_001.npz").stat().st_mtime_ns

    Kill, die_after_two, first = kill_after(2)
    with pytest.raises(Kill):
        mx.run_matrix(spec, root=tmp_path, workers=1, log=None, on_cell=die_after_two)
    assert sorted(r["cell"] for r in _rows(out / "cells.csv")) == sorted(first)
    second = []
    rows = mx.run_matrix(spec, root=tmp_path, workers=1, log=None, on_cell=lambda row: second.append(row["cell"]))
    assert not set(first) & set(second)  # nothing computed twice
    cells = [r["cell"] for r in _rows(out / "cells.csv")]
    assert len(cells) == len(set(cells)) == 4 and set(cells) == {c["cell"] for c in spec.cells()}
    assert len(rows) == 4
    assert (mx.data_dir(out, "AsvDocking-v0", 0, "failed") / "data_001.npz").stat().st_mtime_ns == data_stamp
    # A third run has nothing to do.
    third = []
    mx.run_matrix(spec, root=tmp_path, workers=1, log=None, on_cell=lambda row: third.append(row))
    assert third == []
    # A longer rounds axis extends the shared collection instead of starting again.
    grown = mx.MatrixSpec(name="killed", **{**QUICK, "rounds": [0, 1, 2]})
    added = []
    mx.run_matrix(grown, root=tmp_path, workers=1, log=None, on_cell=lambda row: added.append(row["cell"]))
    assert sorted(added) == sorted(c["cell"] for c in grown.cells() if c["rounds"] == 2)
    assert (mx.data_dir(out, "AsvDocking-v0", 0, "failed") / "data_001.npz").stat().st_mtime_ns == data_stamp
    assert len(_rows(out / "cells.csv")) == 6
    # Changing a fixed setting under the same name is refused.
    with pytest.raises(ValueError, match="fixed settings differ"):
        mx.run_matrix(mx.MatrixSpec(name="killed", **{**QUICK, "n": 3}), root=tmp_path, workers=1, log=None)


@pytest.mark.skipif(importlib.util.find_spec("ray") is not None, reason="ray is installed")
def test_ray_backend_without_ray_names_the_package(tmp_path):
    with pytest.raises(ValueError, match="'ray' package"):
        mx.run_matrix(mx.MatrixSpec(name="r", **QUICK), root=tmp_path, backend="ray", log=None)


@pytest.mark.parametrize("bad, match", [
    ({"max_leaves": [0]}, "max_leaves"), ({"max_leaves": [4, 4]}, "duplicate"), ({"max_depth": [-1]}, "max_depth"),
    ({"envs": ["Nope-v0"]}, "unknown env"), ({"methods": ["some"]}, "methods"), ({"n": 0}, "n must"),
    ({"rounds": []}, "non-empty"), ({"distill": ["n_random=-1"]}, "n_random"),
])
def test_bad_specs_raise_value_errors(bad, match):
    with pytest.raises(ValueError, match=match):
        mx.MatrixSpec(name="x", **{**QUICK, **bad})


def test_cli_lists_parse_none_and_integers():
    assert mx._list(int)("none,8,12") == [None, 8, 12]
    with pytest.raises(argparse.ArgumentTypeError, match=r"'x' is not an integer \(or 'none' for depth\)"):
        mx._list(int)("8,x")


def test_summary_sorts_a_mixed_depth_axis(quick):
    """max_depth is 'none' or an int (CSV text on resume): the summary sorts ints first, 'none' last."""
    spec, root, rows = quick
    on_disk = _rows(root / "quick" / "cells.csv")
    mixed = []
    for depth in ("none", 12, "8"):
        for r in on_disk[:1]:
            mixed.append({**r, "max_depth": depth, "cell": f"{r['cell']}-{depth}"})
    md = mx.summary_md(spec, mixed, {"command": "x", "git_revision": "y", "date_utc": "z"})
    assert [row[6] for row in _table(md, "## Cells")] == ["8", "12", "none"]


PROV = {"command": "x", "git_revision": "y", "date_utc": "z"}


def test_default_seeds_are_at_least_three():
    spec = mx.MatrixSpec(name="x")
    assert len(spec.seeds) >= 3 and len({c["seed"] for c in spec.cells()}) == len(spec.seeds)


def test_cells_carry_intervals_and_their_per_start_outcomes(quick):
    """Every interval holds its point value; the stored outcomes give the CSV's rates and the gap interval."""
    from common import stats
    from envs.task import OUTCOME_NAMES

    spec, root, rows = quick
    out = root / "quick"
    cells = _rows(out / "cells.csv")
    assert len(cells) == len(spec.cells())
    for r in cells:
        for key in ("policy_crashed_rate", "policy_docked_rate", "tree_crashed_rate", "tree_docked_rate",
                    "crash_gap", "dock_gap", "pol_max_mae_pct", "tree_max_mae_pct",
                    *(f"pol_mae_pct_{o}" for o in scores.OUTPUTS)):
            point = float(r[key if key.endswith(("rate", "pct")) or "_pct_" in key else f"{key}_points"])
            assert float(r[f"{key}_lo"]) - 1e-3 <= point <= float(r[f"{key}_hi"]) + 1e-3, key
        assert 0 <= float(r["crash_gap_p"]) <= 1
        o = mx.read_outcomes(out, r["cell"])
        assert o["cell"] == r["cell"] and len(o["tree"]) == len(o["policy"]) == spec.n
        names = np.array(OUTCOME_NAMES)
        for who in ("tree", "policy"):
            for name in scores.OUTCOMES:
                assert np.mean(names[o[who]] == name) == pytest.approx(float(r[f"{who}_{name}_rate"]))
        d = stats.compare_outcomes(names[o["tree"]], names[o["policy"]])["crashed"]
        assert [round(100 * v, 3) for v in d["ci"]] == pytest.approx([float(r["crash_gap_lo"]),
                                                                      float(r["crash_gap_hi"])])
        assert float(r["crash_gap_p"]) == pytest.approx(d["p_mcnemar"], abs=1e-4)
    md = (out / "summary.md").read_text()
    assert "## Settings over seeds" in md and md.count("[n/a: 1 seed]") == 2 * 4  # MAE and gap, 4 settings
    assert md.count(" | best | ") >= 1


def test_an_older_cells_csv_without_interval_columns_still_resumes(quick, tmp_path):
    spec0, root0, _ = quick
    out = tmp_path / "quick"  # the same name: spec.json is copied with the rest
    shutil.copytree(root0 / "quick", out)
    shutil.rmtree(out / "outcomes")
    old = [{k: v for k, v in r.items() if not k.endswith(("_lo", "_hi", "_p"))} for r in _rows(out / "cells.csv")]
    mx.write_cells(out / "cells.csv", old)
    computed = []
    rows = mx.run_matrix(mx.MatrixSpec(name="quick", **QUICK), root=tmp_path, workers=1, log=None,
                         on_cell=computed.append)
    assert computed == [] and len(rows) == 4  # all four resumed, none recomputed
    md = (out / "summary.md").read_text()
    cells = _table(md, "## Cells")
    assert len(cells) == 4 and all(row[17] == "" and row[21] == "" for row in cells)  # blank interval cells
    assert sum(row[-3] == "n/a" for row in cells) == 3  # no stored outcomes: ties cannot be judged
    with pytest.raises(ValueError, match="no stored per-start outcomes"):
        mx.compare_cells(out, rows[0]["cell"], rows[1]["cell"])


def _synthetic(tmp_path, template, crashes, seeds, offset=None):
    """Rows of one setting per entry of ``crashes`` ({leaves: tree crashes out of 100 per seed}), written with
    outcomes: the tree crashes from start offset[leaves] (default 0) on, k starts; the policy crashes on none."""
    from envs.task import OUTCOME_NAMES

    crashed, docked = OUTCOME_NAMES.index("crashed"), OUTCOME_NAMES.index("docked")
    rows = []
    for j, (leaves, per_seed) in enumerate(crashes.items()):
        for seed, k in zip(seeds, per_seed):
            cell = mx.cell_id({**template, "seed": seed, "max_leaves": leaves, "max_depth": None})
            first = (offset or {}).get(leaves, 0)
            tree = np.where((np.arange(100) >= first) & (np.arange(100) < first + k), crashed, docked)
            mx.write_outcomes(tmp_path, cell, {"tree": tree, "policy": np.full(100, docked), "starts_sha256": "h"})
            rows.append({**template, "cell": cell, "seed": seed, "max_leaves": leaves, "max_depth": "none",
                         "n_leaves": leaves, "pol_max_mae_pct": 2.0 + j + seed, "tree_max_mae_pct": 3.0,
                         "tree_crashed_rate": k / 100, "policy_crashed_rate": 0.0, "crash_gap_points": float(k)})
    return rows


def _table(md, heading):
    section = md.split(heading, 1)[1].split("\n## ", 1)[0]
    return [[c.strip() for c in ln.strip("|").split("|")] for ln in section.splitlines()
            if ln.startswith("| ") and not ln.startswith("| ---")][1:]


def test_summary_aggregates_over_seeds_and_marks_ties_with_the_best(quick, tmp_path):
    spec, root, _ = quick
    template = {k: v for k, v in _rows(root / "quick" / "cells.csv")[0].items()
                if k not in ("crash_gap_lo", "crash_gap_hi", "crash_gap_p")}
    # setting 4 leaves: 10 % crashes on each seed (best); 8: 11-13 % (tied); 16: 40 % (worse); 32: one seed, 11 %
    # 8 crashes on other starts than 4 (discordant both ways), so 1-3 more crashes a seed are noise
    rows = _synthetic(tmp_path, template, {4: [10, 10, 10], 8: [11, 12, 13], 16: [40, 40, 40]}, [0, 1, 2],
                      offset={8: 5})
    rows += _synthetic(tmp_path, template, {32: [11]}, [0])
    md = mx.summary_md(spec, rows, PROV, tmp_path)
    by_leaves = {int(r[4]): r[7:] for r in _table(md, "## Settings over seeds")}
    assert set(by_leaves) == {4, 8, 16, 32} and by_leaves[8][0] == "3"
    from common import stats

    m, lo, hi = stats.t_interval([11.0, 12.0, 13.0])
    assert by_leaves[8][3] == f"{m:+.2f} [{lo:+.2f}, {hi:+.2f}]"
    m, lo, hi = stats.t_interval([3.0, 4.0, 5.0])  # max MAE 2 + j + seed
    assert by_leaves[8][2] == f"{m:.2f} [{lo:.2f}, {hi:.2f}]"
    assert by_leaves[32][2] == "2.00 [n/a: 1 seed]"
    # 4 leaves: lowest mean gap = best; 8 and 32 (against seed 0 only) within noise; 16 worse
    assert [by_leaves[k][-1] for k in (4, 8, 16, 32)] == ["best", "tied", "worse", "tied"]
    cells = {(int(r[5]), int(r[1])): r for r in _table(md, "## Cells")}
    assert cells[(8, 0)][-3] == "tied" and cells[(16, 1)][-3] == "worse" and cells[(4, 0)][-3] == "best"
    # without the matrix folder the ties cannot be judged
    assert "n/a" in mx.summary_md(spec, rows, PROV)


def test_compare_prints_the_paired_test_from_stored_outcomes(quick, capsys):
    spec, root, _ = quick
    out = root / "quick"
    on_disk = {r["cell"]: r for r in _rows(out / "cells.csv")}
    a, b = list(on_disk)[:2]
    stamp = (out / "cells.csv").stat().st_mtime_ns
    assert mx.main(["--name", "quick", "--root", str(root), "--compare", a, b]) == 0
    text = capsys.readouterr().out
    diff = 100 * (float(on_disk[a]["tree_crashed_rate"]) - float(on_disk[b]["tree_crashed_rate"]))
    assert f"A = {a}" in text and f"crash rate: A {100 * float(on_disk[a]['tree_crashed_rate']):.1f} %" in text
    assert f"A − B {diff:+.1f} points [" in text and "McNemar p = " in text and "docking rate" in text
    assert (out / "cells.csv").stat().st_mtime_ns == stamp  # nothing ran, nothing rewritten
    res = mx.compare_cells(out, a, a)
    assert res["crashed"]["diff"] == 0 and res["crashed"]["p_mcnemar"] == 1.0
    assert mx.main(["--name", "quick", "--root", str(root), "--compare", a, "nope"]) == 2
    err = capsys.readouterr().err
    assert "unknown cell 'nope'" in err and all(c in err for c in on_disk)
    assert mx.main(["--name", "missing", "--root", str(root), "--compare", a, b]) == 2
    assert "no matrix at" in capsys.readouterr().err


def test_a_consistent_small_difference_is_not_a_tie(tmp_path, quick):
    """The same 1-3 extra crashes a seed on top of the best's own crashes (nested): the paired test sees
    6 discordant starts, all one way, and the setting is worse than the best beyond noise."""
    spec, root, _ = quick
    template = _rows(root / "quick" / "cells.csv")[0]
    rows = _synthetic(tmp_path, template, {4: [10, 10, 10], 8: [11, 12, 13]}, [0, 1, 2])
    by_leaves = {int(r[4]): r[-1] for r in _table(mx.summary_md(spec, rows, PROV, tmp_path), "## Settings over seeds")}
    assert by_leaves == {4: "best", 8: "worse"}
    with pytest.raises(ValueError, match="unknown cell"):  # not in a cells.csv here: refused by name
        mx.compare_cells(tmp_path, rows[0]["cell"], rows[3]["cell"])


def test_goals_table_groups_seeds_read_back_with_seeds_computed_now():
    """A resumed matrix summarises rows read from cells.csv (text) beside rows computed in this run
    (numbers): the seeds of one setting make one line of the goals table, not one line per origin."""
    def row(seed, as_text):
        r = {"env_id": "AsvDocking-v0", "seed": seed, "method": "viper", "family": "lmt", "rounds": 6,
             "max_leaves": 16, "max_depth": None, "min_samples_leaf": 50, "n_leaves": 16, "depth_max": 5,
             "crash_gap_points": 1.5, "crash_gap_lo": 0.5, "crash_gap_hi": 2.5, "dock_gap_points": -1.5,
             "dock_gap_lo": -2.5, "dock_gap_hi": -0.5}
        r["cell"] = mx.cell_id(r)
        return {k: ("none" if v is None else str(v)) for k, v in r.items()} if as_text else r

    rows = [row(0, True), row(1, True), row(2, False)]
    lines = [ln for ln in "\n".join(mx._goals_md(rows)).splitlines() if ln.startswith("| AsvDocking-v0")]
    assert len(lines) == 1 and "mean of 3 seeds" in lines[0], lines


def test_small_tree_goals_judge_each_cell_by_its_size_class():
    """The class is the smallest that the tree's leaves and deepest leaf fit; PASS needs the whole
    interval (for ≤ 16 leaves: the point ≤ +1 and the upper end ≤ +2), within noise the point only."""
    def cell(leaves, depth, crash, crash_hi, dock, dock_lo):
        return {"n_leaves": leaves, "depth_max": depth, "crash_gap_points": crash, "crash_gap_hi": crash_hi,
                "dock_gap_points": dock, "dock_gap_lo": dock_lo}

    assert mx.small_tree_class(cell(8, 3, 0, 0, 0, 0))[0] == 8
    assert mx.small_tree_class(cell(12, 9, 0, 0, 0, 0))[0] == 16  # no depth cap at 16 leaves
    assert mx.small_tree_class(cell(32, 6, 0, 0, 0, 0))[0] == 32
    assert mx.small_tree_class(cell(32, 7, 0, 0, 0, 0)) is None and mx.small_tree_class(cell(33, 5, 0, 0, 0, 0)) is None
    v = mx.small_tree_verdict
    assert v(cell(8, 3, 1.9, 2.0, -2.0, -3.0)) == "PASS"
    assert v(cell(8, 3, 1.9, 2.1, -2.0, -3.0)) == "within noise"  # interval crosses +2
    assert v(cell(8, 3, 2.1, 3.0, -2.0, -2.5)) == "FAIL"
    assert v(cell(8, 3, 1.0, 1.5, -2.9, -3.5)) == "within noise"  # docking interval crosses -3
    assert v(cell(8, 3, 1.0, 1.5, -3.1, -4.0)) == "FAIL"
    assert v(cell(16, 4, 1.0, 2.0, -1.0, -1.0)) == "PASS"
    assert v(cell(16, 4, 1.0, 2.1, -0.5, -0.9)) == "FAIL"  # the upper end is the bound itself
    assert v(cell(16, 4, 0.3, 1.1, -1.0, -1.9)) == "within noise"
    assert v(cell(32, 6, 0.5, 0.5, -0.5, -0.5)) == "PASS" and v(cell(32, 6, 0.6, 0.9, 0.0, 0.0)) == "FAIL"
    assert v(cell(64, 8, 0.0, 0.0, 0.0, 0.0)) == ""  # no goal at 64 leaves
    assert v({**cell(8, 3, 1.0, 1.5, -1.0, -2.0), "dock_gap_lo": ""}) == "n/a"  # an older row without intervals
