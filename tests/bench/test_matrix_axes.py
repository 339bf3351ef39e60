"""The matrix's method and family axes: cell ids (the paper's method with the LMT keeps its id),
own collections per (method, family, setting) sharing round 0, "n/a" for what only an LMT has,
the summary's columns, the Pareto plot, --compare on the new ids, and the committed matrices
(spec.json with ``rules``, cells.csv with a ``rule`` column) resuming and summarising as before."""

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import csv  # noqa: E402
import json  # noqa: E402
import shutil  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from bench import matrix as mx  # noqa: E402
from bench import surrogates  # noqa: E402
from common.paths import package_path  # noqa: E402

DISTILL = ['env_kwargs={"max_episode_steps": 60}', "n_random=300", "rollout_starts=3", "starts_per_round=3",
           "heldout_starts=2", "check_starts=0", "cut=50", "batch=8", "beta0=1.0",
           'tree={"max_leaves": 4, "min_samples_leaf": 10}']
OTHER = next(f for f in surrogates.FAMILIES if f != "lmt")
AXES = dict(policy="scripted", max_leaves=[4], rounds=[1], min_samples_leaf=[10], n=4, cut=50, batch=8,
            distill=DISTILL, seeds=[0], collection="own", methods=["failed", "dagger"], families=["lmt", OTHER])
COMMITTED = package_path("bench").parent / "results" / "matrix"


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _table(md, heading):
    section = md.split(heading, 1)[1].split("\n## ", 1)[0]
    return [[c.strip() for c in ln.strip("|").split("|")] for ln in section.splitlines()
            if ln.startswith("| ") and not ln.startswith("| ---")]


@pytest.fixture(scope="module")
def axes(tmp_path_factory):
    root = tmp_path_factory.mktemp("matrix_axes")
    spec = mx.MatrixSpec(name="axes", **AXES)
    rows = mx.run_matrix(spec, root=root, workers=1, log=None, command=["dockbench", "matrix", "--axes-test"])
    return spec, root, rows


def test_cell_ids_keep_the_papers_form_and_name_the_rest(axes):
    spec, root, rows = axes
    ids = sorted(c["cell"] for c in spec.cells())
    assert ids == sorted(["AsvDocking-v0|s0|failed|r1|L4|Dnone|m10", "AsvDocking-v0|s0|dagger|r1|L4|Dnone|m10",
                          f"AsvDocking-v0|s0|failed|r1|L4|Dnone|m10|{OTHER}",
                          f"AsvDocking-v0|s0|dagger|r1|L4|Dnone|m10|{OTHER}"])
    assert sorted(r["cell"] for r in _rows(root / "axes" / "cells.csv")) == ids
    for r in rows:
        assert mx.cell_id(r) == r["cell"] and (r["method"], r["family"]) == (mx.method_of(r), mx.family_of(r))


def test_own_collections_per_method_and_family_share_round_zero(axes):
    spec, root, rows = axes
    out = root / "axes"
    tree = {"max_leaves": 4, "max_depth": None, "min_samples_leaf": 10}
    dirs = {(m, f): mx.data_dir(out, "AsvDocking-v0", 0, m, tree, f) for m in spec.methods for f in spec.families}
    assert dirs[("failed", "lmt")].name == "AsvDocking-v0_s0_failed_L4_Dnone_m10"
    assert dirs[("dagger", OTHER)].name == f"AsvDocking-v0_s0_dagger_L4_Dnone_m10_{OTHER}"
    assert sorted(p.name for p in (out / "data").iterdir()) == sorted(d.name for d in dirs.values())
    first = dirs[spec.collections()[0][2], spec.collections()[0][4]]
    for (m, f), d in dirs.items():
        saved = json.loads((d / "config.json").read_text())["config"]
        assert (saved["method"], saved["family"], saved["tree"]["max_leaves"]) == (m, f, 4)
        assert (d / "data_000.npz").read_bytes() == (first / "data_000.npz").read_bytes()  # round 0: copied
        assert (d / "heldout.npz").read_bytes() == (first / "heldout.npz").read_bytes()
        m0 = json.loads((d / "metrics.json").read_text())["rounds"][0]
        assert m0.get("round0_from") == (None if d == first else first.name)
        assert (d / ("tree_001.json" if f == "lmt" else f"model_001.{f}")).exists()
    # round 1: dagger with beta0 = 1 is the policy's episodes, every state; failed the tree's failures
    with np.load(dirs[("dagger", "lmt")] / "data_001.npz") as a, np.load(dirs[("dagger", OTHER)] / "data_001.npz") as b:
        assert np.array_equal(a["X"], b["X"])  # the policy drove both: the family does not matter
    with np.load(dirs[("failed", "lmt")] / "data_001.npz") as a, np.load(dirs[("dagger", "lmt")] / "data_001.npz") as b:
        assert a["X"].shape != b["X"].shape or not np.array_equal(a["X"], b["X"])


def test_rows_record_na_for_what_only_an_lmt_has(axes):
    spec, root, rows = axes
    for r in _rows(root / "axes" / "cells.csv"):
        if r["family"] == "lmt":
            assert int(r["depth_min"]) <= int(r["depth_max"]) and float(r["latency_one_us"]) > 0
            assert 1 <= int(r["n_leaves"]) <= 4 and int(r["n_params"]) > 0
        else:
            assert r["depth_min"] == r["depth_max"] == r["latency_one_us"] == r["latency_batch_us"] == "n/a"
            assert int(r["n_params"]) > 0
        assert 0 <= float(r["tree_crashed_rate"]) <= 1 and r["pol_max_mae_pct"] != ""


def test_summary_has_method_and_family_columns(axes):
    spec, root, rows = axes
    md = (root / "axes" / "summary.md").read_text()
    cells = _table(md, "## Cells")
    assert cells[0][:5] == ["env", "seed", "method", "family", "rounds"]
    assert sorted((c[2], c[3]) for c in cells[1:]) == sorted((m, f) for m in spec.methods for f in spec.families)
    for c in cells[1:]:
        assert (c[9] == "n/a") == (c[3] != "lmt") and (c[-1] == "n/a") == (c[3] != "lmt")  # depth, µs batch
    settings = _table(md, "## Settings over seeds")
    assert settings[0][:4] == ["env", "method", "family", "rounds"] and len(settings) == 5


def test_pareto_plot_has_a_line_per_method_and_family(axes, tmp_path):
    spec, root, rows = axes
    assert (root / "axes" / "pareto.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    csv_rows = _rows(root / "axes" / "cells.csv")
    lines = mx.pareto_lines(csv_rows)
    assert sorted(lines) == sorted(f"{m}, {f}" for m in spec.methods for f in spec.families)
    for r in csv_rows:
        cells, means = lines[f"{r['method']}, {r['family']}"]
        leaves = float(r["n_leaves"]) if r["n_leaves"] != "n/a" else 4.0
        assert cells == [(leaves, float(r["crash_gap_points"]), float(r["crash_gap_lo"]), float(r["crash_gap_hi"]))]
        assert means == [(leaves, float(r["crash_gap_points"]))]
    # an MLP (no leaves) sits at the leaf budget it was sized to; means are over the seeds of a budget
    base = {k: v for k, v in csv_rows[0].items()}
    fake = [{**base, "family": "mlp", "n_leaves": "n/a", "max_leaves": L, "seed": s, "crash_gap_points": g,
             "crash_gap_lo": g - 1, "crash_gap_hi": g + 1} for L, s, g in ((16, 0, 2.0), (16, 1, 4.0), (64, 0, 1.0))]
    fake += [{**base, "family": "lmt", "n_leaves": n, "max_leaves": 16, "seed": s, "crash_gap_points": 3.0}
             for n, s in ((15, 0), (16, 1))]
    lines = mx.pareto_lines(fake)
    assert lines["failed, mlp"][1] == [(16.0, 3.0), (64.0, 1.0)]
    assert [c[0] for c in lines["failed, mlp"][0]] == [16.0, 16.0, 64.0]
    assert lines["failed, lmt"][1] == [(15.5, 3.0)]  # the LMT at its real leaf count
    assert mx.pareto(tmp_path, fake).read_bytes()[:4] == b"\x89PNG"


def test_compare_takes_the_new_cell_ids(axes, capsys):
    spec, root, rows = axes
    a, b = f"AsvDocking-v0|s0|dagger|r1|L4|Dnone|m10|{OTHER}", "AsvDocking-v0|s0|failed|r1|L4|Dnone|m10"
    assert mx.main(["--name", "axes", "--root", str(root), "--compare", a, b]) == 0
    text = capsys.readouterr().out
    assert f"A = {a}" in text and f"B = {b}" in text and "McNemar p = " in text
    assert mx.outcomes_path(root / "axes", a).exists()


def test_a_resumed_matrix_computes_nothing_and_a_grown_axis_only_its_cells(axes, tmp_path):
    spec0, root0, _ = axes
    shutil.copytree(root0 / "axes", tmp_path / "axes")
    shutil.rmtree(tmp_path / "axes" / "data")  # recorded cells need no data: nothing is collected again
    (tmp_path / "axes" / "policy_AsvDocking-v0.npz").unlink()
    again = []
    mx.run_matrix(mx.MatrixSpec(name="axes", **AXES), root=tmp_path, workers=1, log=None, on_cell=again.append)
    assert again == [] and not (tmp_path / "axes" / "data").exists()
    assert not (tmp_path / "axes" / "policy_AsvDocking-v0.npz").exists()
    grown = mx.MatrixSpec(name="axes", **{**AXES, "methods": ["failed", "dagger", "crash"]})
    added = []
    mx.run_matrix(grown, root=tmp_path, workers=1, log=None, on_cell=lambda r: added.append(r["cell"]))
    assert sorted(added) == sorted(c["cell"] for c in grown.cells() if c["method"] == "crash")
    d = mx.data_dir(tmp_path / "axes", "AsvDocking-v0", 0, "crash", {"max_leaves": 4, "max_depth": None,
                                                                     "min_samples_leaf": 10})
    with np.load(d / "data_000.npz") as z:
        assert "W" in z.files  # crash's round 0 is its own: its weights depend on the method's parameters
    assert "round0_from" not in json.loads((d / "metrics.json").read_text())["rounds"][0]


def test_a_matrix_with_rules_and_a_rule_column_resumes_as_failed_lmt(axes, tmp_path):
    """spec.json with ``rules`` (no methods / families), cells.csv with ``rule`` and the collection's config.json
    with ``rule``: the same cells, nothing recomputed, the summary names them failed / lmt."""
    spec0, root0, _ = axes
    legacy = {**AXES, "methods": ["failed"], "families": ["lmt"]}
    out = tmp_path / "axes"
    shutil.copytree(root0 / "axes", out)
    saved = json.loads((out / "spec.json").read_text())
    saved["spec"] = {**{k: v for k, v in saved["spec"].items() if k not in ("methods", "families")},
                     "rules": ["failed"]}
    (out / "spec.json").write_text(json.dumps(saved))
    keep = [r for r in _rows(out / "cells.csv") if r["method"] == "failed" and r["family"] == "lmt"]
    old = [{**{k: v for k, v in r.items() if k not in ("method", "family", "n_params")}, "rule": "failed"}
           for r in keep]
    mx.write_cells(out / "cells.csv", old)
    cfg_path = mx.data_dir(out, "AsvDocking-v0", 0, "failed", {"max_leaves": 4, "max_depth": None,
                                                               "min_samples_leaf": 10}) / "config.json"
    c = json.loads(cfg_path.read_text())
    new_fields = ("method", "family", "beta_decay", "crash_weight", "crash_horizon", "near_weight", "near_length",
                  "prune_from_leaves", "feature_groups")  # at their defaults here; beta0 is the spec's --set
    c["config"] = {**{k: v for k, v in c["config"].items() if k not in new_fields}, "rule": "failed"}
    cfg_path.write_text(json.dumps(c))
    spec = mx.MatrixSpec.from_dict({**saved["spec"], "name": "axes"})
    assert spec == mx.MatrixSpec(name="axes", **legacy) and spec.methods == ["failed"]
    computed = []
    rows = mx.run_matrix(spec, root=tmp_path, workers=1, log=None, on_cell=computed.append)
    assert computed == [] and [r["cell"] for r in rows] == [r["cell"] for r in old]
    cells = _table((out / "summary.md").read_text(), "## Cells")[1:]
    assert [(c[2], c[3]) for c in cells] == [("failed", "lmt")]
    with pytest.raises(ValueError, match="rule 'all' is method 'dagger'"):
        mx.MatrixSpec.from_dict({"name": "x", "rules": ["failed", "all"]})


@pytest.mark.parametrize("name", ["small-trees", "ppo-leaves", "timing-s0-L16"])
def test_committed_matrices_keep_their_cells_and_summary(name):
    """Their spec.json (``rules``) gives the cells.csv's ids, and the summary is the committed summary.md to the
    character (for one written before them: less the family column, "rule" for "method", no goals table)."""
    out = COMMITTED / name
    if not (out / "cells.csv").exists():
        pytest.skip(f"{out} is not in this checkout")
    saved = json.loads((out / "spec.json").read_text())
    spec = mx.MatrixSpec.from_dict(saved["spec"])
    rows = mx.read_cells(out / "cells.csv")
    # spec.json is the last run's: all its cells are recorded; cells of earlier runs with other axis
    # values stay (axes may grow between runs), after the last run's, in the order run_matrix writes
    ids = [r["cell"] for r in rows]
    assert {c["cell"] for c in spec.cells()} <= set(ids) and len(set(ids)) == len(ids)
    rank = {c["cell"]: i for i, c in enumerate(spec.cells())}
    assert [rank.get(i, len(rank)) for i in ids] == sorted(rank.get(i, len(rank)) for i in ids)
    md = mx.summary_md(spec, rows, saved["provenance"], out)
    committed = (out / "summary.md").read_text()

    def drop_family(text):
        lines = []
        for ln in text.splitlines():
            if ln.startswith("| env | seed |") or (ln.startswith("| ") and ln.count(" | ") == 27):
                parts = ln.split(" | ")
                ln = " | ".join(parts[:3] + parts[4:])  # Cells: env, seed, method, family, ...
            elif ln.startswith("| env | method |") or (ln.startswith("| ") and ln.count(" | ") == 12):
                parts = ln.split(" | ")
                ln = " | ".join(parts[:2] + parts[3:])  # Settings: env, method, family, ...
            lines.append(ln.replace("| env | seed | method |", "| env | seed | rule |")
                         .replace("| env | method |", "| env | rule |"))
        return "\n".join(lines)

    if "| env | seed | rule |" in committed:  # written before the method and family columns
        md = drop_family(md)
    if "## Against the small-tree goals" not in committed:  # written before the goals table
        head, _, tail = md.partition("## Against the small-tree goals")
        md = head + tail[tail.index("Regenerate:"):]
    assert md.rstrip("\n") == committed.rstrip("\n")


@pytest.mark.parametrize("bad, match", [
    ({"methods": ["bagging"]}, "methods must be among"), ({"families": ["svm"]}, "families must be among"),
    ({"methods": ["prune"], "families": ["lmt", OTHER]}, f"refused pairs: \\['prune × {OTHER}'\\]"),
    ({"methods": ["groups"], "families": [OTHER]}, "need family 'lmt'"),
    ({"distill": ["method=dagger"]}, "method and family are the matrix's axes"),
    ({"distill": ["family=cart"]}, "--families"),
    ({"methods": ["prune"], "families": ["lmt"], "max_leaves": [1024], "distill": ["prune_from_leaves=681"]},
     "prune_from_leaves must be >= tree.max_leaves = 1024"),
    ({"methods": ["dagger"], "distill": ["beta0=2"]}, "beta0"),
])
def test_bad_axes_are_refused_by_name(bad, match):
    with pytest.raises(ValueError, match=match):
        mx.MatrixSpec(name="x", **{**AXES, **bad})


def test_timing_run_reproduces_the_small_trees_cells():
    """The timing run recomputed six small-trees cells in a fresh directory at a later revision:
    every score column must equal the small-trees row (the cells are a function of the code's
    arithmetic, the policy and the starts; only timings and the revision may differ)."""
    timing, small = COMMITTED / "timing-s0-L16" / "cells.csv", COMMITTED / "small-trees" / "cells.csv"
    if not (timing.exists() and small.exists()):
        pytest.skip("the committed matrices are not in this checkout")
    rows = {r["cell"]: r for r in mx.read_cells(small)}
    timed = mx.read_cells(timing)
    assert len(timed) == 6
    free = {"fit_wall_s", "fit_cpu_s", "latency_one_us", "latency_batch_us", "git_revision", "cell_s",
            "method", "family", "n_params"}  # the last three: blank in rows written before those columns
    for r in timed:
        old = rows[r["cell"]]
        same = [k for k in r if k not in free and k in old]
        assert len(same) > 50
        assert {k: r[k] for k in same} == {k: old[k] for k in same}, r["cell"]
