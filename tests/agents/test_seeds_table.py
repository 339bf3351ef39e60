"""scripts/ppo_seeds_table.py: a candidate recipe's runs against the recipe's, seed by seed."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import pytest
from scipy import stats

SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "ppo_seeds_table.py"
spec = importlib.util.spec_from_file_location("ppo_seeds_table", SCRIPT)
table = importlib.util.module_from_spec(spec)
spec.loader.exec_module(table)

ZEN3 = {"model": "AMD EPYC (family 25, model 1)", "isa": ["sse4_2", "avx", "avx2", "fma"]}
ZEN5 = {"model": "AMD EPYC (family 26, model 2)", "isa": ["avx2", "avx512f", "avx512_bf16"]}


def row(run, seed, docked, crashed, cpu=ZEN3, bf16=False):
    return {"run": run, "seed": seed, "cpu": cpu, "bf16": bf16, "selected_policy_text": f"{docked} / {crashed}",
            "selected_policy": {"docked": docked, "crashed": crashed}}


def test_candidate_pairs_with_the_recipe_run_of_its_seed_on_the_same_kind_of_machine():
    recipe = [row("recipe-seed44", 44, 0.959, 0.040), row("recipe-seed44", 44, 0.949, 0.038, ZEN5, True),
              row("recipe-seed45", 45, 0.976, 0.023), row("recipe-seed46", 46, 0.982, 0.010)]
    cand = [row("c-seed44", 44, 0.946, 0.019), row("c-seed45", 45, 0.970, 0.006), row("c-seed47", 47, 0.99, 0.0)]
    md, pairs = table.against_recipe(cand, recipe)
    assert [(p["seed"], p["recipe"]) for p in pairs] == [(44, "recipe-seed44"), (45, "recipe-seed45")]
    d = [p["crashed_diff"] for p in pairs]
    assert d == pytest.approx([0.019 - 0.040, 0.006 - 0.023])  # the Zen 3 fp32 row of seed 44, not Zen 5's
    half = stats.t.ppf(0.975, 1) * stats.tstd(d) / math.sqrt(2)  # the paired t-interval over seeds
    m = sum(d) / 2
    assert f"crashed {100 * m:+.1f} points [{100 * (m - half):+.1f}, {100 * (m + half):+.1f}]" in md
    assert table.against_recipe([row("c-seed49", 49, 0.9, 0.0)], recipe)[1] == []


def test_overrides_are_read_from_the_commands_and_must_agree():
    cmd = "dockbench train --out runs/m-seed{} seed={} logging.progress_bar=false env.shaping.geodesic_margin=20.0"
    assert table._overrides([cmd.format(44, 44), cmd.format(45, 45)]) == ["env.shaping.geodesic_margin=20.0"]
    with pytest.raises(ValueError, match="different overrides"):
        table._overrides([cmd.format(44, 44), cmd.format(45, 45).replace("20.0", "25.0")])
