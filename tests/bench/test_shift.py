"""dockbench shift: a surrogate beside its policy on every variant; the monitor's alarm statistics."""

import json

import numpy as np
import pytest

from bench import rollouts, shift
from bench.monitor import DEFAULT_THRESHOLD
from envs.task import OUTCOME_NAMES

TREE = "results/benchmark/tree_policy_5b1d48813f.json"
CODE = {n: k for k, n in enumerate(OUTCOME_NAMES)}


def _run(outcomes, lengths, alarm_steps, drive="tree"):
    """A synthetic run: tree actions equal the policy's except at ``alarm_steps`` (episode, step),
    where f1 differs by 30 kN-worth (beyond the 17 kN threshold)."""
    offsets = np.concatenate([[0], np.cumsum(lengths)])
    s = offsets[-1]
    policy = np.zeros((s, 5))
    tree = policy.copy()
    for e, t in alarm_steps:
        tree[offsets[e] + t, 0] = 0.3  # f1: 0.3 x 100 kN = 30 kN
    n = len(lengths)
    z = lambda *shape: np.zeros(shape)  # noqa: E731
    return rollouts.Rollouts(starts=np.arange(n * 6, dtype=float).reshape(n, 6), offsets=offsets,
                             outcome=np.array([CODE[o] for o in outcomes]), returns=z(n), obs=z(s, 9),
                             pose=z(s, 3), actions=tree if drive == "tree" else policy,
                             beside=policy if drive == "tree" else tree, reward=z(s), final_obs=z(n, 9),
                             final_pose=z(n, 3), meta={"drive": drive, "beside": "policy" if drive == "tree" else "tree"})


def test_alarm_statistics_equal_a_count_by_hand():
    # episode 0 docks (one false alarm), 1 crashes with an alarm 5 steps before its end,
    # 2 crashes with an alarm only long before (outside a 10-step window), 3 times out
    lengths = [50, 40, 60, 30]
    alarms = [(0, 10), (1, 20), (1, 35), (1, 36), (2, 3)]
    ro_t = _run(["docked", "crashed", "crashed", "timeout"], lengths, alarms)
    st = shift.alarm_stats(ro_t, warn=10)
    assert st["steps"] == 180 and st["alarm_rate"] == pytest.approx(5 / 180)
    assert st["false_alarm_rate"] == pytest.approx(1 / 50)
    assert (st["crashes_to_warn"], st["warned"]) == (2, 1)
    assert st["median_lead_steps"] == 5  # first alarm of the window at step 35 of 40: 5 steps before the end
    # with the policy's run: only the crashes the tree causes count (here the policy crashes from start 2 too)
    ro_p = _run(["docked", "docked", "crashed", "docked"], lengths, [], drive="policy")
    st = shift.alarm_stats(ro_t, warn=10, ro_policy=ro_p)
    assert (st["crashes_to_warn"], st["warned"], st["warned_rate"]) == (1, 1, 1.0)
    assert st["threshold_physical"] == pytest.approx(list(DEFAULT_THRESHOLD["physical"]))
    with pytest.raises(ValueError, match="tree-driven run"):
        shift.alarm_stats(ro_p, warn=10)


def test_shift_end_to_end_and_resume(tmp_path, monkeypatch):
    out = tmp_path / "shift"
    args = ["--policy", "agents/trained/policy.pt", "--tree", f"calm={TREE}", "--levels", "easy", "--n", "4",
            "--workers", "1", "--out", str(out)]
    assert shift.main(args) == 0
    res = json.loads((out / "shift.json").read_text())
    assert [r["level"] for r in res["rows"]] == ["easy"] * 3
    for r in res["rows"]:
        c = r["calm"]
        assert c["policy"]["episodes"] == 4 and 0 <= c["max_mae_pct"] < 100
        assert c["max_mae_pct_ci"][0] <= c["max_mae_pct"] <= c["max_mae_pct_ci"][1]
        assert c["crash_gap_ci_points"][0] <= c["crash_gap_points"] <= c["crash_gap_ci_points"][1]
    assert (out / "shift.png").stat().st_size > 10_000 and "Regenerate: `dockbench shift" in (out / "shift.md").read_text()
    monkeypatch.setattr(shift.rollouts, "policy_and_tree", lambda *a, **k: pytest.fail("a cached cell ran again"))
    assert shift.main(args) == 0


def test_bad_input_is_refused(tmp_path, capsys):
    assert shift.main(["--policy", "agents/trained/policy.pt", "--tree", "t=missing.json", "--out",
                       str(tmp_path / "s")]) == 2
    assert "missing.json" in capsys.readouterr().err and not (tmp_path / "s").exists()
    assert shift.main(["--policy", "agents/trained/policy.pt", "--tree", f"t={TREE}", "--warn", "0", "--out",
                       str(tmp_path / "s")]) == 2
    assert "--warn must be an integer >= 1" in capsys.readouterr().err
