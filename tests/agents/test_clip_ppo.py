"""agents.clip_ppo: ClipPPOLoss's terms over flat tensors, checked against ClipPPOLoss itself."""

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402
from tensordict import TensorDict  # noqa: E402
from tensordict.nn import set_composite_lp_aggregate  # noqa: E402
from torchrl.objectives import ClipPPOLoss  # noqa: E402

from agents.clip_ppo import ClipPPOObjective, FlatBatch  # noqa: E402
from agents.models import make_actor, make_critic  # noqa: E402

torch.distributions.Distribution.set_default_validate_args(False)
set_composite_lp_aggregate(False).set()

COEFF_BUFFERS = ("entropy_coeff", "critic_coeff", "clip_epsilon")


def collected(actor, critic, n=600, seed=0, drift=0.1):
    """A batch as the collector and GAE leave it, from the actor's own draws (some of them
    saturated), then the weights moved so that the ratio leaves the clip range for some rows."""
    torch.manual_seed(seed)
    obs = torch.randn(n, 9) * torch.tensor([3.0, 3.0, 1.0, 1.0, 0.3, 0.1, 5.0, 1.0, 1.0])  # normalised
    td = TensorDict({"observation": obs}, [n])
    with torch.no_grad():
        actor(td)
        if drift:  # rows at the clamp of ±(1 − 1e-6), as a saturated draw is stored
            td["action"][:5] = torch.tensor([1.0, -1.0, 1.0, -1.0, 1.0])
        td.set("advantage", torch.randn(n, 1) * 3 + 0.5)
        td.set("value_target", torch.randn(n, 1) * 10)
        for p in [*actor.parameters(), *critic.parameters()]:
            p.add_(torch.randn_like(p) * drift)
    return td


def both(actor, critic, **kw):
    ref = ClipPPOLoss(actor, critic, clip_epsilon=kw.get("clip_epsilon", 0.2), entropy_bonus=False,
                      critic_coeff=kw.get("critic_coeff", 0.5), loss_critic_type=kw.get("loss_critic_type", "l2"),
                      normalize_advantage=kw.get("normalize_advantage", True), functional=False)
    return ref, ClipPPOObjective(actor, critic, **kw)


# drift: how far the weights move after collection, so that 2-98 % of the rows are clipped.
@pytest.mark.parametrize("symlog,state_std,drift,kw", [
    (True, False, 0.1, {}),
    (False, True, 0.03, {"loss_critic_type": "smooth_l1", "normalize_advantage": False}),
    (True, False, 0.1, {"loss_critic_type": "l1", "clip_epsilon": 0.1, "critic_coeff": 1.0}),
])
def test_terms_and_gradients_are_clipppolosss(symlog, state_std, drift, kw):
    actor, critic = make_actor(64, -0.5, symlog=symlog, state_std=state_std), make_critic(64, symlog=symlog)
    td = collected(actor, critic, drift=drift)
    ref, mine = both(actor, critic, **kw)
    params = list(ref.parameters())
    assert params == list(mine.parameters())  # the same tensors in the same order: Adam's state lines up
    idx = torch.randperm(td.shape[0])[:256]
    out_ref = ref(td[idx].clone())
    out = mine(FlatBatch.from_batch(td)[idx])
    assert 0.02 < float(out["clip_fraction"]) < 0.98  # the clip is exercised in both directions' rows
    assert float(out["clip_fraction"]) == float(out_ref["clip_fraction"])
    for k in ("loss_objective", "loss_critic", "kl_approx"):
        assert float(out[k].detach()) == pytest.approx(float(out_ref[k].detach()), rel=1e-5, abs=1e-6), k
    g_ref = torch.autograd.grad(out_ref["loss_objective"] + out_ref["loss_critic"], params, allow_unused=True)
    g = torch.autograd.grad(out["loss_objective"] + out["loss_critic"], params, allow_unused=True)
    for (name, _), a, b in zip(ref.named_parameters(), g_ref, g):
        if a is None:
            assert b is None or not b.any(), name
            continue
        scale = float(a.abs().max()) + 1e-12
        assert float((a - b).abs().max()) <= 1e-4 * scale, name


def test_the_objective_of_unchanged_weights_has_ratio_one():
    """Collected log-probs scored again before any update: log r = 0 to round-off on every
    row, the saturated actions included (their atanh is taken at the same clamp)."""
    actor, critic = make_actor(32), make_critic(32)
    td = collected(actor, critic, drift=0.0)
    mine = ClipPPOObjective(actor, critic)
    out = mine(FlatBatch.from_batch(td))
    assert float(out["clip_fraction"]) == 0.0
    assert abs(float(out["kl_approx"])) < 1e-5


def test_state_dict_loads_a_clipppoloss_checkpoint():
    actor, critic = make_actor(16), make_critic(16)
    ref = ClipPPOLoss(actor, critic, functional=False)
    state = {k: v + 1.0 for k, v in ref.state_dict().items() if k not in COEFF_BUFFERS}
    other = ClipPPOObjective(make_actor(16), make_critic(16))
    assert set(other.state_dict()) == set(state)
    other.load_state_dict(state)  # strict: the same names
    for k, v in other.state_dict().items():
        assert torch.equal(v, state[k])


def test_entropy_bonus_is_the_tanh_normals_entropy():
    """The one-draw Monte-Carlo entropy, averaged over many rows of one state, against a
    brute-force estimate: −E[log p(tanh x)] over 400 000 draws in float64."""
    actor, critic = make_actor(16, init_log_std=-0.3), make_critic(16)
    n = 200_000
    td = collected(actor, critic, n=1, drift=0.0)
    obs = td["observation"].expand(n, 9).contiguous()
    mb = FlatBatch(obs, torch.zeros(n, 5), torch.zeros(n), torch.zeros(n), torch.zeros(n))
    mine = ClipPPOObjective(actor, critic, entropy_coeff=0.01)
    torch.manual_seed(1)
    out = mine(mb)
    with torch.no_grad():
        loc, scale = (t[0].double() for t in actor.module[0].module(obs[:1]))
    x = loc + scale * torch.randn(400_000, 5, dtype=torch.float64, generator=torch.Generator().manual_seed(2))
    dist = torch.distributions.Normal(loc, scale)
    logp = dist.log_prob(x) - torch.log1p(-torch.tanh(x) ** 2)
    h = float(-logp.sum(-1).mean())
    assert float(out["entropy"]) == pytest.approx(h, abs=0.02)
    assert float(out["loss_entropy"].detach()) == pytest.approx(-0.01 * float(out["entropy"]), rel=1e-6)
    assert "loss_entropy" not in ClipPPOObjective(actor, critic)(mb[:10])


def test_bad_settings_and_batches_are_refused():
    actor, critic = make_actor(16), make_critic(16)
    with pytest.raises(ValueError, match=r"clip_epsilon = 1\.5; allowed: \(0, 1\)"):
        ClipPPOObjective(actor, critic, clip_epsilon=1.5)
    with pytest.raises(ValueError, match="loss_critic_type = 'huber'"):
        ClipPPOObjective(actor, critic, loss_critic_type="huber")
    with pytest.raises(ValueError, match="entropy_coeff"):
        ClipPPOObjective(actor, critic, entropy_coeff=float("nan"))
    with pytest.raises(TypeError, match="make_actor"):
        ClipPPOObjective(critic, critic)
    td = collected(actor, critic, n=8, drift=0.0)
    td.set("action_log_prob", td["action_log_prob"].detach().requires_grad_())
    with pytest.raises(ValueError, match="requires grad"):
        FlatBatch.from_batch(td)
    fb = FlatBatch.from_batch(collected(actor, critic, n=8, drift=0.0))
    assert len(fb) == 8 and len(fb[np.arange(3)]) == 3 and len(fb[2:]) == 6
    with pytest.raises(TypeError, match="not an int"):
        fb[0]
