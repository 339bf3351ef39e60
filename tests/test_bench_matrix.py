"""The matrix: a quick 2 × 2 matrix end to end (spawned workers), scores recomputed by hand,
and a matrix killed after k cells that resumes without duplicate or missing cells."""

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import csv  # noqa: E402
import importlib.util  # noqa: E402
import json  # noqa: E402
import shutil  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from bench import evaluate as ev  # noqa: E402
from bench import matrix as mx  # noqa: E402
from bench import scores  # noqa: E402
from bench.distill import fit_on  # noqa: E402

DISTILL = ['env_kwargs={"max_episode_steps": 60}', "n_random=300", "rollout_starts=3", "starts_per_round=3",
           "heldout_starts=2", "check_starts=0", "cut=50", "batch=8",
           'tree={"max_leaves": 4, "min_samples_leaf": 10}']
QUICK = dict(policy="scripted", max_leaves=[4, 8], rounds=[0, 1], min_samples_leaf=[10], n=4, cut=50, batch=8,
             distill=DISTILL)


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
    assert "dockbench matrix --quick-test" in md and md.count("| AsvDocking-v0 |") == 4
    assert json.loads((out / "spec.json").read_text())["spec"]["max_leaves"] == [4, 8]


def test_cell_scores_match_an_independent_recomputation(quick):
    """Refit one cell's tree from the shared data, relabel the policy run, score by hand."""
    spec, root, rows = quick
    out = root / "quick"
    r = next(r for r in _rows(out / "cells.csv") if r["rounds"] == "1" and r["max_leaves"] == "8")
    tree, _ = fit_on(mx.data_dir(out, "AsvDocking-v0", 0, "failed"), 1,
                     {"max_leaves": 8, "max_depth": None, "min_samples_leaf": 10}, seed=0)
    assert tree.get_n_leaves() == int(r["n_leaves"])
    ro = ev.Rollouts.load(out / "policy_AsvDocking-v0.npz")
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
    ({"envs": ["Nope-v0"]}, "unknown env"), ({"rules": ["some"]}, "rules"), ({"n": 0}, "n must"),
    ({"rounds": []}, "non-empty"), ({"distill": ["n_random=-1"]}, "n_random"),
])
def test_bad_specs_raise_value_errors(bad, match):
    with pytest.raises(ValueError, match=match):
        mx.MatrixSpec(name="x", **{**QUICK, **bad})


def test_cli_lists_parse_none_and_integers():
    assert mx._list(int)("none,8,12") == [None, 8, 12]
    with pytest.raises(Exception, match="not an integer"):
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
    lines = [ln for ln in md.splitlines() if ln.startswith("| AsvDocking-v0 |")]
    assert [ln.split(" | ")[5] for ln in lines] == ["8", "12", "none"]
