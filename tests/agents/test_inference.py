"""The exact forward pass of policy files: bits that depend on the row alone, checked against a
pure-Python float32 evaluation in the same order, against torch to rounding, and its own
tanh / log1p against the C library."""

import math
import pickle

import numpy as np
import pytest
import torch

from agents.inference import ExactForward, _log1p, _tanh
from agents.models import DeterministicPolicy, build_mlp


def _module(hidden, symlog, action_map, seed=0):
    torch.manual_seed(seed)
    mlp = build_mlp(hidden)
    with torch.no_grad():
        mlp[-1].weight.mul_(20.0)  # outputs spread over the whole tanh range
    loc = torch.tensor([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.1])
    scale = torch.tensor([5.0, 5.0, 0.5, 0.5, 0.3, 0.05, 1.0, 5.0, 1.0])
    return DeterministicPolicy(mlp, loc, scale, symlog=symlog, action_map=action_map).eval()


def _obs(n, seed=1):
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(n, 9)) * np.array([150, 150, 1.5, 1.5, 0.3, 0.03, 0.3, 60, 1.5])
    x[:, 6] = rng.integers(0, 2, n)
    x[: n // 10] *= 1e-3  # near the berth: symlog's fine range
    return x.astype(np.float32)


def _reference(module, x):
    """The documented arithmetic, one float32 operation at a time in plain Python."""
    f32 = np.float32
    layers = [m for m in module.mlp if hasattr(m, "weight")]
    w = [layer.weight.detach().numpy().astype(np.float32) for layer in layers]
    b = [layer.bias.detach().numpy().astype(np.float32) for layer in layers]
    loc, scale = module.loc.numpy(), module.scale.numpy()
    h = []
    for k in range(9):
        v = f32(f32(x[k] - loc[k]) / scale[k])
        if module.symlog:
            mag = f32(math.log1p(abs(float(v))))
            v = mag if v > 0 else (-mag if v < 0 else f32(0.0))
        h.append(v)
    for li in range(3):
        nxt = []
        for j in range(w[li].shape[0]):
            acc = f32(0.0)
            for k in range(len(h)):
                acc = f32(acc + f32(w[li][j, k] * h[k]))
            acc = f32(acc + b[li][j])
            nxt.append(max(acc, f32(0.0)) if li < 2 else acc)
        h = nxt
    lim = f32(1.0 - 1e-6)
    out = []
    for j, y in enumerate(h):
        t = min(max(f32(math.tanh(float(y))), -lim), lim)
        if module.action_map == "thrust_linear" and j < 2:
            thrust = f32(f32(15.0) + f32(f32(85.0) * t))
            t = f32(thrust / f32(100.0)) if thrust >= 0 else f32(thrust / f32(70.0))
        out.append(t)
    return np.array(out, dtype=np.float32)


@pytest.mark.parametrize("symlog,action_map,hidden", [(False, "env", 12), (True, "thrust_linear", 12),
                                                       (False, "thrust_linear", 14)])
def test_bits_equal_a_plain_float32_evaluation_in_the_same_order(symlog, action_map, hidden):
    """IEEE 754 rounds each +, ×, ÷ exactly, so the same order gives the same bits (tanh and
    log1p are rounded from float64, where they agree with libm to ~1e-16: a tie within that
    is improbable enough for 40 rows × 5 outputs). The layers take their inputs four at a
    time: 9 and 14 inputs leave one and two for the remainder loop."""
    module = _module(hidden, symlog, action_map)
    x = _obs(40)
    got = ExactForward(module)(x)
    want = np.stack([_reference(module, row) for row in x])
    np.testing.assert_array_equal(got, want)
    assert np.abs(got).max() > 0.9 and np.unique(np.sign(got)).size >= 2  # the outputs span the range


def test_rows_do_not_depend_on_batch_order_or_neighbours():
    ex = ExactForward(_module(400, True, "thrust_linear"))
    x = _obs(1000)
    full = ex(x)
    for b in (1, 3, 7, 8, 9, 64, 333):
        np.testing.assert_array_equal(np.concatenate([ex(x[i:i + b]) for i in range(0, len(x), b)]), full,
                                      err_msg=f"batch {b}")
    perm = np.random.default_rng(2).permutation(len(x))
    np.testing.assert_array_equal(ex(x[perm]), full[perm])
    twice = ex(np.concatenate([x[:5], x[:5]]))
    np.testing.assert_array_equal(twice[:5], twice[5:])
    np.testing.assert_array_equal(pickle.loads(pickle.dumps(ex))(x), full)


@pytest.mark.parametrize("symlog,action_map", [(False, "env"), (True, "thrust_linear")])
def test_agrees_with_the_torch_module_to_float32_rounding(symlog, action_map):
    module = _module(400, symlog, action_map)
    x = _obs(2000)
    with torch.no_grad():
        ref = module(torch.from_numpy(x)).numpy()
    got = ExactForward(module)(x)
    # 400-term float32 sums in another order (and with cancellation in this untrained net):
    # a few ULP of each sum, most of them far below the bound
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-4)
    assert np.abs(got - ref).mean() < 1e-6
    assert not np.array_equal(got, np.zeros_like(got))


def test_own_tanh_and_log1p_match_libm():
    x = np.concatenate([np.linspace(-25.0, 25.0, 100_001), np.geomspace(1e-30, 1e-2, 1000),
                        -np.geomspace(1e-30, 1e-2, 1000), [0.0, 20.0, 20.0001, -40.0]])
    err = max(abs(_tanh(v) - math.tanh(v)) / max(abs(math.tanh(v)), 1e-300) for v in x)
    assert err < 1e-15
    assert _tanh(0.0) == 0.0 and _tanh(50.0) == 1.0 and _tanh(-50.0) == -1.0
    # float32 inputs, as the forward pass gives it: 1 + a is exact in float64 above 1e-4
    a = np.concatenate([np.geomspace(1e-30, 1e4, 100_001), [0.0, 1e-4, 9.99e-5]]).astype(np.float32)
    err = max(abs(_log1p(float(v)) - math.log1p(float(v))) / max(math.log1p(float(v)), 1e-300) for v in a)
    assert err < 1e-15
    assert _log1p(0.0) == 0.0


def test_refuses_another_network_shape():
    mlp = torch.nn.Sequential(torch.nn.Linear(9, 5))
    module = DeterministicPolicy(build_mlp(8), torch.zeros(9), torch.ones(9))
    module.mlp = mlp
    with pytest.raises(ValueError, match="9 → H → H → 5"):
        ExactForward(module)
