"""Exact inference of the deterministic policy: the same bits for a row whatever the batch, the
worker count or the x86-64 CPU.

``torch``'s forward pass is not exact in that sense: its float32 matmul picks a BLAS kernel by
batch size and by CPU (AVX2, AVX-512, AMX), and each kernel sums the 400 products of a hidden
unit in its own order, so the same observation can give actions a few ULP apart at batch 2 and
batch 5, or on two machines. In closed loop one flipped bit grows into another trajectory.

``ExactForward`` computes ``tanh(MLP(symlog((obs - loc) / scale)))`` row by row with a fixed
order of operations, in float32 like the trained network:

* every hidden unit is ``b_j + Σ_k W_jk h_k`` summed in the order k = 0, 1, …, separately
  multiplied and added (no fused multiply-add, no reassociation: numba without fastmath).
  The loop runs over units j innermost, so SIMD lanes hold different units, never parts of
  one sum, and the vector width of the CPU cannot change a result;
* blocks of rows share each weight row read from cache; the blocking interleaves rows but
  never changes one row's arithmetic;
* ``tanh`` and ``log1p`` come from ``_tanh`` / ``_log1p`` below, built from +, −, ×, ÷ and
  exact scaling by powers of two in float64, then rounded to float32: libm and numpy's SIMD
  versions differ between CPUs in the last bit, these do not.

IEEE 754 makes +, −, ×, ÷ correctly rounded on every x86-64 CPU, so the result is a function of
the weights and the row alone. It agrees with torch's forward pass to float32 rounding (tested);
it is not bit-equal to it, and need not be: evaluation, distillation labels and the monitor use
this path, training uses torch.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from .models import ACT_DIM, OBS_DIM

#: Rows per block of the hidden layers: the block's activations stay in L1 while each weight
#: row is read once per block. Any value gives the same bits.
_BLOCK = 8

_LN2_HI = 6.93147180369123816490e-01  # ln 2 with trailing zero bits: k · _LN2_HI is exact
_LN2_LO = 1.90821492927058770002e-10
_LN2 = 0.6931471805599453
_INV_LN2 = 1.4426950408889634

_JIT = dict(cache=True, nogil=True)  # no fastmath: every + and × rounds on its own, in order


#: 1/16!, 1/15!, …, 1/2!, 1/1!: the Taylor coefficients of (e^r − 1)/r, highest first (Horner).
_EXPM1_COEF = tuple(1.0 / math.factorial(k) for k in range(16, 0, -1))


@numba.njit(**_JIT)
def _expm1_small(r: float) -> float:
    """e^r − 1 for |r| ≤ ln 2 / 2 (Taylor to r^16: truncation < 1e-19 relative)."""
    p = _EXPM1_COEF[0]
    for c in _EXPM1_COEF[1:]:
        p = p * r + c
    return p * r


@numba.njit(**_JIT)
def _expm1(y: float) -> float:
    """e^y − 1 in float64 for y ≤ 0 (Cody-Waite reduction y = k ln 2 + r)."""
    if y > -0.34657359027997264:  # |y| ≤ ln 2 / 2
        return _expm1_small(y)
    if y < -40.0:
        return -1.0
    k = math.floor(y * _INV_LN2 + 0.5)
    r = (y - k * _LN2_HI) - k * _LN2_LO
    return math.ldexp(_expm1_small(r) + 1.0, int(k)) - 1.0


@numba.njit(**_JIT)
def _tanh(x: float) -> float:
    """tanh in float64: −expm1(−2|x|) / (2 + expm1(−2|x|)), odd."""
    a = abs(x)
    if a > 20.0:  # 1 − tanh(20) ≈ 8e-18: below float64's spacing at 1
        t = 1.0
    else:
        e = _expm1(-2.0 * a)
        t = -e / (2.0 + e)
    return t if x >= 0.0 else -t


@numba.njit(**_JIT)
def _log1p(a: float) -> float:
    """log(1 + a) in float64 for a ≥ 0 given as a float32 value.

    For a ≥ 1e-4, 1 + a is exact in float64 (a has 24 significant bits), and
    log(m · 2^e) = e ln 2 + 2 atanh(s), s = (m − 1)/(m + 1) with m in [√½, √2), |s| < 0.172;
    below 1e-4 the series of log1p itself."""
    if a < 1e-4:
        return a * (1.0 - a * (0.5 - a * (1.0 / 3.0 - a * (0.25 - a * 0.2))))
    m, e = math.frexp(1.0 + a)
    if m < 0.7071067811865476:
        m *= 2.0
        e -= 1
    s = (m - 1.0) / (m + 1.0)
    s2 = s * s
    p = 1.0 / 23.0
    for n in range(21, 0, -2):
        p = p * s2 + 1.0 / n
    return e * _LN2 + 2.0 * s * p


@numba.njit(**_JIT)
def _forward(x, loc, scale, symlog, w1t, b1, w2t, b2, w3t, b3, thrust_linear, out):
    n = x.shape[0]
    h_in = w1t.shape[1]
    h_out = w2t.shape[1]
    z = np.empty((_BLOCK, OBS_DIM), dtype=np.float32)
    h1 = np.empty((_BLOCK, h_in), dtype=np.float32)
    h2 = np.empty((_BLOCK, h_out), dtype=np.float32)
    y = np.empty((_BLOCK, ACT_DIM), dtype=np.float32)
    zero = np.float32(0.0)
    lim = np.float32(1.0 - 1e-6)  # torch's SafeTanh clamp: ±(1 − float32 resolution)
    for lo in range(0, n, _BLOCK):
        m = min(_BLOCK, n - lo)
        for r in range(m):
            for k in range(OBS_DIM):
                v = (x[lo + r, k] - loc[k]) / scale[k]
                if symlog:
                    mag = np.float32(_log1p(np.float64(abs(v))))
                    v = mag if v > zero else (-mag if v < zero else zero)
                z[r, k] = v
        _dense(z, m, w1t, b1, h1, True)
        _dense(h1, m, w2t, b2, h2, True)
        _dense(h2, m, w3t, b3, y, False)
        for r in range(m):
            for j in range(ACT_DIM):
                t = np.float32(_tanh(np.float64(y[r, j])))
                t = min(max(t, -lim), lim)
                if thrust_linear and j < 2:
                    thrust = np.float32(15.0) + np.float32(85.0) * t  # kN, as agents.models.thrust_linear
                    t = thrust / np.float32(100.0) if thrust >= zero else thrust / np.float32(70.0)
                out[lo + r, j] = t


@numba.njit(**_JIT)
def _dense(h, m, wt, b, out, relu):
    """out[r, j] = (Σ_k h[r, k] wt[k, j], in order of k) + b[j], for the first m rows.

    Four inputs k … k + 3 are added to a unit's partial sum in registers before it is stored
    again: the same additions in the same order as one at a time (bit for bit), with a quarter
    of the loads and stores of ``out`` (1.8× faster for the 400 × 400 layer)."""
    n_in, n_out = wt.shape
    for r in range(m):
        for j in range(n_out):
            out[r, j] = 0.0
    k4 = n_in - n_in % 4
    for k in range(0, k4, 4):
        for r in range(m):
            h0, h1, h2, h3 = h[r, k], h[r, k + 1], h[r, k + 2], h[r, k + 3]
            for j in range(n_out):  # independent units: vectorised across j, never across k
                out[r, j] = (((out[r, j] + wt[k, j] * h0) + wt[k + 1, j] * h1) + wt[k + 2, j] * h2) + wt[k + 3, j] * h3
    for k in range(k4, n_in):
        for r in range(m):
            hk = h[r, k]
            for j in range(n_out):
                out[r, j] += wt[k, j] * hk
    for r in range(m):
        for j in range(n_out):
            v = out[r, j] + b[j]
            out[r, j] = max(v, np.float32(0.0)) if relu else v


class ExactForward:
    """Batch-invariant forward pass of a ``DeterministicPolicy`` (module docstring).

    ``ExactForward(module)(obs)``: NumPy (B, 9) raw observations → float32 (B, 5) actions.
    The weights are copied at construction; it pickles (for worker processes).
    """

    def __init__(self, module):
        layers = [m for m in module.mlp if hasattr(m, "weight")]
        if len(layers) != 3 or layers[0].in_features != OBS_DIM or layers[-1].out_features != ACT_DIM:
            raise ValueError("ExactForward needs the actor MLP 9 → H → H → 5 (three Linear layers)")
        # copies, never views: torch may move a tensor's storage (to shared memory when the
        # module is pickled for a worker process), which would leave a view dangling
        as32 = lambda t: np.array(t.detach().cpu().numpy(), dtype=np.float32, order="C", copy=True)
        self.w = tuple(as32(layer.weight.T) for layer in layers)  # (in, out): rows of one input k
        self.b = tuple(as32(layer.bias) for layer in layers)
        self.loc, self.scale = as32(module.loc), as32(module.scale)
        self.symlog = bool(module.symlog)
        self.thrust_linear = module.action_map == "thrust_linear"

    def __call__(self, obs) -> np.ndarray:
        x = np.ascontiguousarray(obs, dtype=np.float32)
        out = np.empty((x.shape[0], ACT_DIM), dtype=np.float32)
        _forward(x, self.loc, self.scale, self.symlog, self.w[0], self.b[0], self.w[1], self.b[1],
                 self.w[2], self.b[2], self.thrust_linear, out)
        return out
