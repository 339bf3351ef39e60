"""Controllers from outside dockbench (bench.controllers): the --policy / --tree grammar, each
accepted form scored like our own controllers, an SB3 PPO zip with its VecNormalize statistics,
the examples, and bad input refused before any simulation with a clear message, exit code 2
and no files written, through evaluate, distill, benchmark and matrix."""

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import json  # noqa: E402
import pickle  # noqa: E402
import re  # noqa: E402
import shutil  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from bench import cli  # noqa: E402
from bench import controllers  # noqa: E402
from bench import distill  # noqa: E402
from bench import matrix as mx  # noqa: E402
from bench import rollouts  # noqa: E402
from bench import table1  # noqa: E402
from bench.scripted import ScriptedDockingController  # noqa: E402
from envs.batched import AsvDockingVectorEnv  # noqa: E402

ENV = "AsvDocking-v0"
# A tiny distillation (as tests/bench/test_matrix.py's): seconds, not minutes.
DISTILL = ['env_kwargs={"max_episode_steps": 60}', "n_random=300", "rollout_starts=3", "starts_per_round=3",
           "heldout_starts=2", "check_starts=0", "cut=50", "batch=8", 'tree={"max_leaves": 4, "min_samples_leaf": 10}']

CONTROLLERS = '''
import numpy as np

def shape(obs):
    return np.zeros((len(obs), 3))

def nan(obs):
    a = np.zeros((len(obs), 5))
    a[-1, 2] = np.nan
    return a

def big(obs):
    return np.full((len(obs), 5), 1.5)

def eight(obs):  # right only for a batch of 8
    return np.zeros((8, 5))

def boom(obs):
    raise RuntimeError("boom")

def make():
    return 42

def two(a, b):
    return a

def half(obs):
    return np.full((len(obs), 5), 0.5, dtype=np.float32)

def make_half():
    return half

class Pilot:
    """predict(obs) → actions."""
    def predict(self, obs):
        return np.tanh(np.asarray(obs, dtype=np.float64)[:, :5] / 100.0)

class SB3Like:
    """SB3's signature: (actions, state), stochastic unless deterministic=True."""
    def predict(self, obs, state=None, episode_start=None, deterministic=False):
        return np.full((len(obs), 5), 0.25 if deterministic else -0.25), state

def pilot_factory():
    return Pilot()

class Later:
    """Right on the probe (its first two calls), NaN from the fourth call on: fails mid-run."""
    def __init__(self):
        self.calls = 0
    def __call__(self, obs):
        self.calls += 1
        return np.full((len(obs), 5), np.nan if self.calls > 3 else 0.0)

class BadTree:
    def predict(self, X):
        return np.zeros((len(X), 4))

class LinearTree:
    """A tree-like object: predict(X) → (n, 5) normalised actions."""
    def predict(self, X):
        return np.tanh(np.asarray(X)[:, :5] / 50.0)

tree = LinearTree()
'''


@pytest.fixture(scope="session")
def examples(repo):
    """The checkout's examples/ folder (the examples are not package data)."""
    return repo / "examples"


@pytest.fixture(scope="session")
def example_ctl(examples):
    """The --policy spec of the README's example controller."""
    return f"{examples / 'my_controller.py'}:controller"


@pytest.fixture(scope="module")
def ctl_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("controllers")
    (d / "ctl.py").write_text(CONTROLLERS)
    (d / "broken.py").write_text("import numpy as np\nimport nonexistent_dep_xyz  # not installed\n\n"
                                 "def controller(obs):\n    return obs\n")
    return d


@pytest.fixture
def no_simulation(monkeypatch):
    """Any step of the batched env fails the test: what is refused must be refused before one."""
    def step(self, actions):
        raise AssertionError("a simulation step ran")

    monkeypatch.setattr(AsvDockingVectorEnv, "step", step)


def _empty(folder: Path) -> bool:
    return not folder.exists() or not any(folder.rglob("*"))


# ----------------------------------------------------------------------------- grammar and forms
def test_spec_grammar(tmp_path):
    assert controllers.parse("scripted") == ("scripted", "scripted", None)
    assert controllers.parse("sb3:runs/a/ppo.zip") == ("sb3", "runs/a/ppo.zip", None)
    assert controllers.parse("runs/a/PPO.ZIP") == ("sb3", "runs/a/PPO.ZIP", None)
    assert controllers.parse("agents/trained/policy.pt") == ("file", "agents/trained/policy.pt", None)
    assert controllers.parse("runs/missing.pt") == ("file", "runs/missing.pt", None)
    assert controllers.parse("pkg.mod:obj.make") == ("module", "pkg.mod", "obj.make")
    assert controllers.parse("dir/my_ctl.py:controller") == ("pyfile", "dir/my_ctl.py", "controller")
    odd = tmp_path / "we:ird.pt"  # an existing file is a policy file, whatever its name holds
    odd.write_text("x")
    assert controllers.parse(str(odd))[0] == "file"
    for bad, match in (("dir/ctl.py", "without an attribute"), ("a b:c", "neither a module name"),
                       ("x.py:1a", "not an attribute name")):
        with pytest.raises(controllers.ControllerError, match=match):
            controllers.parse(bad)
    assert controllers.is_external("m:f") and controllers.is_external("a.zip") and controllers.is_external("a b:c")
    assert not controllers.is_external("scripted") and not controllers.is_external("agents/trained/policy.pt")


def test_every_form_loads_and_acts_as_its_rules_say(ctl_dir, examples):
    obs = controllers.probe_observations(ENV)
    assert obs.shape == (controllers.PROBE_STARTS, 9) and obs.dtype == np.float32
    assert len(np.unique(obs[:, 0])) == len(obs)  # one row per start
    f = lambda name: f"{ctl_dir / 'ctl.py'}:{name}"
    expect = np.tanh(obs.astype(np.float64)[:, :5] / 100.0).astype(np.float32)
    for spec, kind, want in ((f("half"), "callable", np.full((8, 5), 0.5)), (f("make_half"), "callable", 0.5),
                             (f("Pilot"), "predict", expect), (f("pilot_factory"), "predict", expect),
                             (f("SB3Like"), "predict", 0.25)):  # deterministic=True, the tuple's first item
        ctl, info = controllers.load(spec, ENV)
        assert info["kind"] == kind and info["policy"] == spec and info["env_id"] is None, spec
        np.testing.assert_array_equal(ctl(obs), np.broadcast_to(np.float32(want), (8, 5)))
        again = pickle.loads(pickle.dumps(ctl))  # how a worker process gets it: loaded again from the spec
        np.testing.assert_array_equal(again(obs), ctl(obs))
    # the example's factory is the scripted baseline itself
    ctl, _ = controllers.load(f"{examples / 'my_controller.py'}:scripted", ENV)
    import envs
    from envs.docking import AsvDockingEnv

    env = AsvDockingEnv(**envs.VARIANTS[ENV])
    np.testing.assert_array_equal(ctl(obs), ScriptedDockingController(env.sim.model)(obs))
    env.close()
    teacher, info = rollouts.load_teacher(f("Pilot"), ENV)  # what every command calls
    assert info["kind"] == "predict" and isinstance(teacher, controllers.ExternalController)


def test_module_spec_from_the_current_folder_and_in_worker_processes(tmp_path, monkeypatch, sset):
    (tmp_path / "my_pilot_mod.py").write_text(CONTROLLERS)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "path", [p for p in sys.path if p not in ("", str(tmp_path))])
    ctl, info = rollouts.load_teacher("my_pilot_mod:Pilot", ENV)
    assert info["kind"] == "predict" and info["source"] == str(tmp_path / "my_pilot_mod.py")
    kw = {**sset.env_kwargs, "max_episode_steps": 30}
    one = rollouts.run(ENV, sset.starts[:3], ctl, batch=3, env_kwargs=kw, workers=1)
    two = rollouts.run(ENV, sset.starts[:3], ctl, batch=3, env_kwargs=kw, workers=2)  # pickled by spec
    rollouts.shutdown_pool()
    assert one.digest() == two.digest()


# ----------------------------------------------------------------------------- scored like ours
def test_example_controller_is_scored_like_a_direct_run(tmp_path, sset, capsys, examples, example_ctl):
    out = tmp_path / "eval"
    assert cli.main(["evaluate", "--policy", example_ctl, "--episodes", "3", "--out", str(out), "--workers", "1",
                     "--save-rollouts"]) == 0
    sc = json.loads((out / "scores.json").read_text())
    assert sc["episodes"] == 3 and sc["provenance"]["starts_sha256"] == sset.sha256
    assert sc["provenance"]["policy"] == example_ctl and "docked" in (out / "scores.md").read_text()
    saved = rollouts.Rollouts.load(out / "rollouts_policy.npz")
    import importlib.util

    spec = importlib.util.spec_from_file_location("my_controller_direct", examples / "my_controller.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    direct = rollouts.run(ENV, sset.starts[:3], mod.controller, env_kwargs=sset.env_kwargs, drive_name="policy")
    assert saved.digest() == direct.digest()  # the same starts, the same episodes, bit for bit
    rates = sc["policy"]
    assert rates["docked"] == int(np.sum(direct.outcome_names() == "docked"))


def test_tree_spec_scores_as_the_same_tree_from_its_file(tmp_path, ctl_dir, sset, example_ctl):
    from lmt import LinearModelTree

    ro = rollouts.run(ENV, sset.starts[:2], controllers.load(example_ctl, ENV)[0], env_kwargs=sset.env_kwargs)
    tree = LinearModelTree(max_leaves=4, min_samples_leaf=20, random_state=0,
                           output_names=list(rollouts.ACTION_OUTPUTS))
    tree.fit(ro.obs.astype(np.float64), ro.actions.astype(np.float64))
    tree.save(tmp_path / "tree.json")
    (tmp_path / "tree_mod.py").write_text(f"from lmt import LinearModelTree\n"
                                          f"tree = LinearModelTree.load({str(tmp_path / 'tree.json')!r})\n")
    common = ["--policy", example_ctl, "--episodes", "2", "--workers", "1", "--cut", "300"]
    assert rollouts.main([*common, "--tree", str(tmp_path / "tree.json"), "--out", str(tmp_path / "a")]) == 0
    assert rollouts.main([*common, "--tree", f"{tmp_path / 'tree_mod.py'}:tree", "--out", str(tmp_path / "b")]) == 0
    a, b = (json.loads((tmp_path / d / "scores.json").read_text()) for d in "ab")
    for d in (a, b):
        d.pop("provenance"), d.pop("timing_s")
    assert a == b
    # a tree-like object of one's own, beside and driving
    assert rollouts.main([*common, "--tree", f"{ctl_dir / 'ctl.py'}:tree", "--out", str(tmp_path / "c")]) == 0
    assert "tree_trajectories" in json.loads((tmp_path / "c" / "scores.json").read_text())


# ----------------------------------------------------------------------------- SB3
@pytest.fixture(scope="module")
def sb3_model(tmp_path_factory):
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    from agents.sb3_adapter import AsvDockingSB3VecEnv

    d = tmp_path_factory.mktemp("sb3")
    venv = VecNormalize(AsvDockingSB3VecEnv(2, ENV, seed=0), norm_obs=True, norm_reward=False)
    model = PPO("MlpPolicy", venv, n_steps=64, batch_size=64, n_epochs=1, seed=0, device="cpu", verbose=0)
    model.learn(total_timesteps=256)
    model.save(d / "ppo.zip")
    venv.save(d / "ppo_vecnormalize.pkl")
    venv.close()
    return d / "ppo.zip", model, venv


def test_sb3_zip_loads_with_its_vecnormalize_statistics(sb3_model, tmp_path):
    from agents.sb3_adapter import SB3Policy

    path, model, venv = sb3_model
    obs = controllers.probe_observations(ENV)
    want = model.predict(venv.normalize_obs(obs), deterministic=True)[0]
    for spec in (f"sb3:{path}", str(path)):
        ctl, info = rollouts.load_teacher(spec, ENV)
        assert info["kind"] == "sb3" and info["sb3_vecnormalize"] == str(path.with_name("ppo_vecnormalize.pkl"))
        np.testing.assert_allclose(ctl(obs), want, rtol=0, atol=1e-6)
        np.testing.assert_allclose(pickle.loads(pickle.dumps(ctl))(obs), want, rtol=0, atol=1e-6)
    raw = SB3Policy(path, vecnormalize=False)
    assert raw.info["vecnormalize"] is None
    np.testing.assert_allclose(raw(obs), model.predict(obs, deterministic=True)[0], rtol=0, atol=1e-6)
    other = tmp_path / "zoo"  # rl-baselines3-zoo's name for the statistics
    other.mkdir()
    shutil.copy(path, other / "best_model.zip")
    shutil.copy(path.with_name("ppo_vecnormalize.pkl"), other / "vecnormalize.pkl")
    ctl, info = controllers.load(f"sb3:{other / 'best_model.zip'}", ENV)
    assert info["sb3_vecnormalize"] == str(other / "vecnormalize.pkl")
    np.testing.assert_allclose(ctl(obs), want, rtol=0, atol=1e-6)
    (other / "vecnormalize.pkl").unlink()
    assert controllers.load(f"sb3:{other / 'best_model.zip'}", ENV)[1]["sb3_vecnormalize"] is None


def test_sb3_zip_is_scored_through_the_cli(sb3_model, tmp_path, sset):
    path, _, _ = sb3_model
    out = tmp_path / "eval"
    assert cli.main(["evaluate", "--policy", f"sb3:{path}", "--episodes", "2", "--out", str(out),
                     "--workers", "1", "--save-rollouts"]) == 0
    sc = json.loads((out / "scores.json").read_text())
    assert sc["episodes"] == 2
    ro = rollouts.Rollouts.load(out / "rollouts_policy.npz")
    ctl, _ = controllers.load(f"sb3:{path}", ENV)
    np.testing.assert_allclose(ro.actions[:50], ctl(ro.obs[:50]), rtol=0, atol=1e-6)
    np.testing.assert_array_equal(ro.starts, sset.starts[:2])


# ----------------------------------------------------------------------------- refused
BAD = [
    ("ctl.py:shape", r"shape \(8, 3\) for observations of shape \(8, 9\).*\[-1, 1\]"),
    ("ctl.py:nan", r"NaN or infinite actions \(in rows \[7\] of 8\).*\[-1, 1\]"),
    ("ctl.py:big", r"outside the allowed range \[-1, 1\]: min 1\.5, max 1\.5 .*f1 = 1\.5"),
    ("ctl.py:eight", r"shape \(8, 5\) for observations of shape \(1, 9\)"),
    ("ctl.py:boom", r"raised RuntimeError: boom \(.*ctl\.py, line \d+\).*start set"),
    ("ctl.py:make", r"what its factory returned\) is an int"),
    ("ctl.py:two", r"taking \(a, b\)"),
    ("ctl.py:contoller", r"ctl\.py has no attribute 'contoller' \(it has: .*Pilot"),
    ("broken.py:controller", r"importing .*broken\.py failed: ModuleNotFoundError: No module named "
                             r"'nonexistent_dep_xyz' \(.*broken\.py, line 2\)"),
    ("missing.py:controller", r"no Python file .*missing\.py"),
    ("no_such_module_xyz:controller", r"no module named 'no_such_module_xyz'"),
    ("json:no_such_attribute", r"module 'json' .* has no attribute 'no_such_attribute'"),
    ("sb3:missing.zip", r"no SB3 model file"),
    ("garbage.zip", r"not a loadable Stable-Baselines3 PPO zip"),
]


def _spec(ctl_dir, spec):
    """Files of the table in ``ctl_dir``; module names as they are."""
    if spec.startswith("sb3:"):
        return f"sb3:{ctl_dir / spec[4:]}"
    return str(ctl_dir / spec) if spec.split(":")[0].endswith((".py", ".zip")) else spec


@pytest.mark.parametrize("spec,match", BAD, ids=[b[0] for b in BAD])
def test_bad_policy_is_refused_before_any_simulation(spec, match, ctl_dir, tmp_path, capsys, no_simulation):
    (ctl_dir / "garbage.zip").write_bytes(b"not a zip")
    if spec.endswith(".zip"):
        pytest.importorskip("stable_baselines3")
    out = tmp_path / "out"
    assert cli.main(["evaluate", "--policy", _spec(ctl_dir, spec), "--episodes", "2", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("dockbench evaluate: --policy ") and re.search(match, err), err
    assert _empty(out)


def test_bad_tree_is_refused_before_any_simulation(ctl_dir, tmp_path, capsys, no_simulation, example_ctl):
    out = tmp_path / "out"
    for tree, match in ((f"{ctl_dir / 'ctl.py'}:BadTree", r"predict returned shape \(8, 4\) for X of shape \(8, 9\)"),
                        (f"{ctl_dir / 'ctl.py'}:half", r"is a function .*not an object with predict\(X\)"),
                        (f"{ctl_dir / 'ctl.py'}:nothing", "has no attribute 'nothing'")):
        assert rollouts.main(["--policy", example_ctl, "--tree", tree, "--episodes", "2", "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert err.startswith("dockbench evaluate: --tree ") and re.search(match, err), err
        assert _empty(out)


def test_a_controller_failing_mid_run_ends_it_with_the_message_and_no_files(ctl_dir, tmp_path, capsys):
    out = tmp_path / "out"
    assert cli.main(["evaluate", "--policy", f"{ctl_dir / 'ctl.py'}:Later", "--episodes", "2", "--out", str(out),
                     "--workers", "1"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("dockbench evaluate: --policy ") and "NaN or infinite actions" in err, err
    assert _empty(out)


def test_distill_benchmark_and_matrix_refuse_bad_controllers_and_write_nothing(ctl_dir, tmp_path, capsys,
                                                                             no_simulation):
    bad = f"{ctl_dir / 'ctl.py'}:big"
    assert distill.main(["--policy", bad, "--out", str(tmp_path / "d"), *DISTILL]) == 2
    assert capsys.readouterr().err.startswith("dockbench distill: --policy ")
    assert table1.main(["--policy", bad, "--quick", "--out", str(tmp_path / "b" / "bench.md")]) == 2
    assert "outside the allowed range [-1, 1]" in capsys.readouterr().err
    assert mx.main(["--name", "m", "--root", str(tmp_path / "m"), "--policy", f"{ctl_dir / 'broken.py'}:controller",
                    "--n", "2"]) == 2
    assert "nonexistent_dep_xyz" in capsys.readouterr().err
    assert _empty(tmp_path)


# ----------------------------------------------------------------------------- the other commands
def test_distill_benchmark_and_matrix_take_a_controller_spec(tmp_path, example_ctl):
    assert distill.main(["--policy", example_ctl, "--out", str(tmp_path / "d"), "--workers", "1", *DISTILL, "rounds=1"]) == 0
    teacher = json.loads((tmp_path / "d" / "config.json").read_text())["teacher"]
    assert teacher["policy"] == example_ctl and teacher["kind"] == "callable" and teacher["source_sha256"]
    assert (tmp_path / "d" / "tree_001.json").exists()

    out = tmp_path / "b" / "bench.md"
    assert table1.main(["--policy", example_ctl, "--quick", "--out", str(out), "--workers", "1"]) == 0
    assert "my_controller.py:controller" in out.read_text()
    runs = [p.name for p in (tmp_path / "b" / "bench").iterdir() if p.name.startswith("run_")]
    assert runs == [f"run_{controllers.tag(example_ctl)}"] and runs[0].startswith("run_controller_")

    sets = [x for kv in DISTILL for x in ("--set", kv)]
    assert mx.main(["--name", "m", "--root", str(tmp_path / "m"), "--policy", example_ctl, "--leaves", "4", "--rounds", "0",
                    "--seeds", "0", "--min-samples-leaf", "10", "--n", "2", "--cut", "50", "--batch", "8",
                    "--workers", "1", *sets]) == 0
    rows = mx.read_cells(tmp_path / "m" / "m" / "cells.csv")
    assert len(rows) == 1 and rows[0]["policy"] == example_ctl


def test_sb3_example_trains_saves_and_scores(tmp_path, capsys, examples):
    pytest.importorskip("stable_baselines3")
    import importlib.util

    spec = importlib.util.spec_from_file_location("sb3_ppo_example", examples / "sb3_ppo.py")
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    assert "dockbench evaluate --policy sb3:runs/sb3_ppo/ppo.zip --episodes 20" in example.__doc__
    assert example.main(["--out", str(tmp_path), "--steps", "256", "--episodes", "2"]) == 0
    rollouts.shutdown_pool()
    assert (tmp_path / "ppo.zip").is_file() and (tmp_path / "ppo_vecnormalize.pkl").is_file()
    sc = json.loads((tmp_path / "eval" / "scores.json").read_text())
    assert sc["episodes"] == 2 and sc["provenance"]["policy"] == f"sb3:{tmp_path / 'ppo.zip'}"
    assert "dockbench evaluate --policy examples/my_controller.py:controller --episodes 20" in \
        (examples / "my_controller.py").read_text()
