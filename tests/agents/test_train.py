"""End-to-end PPO training (--quick), exact resume from a periodic checkpoint, resume after SIGTERM,
bf16 autocast resolution."""

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import csv  # noqa: E402
import hashlib  # noqa: E402
import json  # noqa: E402
import shutil  # noqa: E402
import signal  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402

from agents import checkpoint as ckpt_lib  # noqa: E402
from agents import device, train, trainer  # noqa: E402
from agents.config import TrainConfig, quick_config  # noqa: E402
from agents.policy import load_policy  # noqa: E402

QUICK = ["optim.threads=1", "logging.tensorboard=false"]  # 1 thread: bitwise-reproducible matmuls in CI


def _rows(run_dir):
    with open(run_dir / "progress.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def _weights(path):
    return ckpt_lib.load_checkpoint(path)["loss_state"]


def _assert_same_weights(run_a, run_b):
    """The two runs' last checkpoints (2048 frames) hold the same tensors, bit for bit."""
    a, b = (_weights(run / "checkpoints" / "ckpt_000000002048.pt") for run in (run_a, run_b))
    assert a and a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    run = tmp_path_factory.mktemp("quick") / "run"
    assert train.main(["--quick", "--out", str(run), *QUICK]) == 0
    return run


def test_quick_training_end_to_end(quick_run):
    cfg = json.loads((quick_run / "config.json").read_text())
    used, why = device.resolve_autocast_bf16("auto")  # this machine's answer
    expected = {**quick_config().override(QUICK).to_dict(),
                "resolved": {"optim.autocast_bf16": {"requested": "auto", "used": used, "why": why}}}
    assert cfg == expected  # resolved config saved with the run, with what "auto" chose
    assert TrainConfig.load(quick_run / "config.json") == quick_config().override(QUICK)  # and it reloads
    rows = _rows(quick_run)
    assert [int(r["frames"]) for r in rows] == [512, 1024, 1536, 2048]
    assert all(float(r["fps"]) > 0 for r in rows)
    assert rows[1]["eval_success"] != "" and rows[3]["eval_crash"] != ""
    policy = load_policy(quick_run / "policy.pt")
    assert policy.info["frames"] == 2048 and policy.info["env_id"] == "AsvDocking-v0"
    assert policy.info["config"] == expected and policy.info["git_revision"]
    a = policy(np.zeros((4, 9), dtype=np.float32))
    assert a.shape == (4, 5) and np.all(np.abs(a) <= 1)
    assert (quick_run / "curve.png").stat().st_size > 1000
    ck = ckpt_lib.load_checkpoint(*ckpt_lib.latest_checkpoint(quick_run))
    assert ck["frames"] == 2048 and ck["batches"] == 4
    for saved in (cfg, policy.info["config"], ck["config"]):  # every saved copy reloads and round-trips
        loaded = TrainConfig.from_dict(saved)
        assert loaded == quick_config().override(QUICK) == TrainConfig.from_dict(loaded.to_dict())
    # the policy file is the actor of the checkpoint
    head_w = ck["loss_state"]["actor_network.module.0.module.mlp.0.weight"]
    assert torch.equal(head_w, policy.module.mlp[0].weight)


def test_resume_from_periodic_checkpoint_is_exact(quick_run, tmp_path):
    """A run killed after its 1024-frame checkpoint and resumed ends bit-identical to the uninterrupted one."""
    run = tmp_path / "killed"
    shutil.copytree(quick_run, run)
    # What a kill between frames 1024 and 2048 leaves: the 1024 checkpoint is the latest.
    (run / "checkpoints" / "ckpt_000000002048.pt").unlink()
    p = run / "checkpoints" / "ckpt_000000001024.pt"
    (run / "checkpoints" / "latest.json").write_text(json.dumps(
        {"file": p.name, "frames": 1024, "sha256": hashlib.sha256(p.read_bytes()).hexdigest()}))
    assert train.main(["--resume", str(run)]) == 0
    _assert_same_weights(quick_run, run)
    ra, rb = _rows(quick_run), _rows(run)
    assert ra and [r["frames"] for r in rb] == [r["frames"] for r in ra]  # nothing repeated or lost
    for x, y in zip(ra, rb):
        assert x["loss_critic"] == y["loss_critic"] and x["eval_return"] == y["eval_return"]


def test_evaluation_frequency_does_not_change_training(quick_run, tmp_path):
    """Evaluating every batch instead of every second one leaves the trained weights bit-identical:
    the evaluation env and its starts draw from no generator that training uses (so a rerun with
    denser evaluations gives the same run with more policy snapshots to select from)."""
    run = tmp_path / "dense"
    assert train.main(["--quick", "--out", str(run), *QUICK, "logging.eval_every_frames=512"]) == 0
    _assert_same_weights(quick_run, run)
    ra, rb = _rows(quick_run), _rows(run)
    assert [r["eval_success"] != "" for r in rb] == [True] * 4
    assert [r["loss_critic"] for r in ra] == [r["loss_critic"] for r in rb]
    assert len(list((run / "policies").glob("policy_*.pt"))) == 4


def test_resume_after_sigterm_loses_and_repeats_nothing(tmp_path, monkeypatch):
    """SIGTERM after the first batch: emergency checkpoint at 512 frames; resume completes the run.

    From an emergency checkpoint the episodes in progress are not restored (their
    MuJoCo state is not saved), so the resumed run sees fresh episodes: its frame
    count and log rows match the uninterrupted run, its trajectories need not.
    """
    run = tmp_path / "sig"
    original = train.Trainer.optimise

    def optimise_then_signal(self, batch):
        out = original(self, batch)
        if self.frames == 0:
            os.kill(os.getpid(), signal.SIGTERM)
        return out

    monkeypatch.setattr(train.Trainer, "optimise", optimise_then_signal)
    assert train.main(["--quick", "--out", str(run), *QUICK]) == 0
    monkeypatch.setattr(train.Trainer, "optimise", original)
    latest = json.loads((run / "checkpoints" / "latest.json").read_text())
    assert latest["frames"] == 512 and latest["episodes_cut"] is False
    assert [int(r["frames"]) for r in _rows(run)] == [512]
    assert train.main(["--resume", str(run)]) == 0
    assert [int(r["frames"]) for r in _rows(run)] == [512, 1024, 1536, 2048]
    assert ckpt_lib.load_checkpoint(*ckpt_lib.latest_checkpoint(run))["frames"] == 2048


def test_select_rescores_saved_policies_on_fresh_starts(quick_run, tmp_path):
    """agents.select ranks the run's saved policies by their training score, re-scores the top ones on
    its own starts, copies the winner, and refuses starts that overlap the test set."""
    from agents import select

    run = tmp_path / "sel"
    shutil.copytree(quick_run, run)
    ranked = select.ranked_policies(run)
    assert len(ranked) == 2  # evaluated at 1024 and 2048 frames
    assert ranked[0][0] >= ranked[1][0]
    assert select.main([str(run), "--top", "2", "--episodes", "3", "--seed", "777"]) == 0
    sel = json.loads((run / "selection.json").read_text())
    assert sel["seed"] == 777 and len(sel["rows"]) == 2
    scores = [r["score"] for r in sel["rows"]]
    assert scores == sorted(scores, reverse=True)
    assert (run / "selected_policy.pt").read_bytes() == open(sel["selected"], "rb").read()
    for r in sel["rows"]:  # success - crash, each a multiple of 1/3 on 3 starts
        assert r["score"] == pytest.approx(r["success"] - r["crash"])
        assert round(3 * r["success"]) == pytest.approx(3 * r["success"])
    with pytest.raises(SystemExit, match="overlap the test set"):
        select.main([str(run), "--seed", "99900", "--episodes", "300"])


def test_warm_start_from_a_policy_file(quick_run, tmp_path):
    """checkpoint.init_policy: the run starts at the file's frames with its actor and normaliser;
    during critic_warmup_batches only the critic learns; a mismatched file is a clear error."""
    src = quick_run / "policy.pt"
    run = tmp_path / "warm"
    args = ["--quick", "--out", str(run), *QUICK, f"checkpoint.init_policy={src}", "checkpoint.critic_warmup_batches=1",
            "collector.total_frames=2560"]
    assert train.main(args) == 0
    rows = _rows(run)
    assert [int(r["frames"]) for r in rows] == [2560]  # 2048 from the file + one batch of 512
    first = load_policy(src)
    after = load_policy(run / "policy.pt")
    assert after.info["frames"] == 2560
    for k, v in first.module.state_dict().items():  # one warm-up batch: the actor and normaliser are untouched
        assert torch.equal(v, after.module.state_dict()[k]), k
    cfg = quick_config().override([*QUICK, f"checkpoint.init_policy={src}", "env.obs_symlog=false"])
    with pytest.raises(ValueError, match="obs_symlog = True, the config has False"):
        trainer.load_init_policy(cfg)
    cfg = quick_config().override([*QUICK, f"checkpoint.init_policy={src}", "collector.total_frames=2048"])
    with pytest.raises(ValueError, match="not fewer than collector.total_frames"):
        trainer.load_init_policy(cfg)


def test_quick_training_with_state_dependent_std(tmp_path):
    """loss.state_std=true trains end to end: the σ layer starts flat (zero weights) and PPO's
    updates make it state dependent; the policy file is still the mean MLP of the checkpoint."""
    run = tmp_path / "sstd"
    assert train.main(["--quick", "--out", str(run), *QUICK, "loss.state_std=true"]) == 0
    ck = ckpt_lib.load_checkpoint(*ckpt_lib.latest_checkpoint(run))
    w = ck["loss_state"]["actor_network.module.0.module.log_std_layer.weight"]
    assert w.shape == (5, quick_config().loss.hidden) and w.abs().max() > 0
    assert not any(k.endswith("module.log_std") for k in ck["loss_state"])
    stds = [float(r["action_std"]) for r in _rows(run)]
    assert all(0 < s < 1 for s in stds) and len(set(stds)) > 1
    policy = load_policy(run / "policy.pt")
    assert torch.equal(ck["loss_state"]["actor_network.module.0.module.mlp.0.weight"], policy.module.mlp[0].weight)


def test_fixed_observation_locations_reach_the_policy_file(tmp_path):
    """env.obs_loc_fixed pins ObservationNorm's loc for the named features (the others stay
    rollout means), obs_scale_max caps their scale, and the policy file applies exactly
    thrust_linear(tanh(mlp(symlog((o - loc) / scale)))) (the recipe's action map)."""
    from agents.models import thrust_linear

    run = tmp_path / "locfixed"
    # Overrides merge into the recipe's dicts (7 features pinned at 0, 5 scales capped).
    over = [*QUICK, "collector.total_frames=1024", 'env.obs_loc_fixed={"d_o": 1.5}', 'env.obs_scale_max={"x_tilde": 4.0}']
    assert train.main(["--quick", "--out", str(run), *over]) == 0
    policy = load_policy(run / "policy.pt")
    loc, scale = policy.module.loc, policy.module.scale
    assert loc[:6].tolist() == [0.0] * 6 and loc[7] == 1.5
    assert loc[8] != 0.0  # ψ̃_o: the random rollout's mean, not pinned
    assert scale[0] == 4.0 and scale[1] == 5.0 and scale[7] == 5.0 and scale[2] == 0.5
    assert 0 < scale[3] <= 0.5  # u: capped at 0.5 m/s (its rollout std may be smaller)
    obs = torch.tensor([[1.0, -2.0, 0.1, 0.3, 0.0, 0.0, 0.0, 7.2, 0.5], [300.0, 50.0, -2.0, 2.0, 0.1, 0.01, 0.0, 80.0, -1.0]])
    z = (obs - loc) / scale
    expected = thrust_linear(policy.module.mlp(torch.sign(z) * torch.log1p(z.abs())).tanh())
    assert torch.allclose(torch.from_numpy(policy(obs.numpy())), expected, atol=1e-6)


@pytest.mark.parametrize("bad, match", [('env.obs_loc_fixed={"x": 0}', "feature names"),
                                        ('env.obs_loc_fixed={"x_tilde": "zero"}', "a finite number"),
                                        ('env.obs_scale_max={"d_o": 0}', "> 0"),
                                        ("env.obs_loc_fixed=[0, 0]", "must be an object")])
def test_bad_observation_normalisation_overrides_are_rejected(bad, match):
    with pytest.raises(ValueError, match=match):
        quick_config().override([bad]).validate()


NATIVE = {"name": "Test Xeon", "isa": "AVX512", "native": True, "flags": ["amx_bf16", "avx512_bf16"]}
AVX2 = {"name": "Test EPYC", "isa": "AVX2", "native": False, "flags": []}


@pytest.mark.parametrize("requested, caps, used, words", [
    ("auto", NATIVE, True, ["on", "Test Xeon has native bf16: amx_bf16, avx512_bf16"]),
    ("auto", AVX2, False, ["off", "Test EPYC has no native bf16: AVX2 only", "fp32 learner"]),
    (True, NATIVE, True, ["on (optim.autocast_bf16=true"]),
    (True, AVX2, True, ["forced", "WARNING", "emulated", "~10x slower"]),
    (False, NATIVE, False, ["off (optim.autocast_bf16=false)"]),
    (False, AVX2, False, ["off (optim.autocast_bf16=false)"]),
])
def test_autocast_bf16_resolution(monkeypatch, requested, caps, used, words):
    """"auto" follows the CPU's native bf16 support, true forces it (warning without), false never;
    one line says which and why. The CPU query is monkeypatched, so both CPUs are tested anywhere."""
    monkeypatch.setattr(device, "cpu_bf16_capabilities", lambda: caps)
    got, line = device.resolve_autocast_bf16(requested)
    assert got is used and line.startswith("bf16 autocast: ")
    for w in words:
        assert w in line
    assert ("WARNING" in line) == (requested is True and not caps["native"])
    with pytest.raises(ValueError, match='allowed: "auto", true, false'):
        device.resolve_autocast_bf16("yes")


def test_cpu_bf16_query_uses_torch_or_proc_cpuinfo(monkeypatch):
    """torch's capability query decides when it exists; else /proc/cpuinfo's avx512_bf16 / amx_bf16 flags."""
    caps = device.cpu_bf16_capabilities()
    assert caps["native"] == bool(caps["flags"]) and set(caps["flags"]) <= set(device.NATIVE_BF16_FLAGS)
    fake = {"cpu_name": "Fake", "avx512_bf16": False, "amx_bf16": True}
    monkeypatch.setattr(torch.cpu, "get_capabilities", lambda: fake, raising=False)
    assert device.cpu_bf16_capabilities()["native"] and device.cpu_bf16_capabilities()["flags"] == ["amx_bf16"]
    fake["amx_bf16"] = False
    assert not device.cpu_bf16_capabilities()["native"]
    text = ("processor\t: 0\nmodel name\t: Some Xeon\nflags\t\t: fpu avx2 avx512f avx512_bf16 amx_tile\n\n"
            "processor\t: 1\nmodel name\t: Some Xeon\nflags\t\t: fpu avx2\n")
    assert device.cpuinfo_bf16_flags(text) == ("Some Xeon", {"avx512_bf16"})
    assert device.cpuinfo_bf16_flags("model name : AMD EPYC\nflags : fpu avx2 fma\n") == ("AMD EPYC", set())
    monkeypatch.delattr(torch.cpu, "get_capabilities")
    if os.path.exists("/proc/cpuinfo"):  # the fallback reads this machine's flags
        name, flags = device.cpuinfo_bf16_flags(open("/proc/cpuinfo").read())
        got = device.cpu_bf16_capabilities()
        assert got["flags"] == sorted(flags) and (not name or got["name"].startswith(name))  # + family, model


def test_resolved_bf16_reaches_the_learner_and_the_saved_config(tmp_path, monkeypatch):
    """On a (monkeypatched) native-bf16 CPU, "auto" turns autocast on in the learner, and the run's
    config.json and policy file record both the request ("auto") and what ran (true)."""
    monkeypatch.setattr(device, "cpu_bf16_capabilities", lambda: NATIVE)
    seen = []
    real = torch.autocast

    def spy(*args, **kwargs):
        seen.append(kwargs.get("enabled"))
        return real(*args, **kwargs)

    monkeypatch.setattr(torch, "autocast", spy)
    run = tmp_path / "bf16"
    assert train.main(["--quick", "--out", str(run), *QUICK, "collector.total_frames=512"]) == 0
    assert seen and all(e is True for e in seen)  # every minibatch of the learner ran under bf16 autocast
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["optim"]["autocast_bf16"] == "auto"
    assert cfg["resolved"]["optim.autocast_bf16"]["used"] is True
    assert "native bf16" in cfg["resolved"]["optim.autocast_bf16"]["why"]
    assert load_policy(run / "policy.pt").info["config"]["resolved"] == cfg["resolved"]
    monkeypatch.setattr(device, "cpu_bf16_capabilities", lambda: AVX2)
    seen.clear()
    run2 = tmp_path / "fp32"
    assert train.main(["--quick", "--out", str(run2), *QUICK, "collector.total_frames=512"]) == 0
    assert seen and not any(seen)
    assert json.loads((run2 / "config.json").read_text())["resolved"]["optim.autocast_bf16"]["used"] is False
