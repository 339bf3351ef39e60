"""bench.rollouts (the evaluator behind ``dockbench evaluate``) against the single env, its
batching and storage, and the Table I scores against hand-computed numbers."""

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import json  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402

import envs  # noqa: E402
from bench import rollouts  # noqa: E402
from bench import scores  # noqa: E402
from bench.scripted import ScriptedDockingController  # noqa: E402
from envs.docking import AsvDockingEnv  # noqa: E402
from lmt import LinearModelTree  # noqa: E402

ENV = "AsvDocking-v0"
# Fixed starts where the scripted controller docks (9, step 416), crashes (24, step 93) and,
# cut at 420 steps, times out (6) in the current env (the equality holds whatever they do).
IDX = [9, 24, 6]
SHORT = 420


@pytest.fixture(scope="module")
def policy(steering_policy):
    """A steering policy (tests/bench/conftest.py), its weights drawn from torch seed 0."""
    return steering_policy(0)


def _kwargs(sset, steps):
    kw = dict(sset.env_kwargs)
    kw["max_episode_steps"] = steps
    return kw


def _single(start, controller, steps):
    env = AsvDockingEnv(max_episode_steps=steps)
    obs, info = env.reset(options={"start": start})
    rec = {"obs": [obs], "act": [], "pose": [info["start"][:3].copy()], "ret": 0.0}
    while True:
        a = controller(obs[None])[0]
        rec["act"].append(a)
        obs, r, term, trunc, info = env.step(a)
        rec["ret"] += r
        rec["pose"].append(info["pose"].copy())
        if term or trunc:
            break
        rec["obs"].append(obs)
    env.close()
    rec["outcome"], rec["steps"], rec["final_obs"] = info["outcome"], info["steps"], obs
    return rec


def test_outcomes_and_trajectories_equal_the_single_env(sset):
    """Scripted controller (row-wise float64, no batch effects): bit-identical episodes, with the
    start queue reusing vessel slots (batch 2 for 3 starts)."""
    ctl = ScriptedDockingController(AsvDockingEnv().sim.model)
    st = sset.starts[IDX]
    ro = rollouts.run(ENV, st, ctl, batch=2, env_kwargs=_kwargs(sset, SHORT), drive_name="scripted")
    names = ro.outcome_names()
    assert len(set(names)) >= 2  # the starts exercise more than one way to end
    for e, start in enumerate(st):
        ref = _single(start, ctl, SHORT)
        rows = ro.rows(e)
        assert names[e] == ref["outcome"] and ro.steps[e] == ref["steps"]
        np.testing.assert_array_equal(ro.obs[rows], np.array(ref["obs"]))
        np.testing.assert_array_equal(ro.actions[rows], np.array(ref["act"]))
        np.testing.assert_array_equal(ro.final_obs[e], ref["final_obs"])
        np.testing.assert_allclose(ro.path(e), np.array(ref["pose"]), atol=1e-4)  # float32 storage
        assert ro.returns[e] == pytest.approx(ref["ret"], abs=1e-9)
    assert ro.meta["vessel_steps"] >= ro.offsets[-1] and ro.meta["drive"] == "scripted"


def test_policy_outcomes_equal_the_single_env(sset, policy):
    st = sset.starts[[0, 1, 2]]
    ro = rollouts.run(ENV, st, policy, batch=3, env_kwargs=_kwargs(sset, 60), drive_name="policy")
    for e, start in enumerate(st):
        ref = _single(start, policy, 60)
        assert ro.outcome_names()[e] == ref["outcome"] and ro.steps[e] == ref["steps"]
        # the policy's rows do not depend on the batch (agents.inference): the same bits
        np.testing.assert_array_equal(ro.obs[ro.rows(e)], np.array(ref["obs"]))
        np.testing.assert_array_equal(ro.actions[ro.rows(e)], np.array(ref["act"]))
    assert np.abs(ro.actions).max() > 0.5  # the policy really steers


def _tree(ro, target="action", leaves=8):
    y = rollouts.targets_from_actions(ro.actions, target)
    return LinearModelTree(max_leaves=leaves, random_state=0, output_names=list(rollouts.output_names(target))).fit(
        ro.obs.astype(np.float64), y)


def test_batching_and_beside_do_not_change_episodes(sset, policy, tmp_path):
    kw = _kwargs(sset, 50)
    st = sset.starts[:5]
    base = rollouts.run(ENV, st, policy, batch=5, env_kwargs=kw, drive_name="policy")
    tree = rollouts.TreeController(_tree(base))
    a = rollouts.run(ENV, st, tree, policy, batch=1, env_kwargs=kw, drive_name="tree", beside_name="policy")
    b = rollouts.run(ENV, st, tree, policy, batch=3, env_kwargs=kw, drive_name="tree", beside_name="policy")
    for k in ("offsets", "outcome", "returns", "obs", "pose", "actions", "reward", "final_obs"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k), err_msg=k)
    np.testing.assert_array_equal(a.beside, b.beside)  # the policy's rows do not depend on the batch
    np.testing.assert_array_equal(a.actions, tree(a.obs))  # the tree drove
    np.testing.assert_array_equal(a.beside, policy(a.obs))  # the policy labelled its states
    # the tree beside the policy: same trajectory as the policy alone, tree predicted on it
    c = rollouts.run(ENV, st, policy, tree, batch=2, env_kwargs=kw, drive_name="policy", beside_name="tree")
    np.testing.assert_array_equal(c.obs, base.obs)
    np.testing.assert_array_equal(c.beside, rollouts.relabel(base, tree, "tree").beside)
    # storage round trip
    c.save(tmp_path / "r.npz")
    d = rollouts.Rollouts.load(tmp_path / "r.npz")
    for k in ("starts", "offsets", "outcome", "obs", "pose", "actions", "beside", "final_pose"):
        np.testing.assert_array_equal(getattr(c, k), getattr(d, k), err_msg=k)
    assert d.meta["drive"] == "policy" and d.meta["beside"] == "tree"
    assert d.meta["env_kwargs"]["max_episode_steps"] == 50
    assert np.array_equal(d.step_index[d.rows(1)], np.arange(d.steps[1]))


def test_batch_size_and_workers_change_no_episode(sset):
    """The shipped policy from 70 fixed starts at batch 1, 3, 64 and 1000 (capped at the 70 starts)
    and on two worker processes: every outcome, observation and action bit-identical, because
    each row's forward pass is independent of the batch (agents.inference) and hulls never
    interact. Episodes are cut at 260 steps to keep the test short; the starts include ones
    where the shipped policy docks (753, 660, 872, 592, 743, 201) or crashes (281, 455, 497)
    before that, and the queue refills vessels."""
    import agents

    shipped = agents.load_policy(agents.DEFAULT_POLICY)
    kw = _kwargs(sset, 260)
    st = sset.starts[list(range(61)) + [753, 660, 872, 592, 743, 201, 281, 455, 497]]
    runs = {b: rollouts.run(ENV, st, shipped, batch=b, env_kwargs=kw, drive_name="policy") for b in (1, 3, 64, 1000)}
    runs["2 workers"] = rollouts.run(ENV, st, shipped, batch=64, env_kwargs=kw, drive_name="policy", workers=2)
    rollouts.shutdown_pool()  # not left to interpreter exit, where its manager thread finds modules gone
    base = runs[64]
    assert set(base.outcome_names()) == {"docked", "crashed", "timeout"} and base.meta["batch"] == 64
    for name, ro in runs.items():
        for k in ("offsets", "outcome", "returns", "obs", "actions", "final_obs", "final_pose"):
            np.testing.assert_array_equal(getattr(ro, k), getattr(base, k), err_msg=f"batch {name}: {k}")
        assert ro.digest() == base.digest()


def test_bad_input_and_files_raise(sset, tmp_path):
    with pytest.raises(ValueError, match="shape"):
        rollouts.run(ENV, np.zeros((3, 5)), lambda o: np.zeros((len(o), 5)))
    with pytest.raises(ValueError, match="unknown env id"):
        rollouts.run("Nope-v0", sset.starts[:1], lambda o: np.zeros((len(o), 5)))
    with pytest.raises(ValueError, match=r"shape \(1, 5\)"):
        rollouts.run(ENV, sset.starts[:1], lambda o: np.zeros((len(o), 4)), env_kwargs=_kwargs(sset, 3))
    with pytest.raises(ValueError, match="non-finite"):
        rollouts.run(ENV, sset.starts[:1], lambda o: np.full((len(o), 5), np.nan), env_kwargs=_kwargs(sset, 3))
    (tmp_path / "x.npz").write_bytes(b"junk")
    with pytest.raises(ValueError, match="rollouts file"):
        rollouts.Rollouts.load(tmp_path / "x.npz")
    with pytest.raises(ValueError, match="target"):
        rollouts.targets_from_actions(np.zeros((1, 5)), "kN")


def test_command_targets_invert_to_actions():
    rng = np.random.default_rng(0)
    a = rng.uniform(-1, 1, (100, 5))
    y = rollouts.targets_from_actions(a, "command")
    np.testing.assert_allclose(y[:, 0].max(), 100 * a[:, 0].max(), rtol=1e-12)  # kN
    np.testing.assert_allclose(y[:, 3], 90 * a[:, 3], rtol=1e-12)  # deg
    np.testing.assert_allclose(rollouts.actions_from_outputs(y, "command"), a, atol=1e-12)
    clipped = rollouts.actions_from_outputs(np.array([[3.0, -2, 0, 0, 0]]), "action")
    np.testing.assert_array_equal(clipped[0, :2], [1, -1])


# ------------------------------------------------------------------ scores
def test_fidelity_against_hand_computed_errors():
    teacher = np.zeros((4, 5))
    student = np.array([[0.5, 0, 0, 0, 0], [-0.5, 0, 0, 0, 0], [0.5, 0, 0, 0, 0], [-0.5, 0, 0, 0, 0]])
    student[:, 2] = [1.0, 1.0, 1.0, 1.0]  # f3: +50 kN each
    student[:, 3] = [0.5, -0.5, 0.0, 0.0]  # α1: +45°, -45°, 0, 0
    f = scores.fidelity(teacher, student)
    # f1 errors: +50, -35, +50, -35 kN (piecewise linear: -1 ↦ -70 kN, +1 ↦ +100 kN)
    assert f["f1"]["mae"] == pytest.approx(42.5)
    assert f["f1"]["std"] == pytest.approx(42.5)  # mean 7.5, deviations ±42.5
    assert f["f1"]["mae_pct"] == pytest.approx(100 * 42.5 / 170)
    assert f["f3"]["mae"] == pytest.approx(50.0) and f["f3"]["std"] == pytest.approx(0.0)
    assert f["f3"]["mae_pct"] == pytest.approx(50.0)  # 50 kN of a 100 kN range
    assert f["alpha1"]["mae"] == pytest.approx(22.5) and f["alpha1"]["rmse"] == pytest.approx(np.sqrt(45**2 / 2))
    assert f["alpha2"]["mae"] == 0.0 and f["max_mae_pct"] == pytest.approx(50.0)
    # the paper's own number: 15.84 kN of f1 is 9.3 % of range
    assert 100 * 15.84 / scores.ranges()[0] == pytest.approx(9.3, abs=0.05)


def _fake_run(outcomes, drive, beside_actions=None, steps=3, seed=0):
    """Rollouts built by hand (for the bookkeeping of scores, not for the evaluator)."""
    rng = np.random.default_rng(seed)
    e = len(outcomes)
    code = {"docked": 1, "crashed": 2, "timeout": 3}
    s = e * steps
    act = rng.uniform(-1, 1, (s, 5)).astype(np.float32)
    return rollouts.Rollouts(starts=np.arange(e * 6, dtype=float).reshape(e, 6), offsets=np.arange(e + 1) * steps,
                             outcome=np.array([code[o] for o in outcomes], dtype=np.int8), returns=np.zeros(e),
                             obs=np.zeros((s, 9), np.float32), pose=np.zeros((s, 3), np.float32), actions=act,
                             beside=act if beside_actions is None else beside_actions, reward=np.zeros(s, np.float32),
                             final_obs=np.zeros((e, 9), np.float32), final_pose=np.zeros((e, 3), np.float32),
                             meta={"drive": drive, "beside": "tree" if drive == "policy" else "policy", "env_id": ENV})


def test_paired_table_rates_and_markdown(tmp_path):
    p = _fake_run(["docked", "docked", "crashed", "timeout", "docked"], "policy", steps=4)
    t = _fake_run(["crashed", "docked", "crashed", "docked", "timeout"], "tree", steps=4, seed=1)
    sc = scores.score(p, t, cut=2)
    assert sc["paired"]["policy docked"] == {"tree docked": 1, "tree crashed": 1, "tree timeout": 1}
    assert sc["paired"]["policy crashed"]["tree crashed"] == 1 and sc["paired"]["policy timeout"]["tree docked"] == 1
    assert sc["policy"]["docked_rate"] == pytest.approx(0.6) and sc["tree"]["crashed_rate"] == pytest.approx(0.4)
    assert sc["crash_gap_points"] == pytest.approx(20.0)
    assert sc["policy_trajectories"]["n"] == 10  # 5 episodes × steps 0, 1 (cut 2)
    assert sc["policy_trajectories"]["f1"]["mae"] == 0.0  # beside = driver here
    md = scores.to_markdown(sc, "t")
    rows = [line for line in md.splitlines() if line.startswith("| f") or line.startswith("| α")]
    assert [r.split(" |")[0] for r in rows[:5]] == ["| f1 (kN)", "| f2 (kN)", "| α1 (deg)", "| α2 (deg)", "| f3 (kN)"]
    assert "15.84 (9.32 %)" in md and "+20.0 points" in md
    scores.write(tmp_path, sc, {"command": "test", "git_revision": "x"}, title="t")
    assert json.loads((tmp_path / "scores.json").read_text())["paired"] == sc["paired"]
    assert "Regenerate: `test`" in (tmp_path / "scores.md").read_text()
    with pytest.raises(ValueError, match="same starts"):
        scores.paired(p, _fake_run(["docked"] * 4, "tree"))
    with pytest.raises(ValueError, match="first run"):
        scores.score(t, p)


def test_cli_writes_scores(sset, policy, tmp_path):
    from common.io import write_json

    base = rollouts.run(ENV, sset.starts[:3], policy, batch=3, env_kwargs=_kwargs(sset, 20), drive_name="policy")
    tree_path = tmp_path / "tree.json"
    _tree(base, "command").save(tree_path)
    stale = tmp_path / "starts.json"
    obj = json.loads(open(sset.path).read())
    obj["docking_config"]["max_episode_steps"] = 20  # drawn in another env config: refused
    write_json(stale, obj)
    with pytest.raises(ValueError, match="DockingConfig"):
        rollouts.main(["--policy", policy.info["path"], "--tree", str(tree_path), "--starts", str(stale), "--n", "3",
                      "--out", str(tmp_path / "o"), "--workers", "1"])
    assert rollouts.main(["--policy", policy.info["path"], "--tree", str(tree_path), "--n", "2", "--batch", "2",
                         "--out", str(tmp_path / "o"), "--workers", "1", "--cut", "50", "--save-rollouts"]) == 0
    sc = json.loads((tmp_path / "o" / "scores.json").read_text())
    assert sc["episodes"] == 2 and sc["cut"] == 50 and sc["provenance"]["starts_sha256"] == sset.sha256
    assert rollouts.Rollouts.load(tmp_path / "o" / "rollouts_tree.npz").meta["drive"] == "tree"
    assert rollouts.TreeController(rollouts.load_tree(tree_path)).target == "command"
