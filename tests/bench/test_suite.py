"""dockbench suite: every controller on every variant's fixed starts, resumable, with intervals."""

import json

import numpy as np
import pytest

from bench import suite
from common import stats


def test_suite_scores_resumes_and_compares(tmp_path, capsys, monkeypatch):
    out = tmp_path / "suite"
    args = ["--policy", "calm=agents/trained/policy.pt", "--policy", "scripted=scripted", "--levels", "easy",
            "--n", "6", "--workers", "1", "--out", str(out)]
    assert suite.main(args) == 0
    res = json.loads((out / "suite.json").read_text())
    import envs

    assert [r["env_id"] for r in res["rows"]] == list(envs.LEVELS["easy"])
    for r in res["rows"]:
        cell = json.loads((out / "cells" / f"calm__{r['env_id']}.json").read_text())
        names = np.array(cell["outcomes"])
        assert len(names) == 6
        assert r["calm"]["docked_rate"] == pytest.approx(np.mean(names == "docked"))
        assert r["calm"]["docked_ci"] == pytest.approx(list(stats.wilson(int(np.sum(names == "docked")), 6)))
    md = (out / "suite.md").read_text()
    assert "calm − scripted, paired on the same starts" in md and "Regenerate: `dockbench suite" in md
    # a second run reuses every cell: nothing is simulated again
    monkeypatch.setattr(suite.rollouts, "run", lambda *a, **k: pytest.fail("a cached cell was run again"))
    assert suite.main(args) == 0


@pytest.mark.parametrize("bad, msg", [(["--policy", "a=nope.pt"], "nope.pt"),
                                      (["--policy", "a=scripted", "--policy", "a=scripted"], "names must differ"),
                                      (["--policy", "a=scripted", "--levels", "extreme"], "unknown level 'extreme'"),
                                      (["--policy", "a b=scripted"], "NAME must be a word")])
def test_bad_input_is_refused_before_any_run(tmp_path, capsys, bad, msg):
    assert suite.main([*bad, "--out", str(tmp_path / "s")]) == 2
    assert msg in capsys.readouterr().err
    assert not (tmp_path / "s").exists()


def test_verdicts_follow_the_whole_interval():
    met = {"docked_ci": [0.96, 0.99], "crashed_ci": [0.0, 0.015]}
    assert suite.verdict(met, "easy") == "met"
    assert suite.verdict({**met, "crashed_ci": [0.025, 0.04]}, "easy") == "not met"
    assert suite.verdict({**met, "docked_ci": [0.93, 0.97]}, "medium") == "within noise"
    assert suite.verdict({"docked_ci": [0.91, 0.95], "crashed_ci": [0.3, 0.4]}, "hard") == "met"  # no crash goal
