"""The typed env overrides of TrainConfig: env.kwargs (DockingOverrides), env.task (TaskWeights)
and env.shaping (ShapingParams): saved configs load and round-trip, overrides merge or set one
field, and bad names or values are ValueErrors naming what is allowed."""

import dataclasses
import json
import typing
from pathlib import Path

import pytest
import torch

from agents.config import DockingOverrides, TaskWeights, TrainConfig, quick_config
from agents.shaping import ShapingParams
from agents.train import resolve_config

ROOT = Path(__file__).resolve().parents[2]
# The shipped run and the recipe reruns (runs/ is not committed: those present are checked too).
CONFIG_FILES = [ROOT / "agents/trained/config.json", *sorted(ROOT.glob("runs/recipe-seed4*/config.json"))]
POLICY_FILES = [ROOT / "agents/trained/policy.pt",
                *sorted(p for run in ROOT.glob("runs/recipe-seed4*") for p in
                        [*run.glob("*policy.pt"), *run.glob("checkpoints/ckpt_*.pt")])]

# The recipe's shaping as it was written before ShapingParams was the field's type.
RECIPE_SHAPING = {"offset": 0.0, "k_dist": 0.0, "k_heading": 1.0, "k_speed": 0.5, "length": 20.0,
                  "k_near": 0.4, "near_length": 15.0, "k_obstacle": 2.0, "obstacle_length": 5.0,
                  "k_linger": 0.03, "linger_length": 20.0, "k_closing": 0.1, "closing_time": 10.0,
                  "k_geodesic": 0.2, "geodesic_margin": 30.0, "geodesic_penalty": 2.0,
                  "geodesic_margin_kinds": "pier", "geodesic_line_of_sight": 1}


def _roundtrip(data: dict) -> TrainConfig:
    cfg = TrainConfig.from_dict(data)
    assert TrainConfig.from_dict(cfg.to_dict()) == cfg
    assert TrainConfig.from_dict(json.loads(cfg.to_json())) == cfg
    return cfg


@pytest.mark.parametrize("path", CONFIG_FILES, ids=lambda p: str(p.relative_to(ROOT)))
def test_saved_config_files_load_and_round_trip(path):
    cfg = _roundtrip(json.loads(path.read_text()))
    cfg.validate()
    assert cfg.env.shaping == ShapingParams(**RECIPE_SHAPING) == TrainConfig().env.shaping
    assert cfg.env.task == TrainConfig().env.task and cfg.env.kwargs == DockingOverrides()


@pytest.mark.parametrize("path", POLICY_FILES, ids=lambda p: str(p.relative_to(ROOT)))
def test_configs_inside_policy_and_checkpoint_files_load_and_round_trip(path):
    cfg = _roundtrip(torch.load(path, weights_only=False)["config"])
    assert cfg.env.shaping == ShapingParams(**RECIPE_SHAPING)


def test_defaults_and_quick_config_round_trip_with_the_same_json_shape():
    for cfg in (TrainConfig(), quick_config()):
        d = _roundtrip(cfg.to_dict()).to_dict()
        assert all(isinstance(d["env"][k], dict) for k in ("kwargs", "task", "shaping"))
    d = quick_config().to_dict()["env"]
    assert d["kwargs"] == {"max_episode_steps": 200}  # only the fields set
    assert d["task"] == {"c_proximity": 0.01, "c_progress": 0.0}
    assert d["shaping"] == {**dataclasses.asdict(ShapingParams()), **RECIPE_SHAPING}  # every weight


def test_old_forms_keep_their_meaning():
    """{} shaping = none; a partial shaping object takes ShapingParams' defaults for the rest
    (not the recipe's); {} task and kwargs = the env's values; ranges load from JSON lists."""
    c = TrainConfig.from_dict({"env": {"shaping": {}, "task": {}, "kwargs": {}}})
    assert c.env.shaping == ShapingParams() and not c.env.shaping.active
    assert c.env.task.overrides() == {} and c.env.kwargs.overrides() == {}
    c = TrainConfig.from_dict({"env": {"shaping": {"k_linger": 0.03, "linger_length": 20.0}}})
    assert c.env.shaping == ShapingParams(k_linger=0.03, linger_length=20.0)
    c = _roundtrip({"env": {"env_id": "AsvDocking-v0", "kwargs": {
        "wind_speed_range": [0, 10], "wind_direction_range": [-3.0, 3.0], "max_episode_steps": 800.0}}})
    assert c.env.kwargs.overrides() == {"wind_speed_range": (0.0, 10.0), "wind_direction_range": (-3.0, 3.0),
                                        "max_episode_steps": 800}
    assert c.to_dict()["env"]["kwargs"]["wind_speed_range"] == [0.0, 10.0]
    c.validate()


def test_command_line_overrides_merge_or_set_one_field():
    base = TrainConfig()
    c = base.override(['env.shaping={"k_linger": 0.05}', 'env.task={"r_crashed": -100}',
                       'env.kwargs={"max_start_distance": 150}'])
    assert c.env.shaping == dataclasses.replace(base.env.shaping, k_linger=0.05)  # merged, not replaced
    assert c.env.task.overrides() == {"c_proximity": 0.01, "c_progress": 0.0, "r_crashed": -100.0}
    assert c.env.kwargs.overrides() == {"max_start_distance": 150.0}
    dotted = base.override(["env.shaping.k_linger=0.05", "env.task.r_crashed=-100", "env.kwargs.max_start_distance=150"])
    assert dotted == c
    assert base.override(["env.task.c_proximity=null"]).env.task.overrides() == {"c_progress": 0.0}  # back to the env's
    assert base.override(['env.shaping={}']) == base  # {} merges nothing


def test_config_file_replaces_kwargs_and_task_and_merges_shaping(tmp_path):
    f = tmp_path / "c.json"
    f.write_text(json.dumps({"env": {"task": {"r_crashed": -100}, "kwargs": {"max_start_distance": 150},
                                     "shaping": {"k_linger": 0.05}}}))
    c = resolve_config(False, str(f))
    assert c.env.task.overrides() == {"r_crashed": -100.0}
    assert c.env.kwargs.overrides() == {"max_start_distance": 150.0}
    assert c.env.shaping == dataclasses.replace(TrainConfig().env.shaping, k_linger=0.05)


@pytest.mark.parametrize("bad, match", [
    ("env.shaping.k_lingr=1", r"unknown field 'k_lingr'; allowed: \[.*'k_linger'"),
    ('env.shaping={"k_lingr": 1}', r"env.shaping: unknown fields \['k_lingr'\]; allowed: \[.*'k_linger'"),
    ("env.task.position_tolerance=1", r"unknown field 'position_tolerance'; allowed: \[.*'r_crashed'"),
    ('env.task={"heading_tolerance": 1}', r"env.task: unknown fields \['heading_tolerance'\]"),
    ('env.kwargs={"task": {}}', r"env.kwargs: unknown fields \['task'\]; allowed: \[.*'max_episode_steps'"),
    ("env.kwargs.max_episode_step=5", r"unknown field 'max_episode_step'; allowed: \[.*'max_episode_steps'"),
    ("env.shaping.k_linger=-1", "shaping k_linger must be >= 0"),
    ('env.shaping.k_linger="lots"', "env.shaping.k_linger must be a number"),
    ("env.task.c_time=-1", "env.task: DockingTask.c_time must be >= 0"),
    ('env.task.r_docked="big"', "env.task.r_docked must be a number"),
    ("env.kwargs.max_episode_steps=1.5", "env.kwargs.max_episode_steps must be an integer"),
    ("env.kwargs.wind_speed_range=[1]", "env.kwargs.wind_speed_range must be a list of 2 values"),
    ("env.kwargs.berth=null", "env.kwargs.berth: null is ambiguous"),
    ("env.shaping=3", "env.shaping must be a JSON object"),
])
def test_bad_overrides_name_the_field_and_the_allowed_values(bad, match):
    with pytest.raises(ValueError, match=match):
        TrainConfig().override([bad])


@pytest.mark.parametrize("bad, match", [
    ("env.kwargs.max_start_distance=900", "env.kwargs = {'max_start_distance': 900.0} is invalid for AsvDocking-v0: "
                                          "max_start_distance .* max_berth_distance"),
    ('env.kwargs.berth="nope"', "berth must be None .* or one of"),
    ('env.kwargs.actuator_fault="melted"', "actuator_fault must be one of"),
    ("env.kwargs.wind_speed_range=[0, 5]", "wind_speed_range and wind_direction_range go together"),
    ("collector.env_physics=numba", "collector.env_physics = 'numba' is invalid; allowed: auto, plugin, kernel"),
    ("collector.impl=sync", "collector.impl = 'sync' is invalid; allowed: lean, torchrl"),
])
def test_kwargs_are_checked_against_the_variants_docking_config(bad, match):
    cfg = TrainConfig().override([bad])
    with pytest.raises(ValueError, match=match):
        cfg.validate()


def test_typed_fields_are_required_in_python():
    cfg = TrainConfig()
    cfg.env.shaping = {"k_linger": 0.03}
    with pytest.raises(ValueError, match="env.shaping .* allowed: a ShapingParams"):
        cfg.validate()


def test_override_fields_mirror_the_env_dataclasses():
    """DockingOverrides: every DockingConfig field but the task, same type, None = unset;
    TaskWeights: DockingTask's reward weights, without the tolerances and the operating area."""
    from envs.episodes import DockingConfig
    from envs.task import DockingTask

    env_hints = typing.get_type_hints(DockingConfig)
    own = typing.get_type_hints(DockingOverrides)
    names = [f.name for f in dataclasses.fields(DockingOverrides)]
    assert names == [f.name for f in dataclasses.fields(DockingConfig) if f.name != "task"]
    for name in names:
        assert own[name] == env_hints[name] | None or own[name] == env_hints[name], name
    assert DockingOverrides.nullable == tuple(n for n in names if type(None) in typing.get_args(env_hints[n]))
    tolerances = {"position_tolerance", "heading_tolerance", "speed_tolerance", "max_berth_distance"}
    assert [f.name for f in dataclasses.fields(TaskWeights)] == [
        f.name for f in dataclasses.fields(DockingTask) if f.name not in tolerances]
    assert TaskWeights(c_proximity=0.01, c_progress=0.0).overrides() == {"c_progress": 0.0, "c_proximity": 0.01}
