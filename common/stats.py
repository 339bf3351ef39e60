"""Confidence intervals and paired tests for the benchmark's rates, gaps and errors.

Every number the benchmark reports comes from a finite sample (1000 fixed starts, the
states visited on them), so each rate, gap and MAE is reported with a 95 % interval,
and a goal counts as met only when the whole interval meets it:

* ``wilson``: a binomial rate (docked / crashed / timeout share of the starts);
* ``newcombe_paired`` / ``paired_rate_difference``: the difference of two rates measured
  on the *same* starts (tree − policy crash rate, or two trees), with the exact McNemar
  test (``mcnemar_exact``) on the discordant starts;
* ``compare_outcomes``: both of those for crash and docking rate, from two per-start
  outcome arrays;
* ``episode_bootstrap``: MAE per output, resampling whole episodes (states within an
  episode are strongly correlated; resampling states would make the interval too narrow);
* ``t_interval``: a mean over a few independent repeats (distillation seeds).

Only numpy and scipy; nothing here knows about the project.
"""

from __future__ import annotations

import math

import numpy as np


def _check_level(level) -> float:
    if isinstance(level, bool) or not isinstance(level, (int, float)) or not 0.0 < level < 1.0:
        raise ValueError(f"level must be a number with 0 < level < 1, got {level!r}")
    return float(level)


def _z(level: float) -> float:
    from scipy.stats import norm

    return float(norm.ppf(0.5 + level / 2.0))


def _count(v, name: str) -> int:
    if isinstance(v, bool) or int(v) != v or v < 0:
        raise ValueError(f"{name} must be an integer >= 0, got {v!r}")
    return int(v)


def wilson(k, n, level: float = 0.95) -> tuple[float, float]:
    """Wilson score interval for a binomial rate k / n: (lo, hi), both in [0, 1].

    The set of p for which the score test |k/n − p| / sqrt(p(1 − p)/n) ≤ z does not
    reject (Wilson 1927, "Probable inference, the law of succession, and statistical
    inference", JASA 22:209-212); closed form, z = Φ⁻¹((1 + level)/2). Unlike the Wald
    interval it stays inside [0, 1] and does not collapse to a point at k = 0 or k = n.
    Allowed input: integers 0 ≤ k ≤ n, n ≥ 1, and 0 < level < 1.
    """
    level = _check_level(level)
    if isinstance(n, bool) or int(n) != n or n < 1:
        raise ValueError(f"n must be an integer >= 1, got {n!r}")
    if isinstance(k, bool) or int(k) != k or not 0 <= k <= n:
        raise ValueError(f"k must be an integer with 0 <= k <= n = {int(n)}, got {k!r}")
    k, n = int(k), int(n)
    z = _z(level)
    z2 = z * z
    centre = (k + z2 / 2.0) / (n + z2)
    half = z / (n + z2) * math.sqrt(k * (n - k) / n + z2 / 4.0)
    lo = 0.0 if k == 0 else max(0.0, centre - half)  # exact ends: rounding would give ±1e-17
    hi = 1.0 if k == n else min(1.0, centre + half)
    return lo, hi


def newcombe_paired(a, b, c, d, level: float = 0.95) -> tuple[float, float]:
    """Interval for p1 − p2 = (b − c)/n of two rates on the same n units: (lo, hi).

    The paired 2 × 2 table: a = both events, b = event in the first only, c = in the
    second only, d = neither; p1 = (a + b)/n, p2 = (a + c)/n. Newcombe's method 10
    (Newcombe 1998, "Improved confidence intervals for the difference between binomial
    proportions based on paired data", Stat. Med. 17:2635-2650): the Wilson intervals
    (l1, u1), (l2, u2) of p1 and p2 are combined square-and-add, with φ the correlation
    of the two indicators,

        lo = (p1 − p2) − sqrt((p1 − l1)² − 2φ(p1 − l1)(u2 − p2) + (u2 − p2)²)
        hi = (p1 − p2) + sqrt((p2 − l2)² − 2φ(p2 − l2)(u1 − p1) + (u1 − p1)²)

    φ = C / sqrt((a+b)(c+d)(a+c)(b+d)), with C = ad − bc − n/2 when ad − bc > n/2, 0 when
    0 ≤ ad − bc ≤ n/2, ad − bc when negative (Newcombe's correction), and φ = 0 when a
    margin is 0.

    This is the interval the benchmark reports (rather than a paired bootstrap over the
    starts) because it is closed form and deterministic, has close to nominal coverage
    in Newcombe's evaluation, and stays sensible when the discordant counts b, c are
    small, which is the common case here (tree and policy mostly agree): a bootstrap
    collapses to [0, 0] when b = c = 0, this gives an interval of width ~ 1/n.
    Allowed input: integers a, b, c, d ≥ 0 with n = a + b + c + d ≥ 1; 0 < level < 1.
    """
    level = _check_level(level)
    a, b, c, d = (_count(v, name) for v, name in ((a, "a"), (b, "b"), (c, "c"), (d, "d")))
    n = a + b + c + d
    if n < 1:
        raise ValueError("the paired table must hold at least one unit: a + b + c + d >= 1, got 0")
    p1, p2 = (a + b) / n, (a + c) / n
    l1, u1 = wilson(a + b, n, level)
    l2, u2 = wilson(a + c, n, level)
    margins = (a + b) * (c + d) * (a + c) * (b + d)
    phi = 0.0
    if margins > 0:
        cross = a * d - b * c
        num = cross - n / 2.0 if cross > n / 2.0 else (0.0 if cross >= 0 else float(cross))
        phi = num / math.sqrt(margins)
    diff = p1 - p2
    lo = diff - math.sqrt(max(0.0, (p1 - l1) ** 2 - 2 * phi * (p1 - l1) * (u2 - p2) + (u2 - p2) ** 2))
    hi = diff + math.sqrt(max(0.0, (p2 - l2) ** 2 - 2 * phi * (p2 - l2) * (u1 - p1) + (u1 - p1) ** 2))
    return max(-1.0, lo), min(1.0, hi)


def mcnemar_exact(b, c) -> float:
    """Exact McNemar test of p1 = p2 on paired data: the two-sided p-value.

    Under the null hypothesis each of the b + c discordant units is equally likely to
    be of either kind, so b ~ Binomial(b + c, 1/2); the p-value is the two-sided exact
    binomial test (``scipy.stats.binomtest``; McNemar 1947, Psychometrika 12:153-157, in
    its exact form). 1.0 when there are no discordant units.
    Allowed input: integers b, c ≥ 0.
    """
    from scipy.stats import binomtest

    b, c = _count(b, "b"), _count(c, "c")
    if b + c == 0:
        return 1.0
    return float(binomtest(b, b + c, 0.5, alternative="two-sided").pvalue)


def _bools(x, name: str) -> np.ndarray:
    x = np.asarray(x)
    if x.ndim != 1:
        raise ValueError(f"{name} must be a 1-D array of per-unit indicators, got shape {x.shape}")
    if x.dtype != bool:
        if not np.isin(x, (0, 1)).all():
            raise ValueError(f"{name} must hold booleans or 0 / 1 only")
        x = x.astype(bool)
    return x


def paired_rate_difference(x, y, level: float = 0.95) -> dict:
    """Rate of x minus rate of y, both measured on the same units (x[i], y[i]: unit i).

    Returns ``{"n", "rate_x", "rate_y", "diff", "ci": [lo, hi], "p_mcnemar",
    "discordant": [x only, y only]}`` (rates as fractions); the interval is
    ``newcombe_paired``, the p-value ``mcnemar_exact``.
    """
    x, y = _bools(x, "x"), _bools(y, "y")
    if x.shape != y.shape or len(x) == 0:
        raise ValueError(f"x and y must be non-empty and of one length, got {len(x)} and {len(y)}")
    a, b = int(np.sum(x & y)), int(np.sum(x & ~y))
    c, d = int(np.sum(~x & y)), int(np.sum(~x & ~y))
    lo, hi = newcombe_paired(a, b, c, d, level)
    n = len(x)
    return {"n": n, "rate_x": (a + b) / n, "rate_y": (a + c) / n, "diff": (b - c) / n, "ci": [lo, hi],
            "p_mcnemar": mcnemar_exact(b, c), "discordant": [b, c]}


def compare_outcomes(outcome_a, outcome_b, level: float = 0.95, crashed="crashed", docked="docked") -> dict:
    """Paired comparison of two controllers run from the same starts, A − B.

    ``outcome_a[i]``, ``outcome_b[i]``: the outcome of start i (labels or codes;
    ``crashed`` and ``docked`` name the values that count). Returns ``{"n", "crashed":
    paired_rate_difference(A crashed, B crashed), "docked": …}``.
    """
    a, b = np.asarray(outcome_a), np.asarray(outcome_b)
    if a.ndim != 1 or a.shape != b.shape or len(a) == 0:
        raise ValueError(f"the two outcome arrays must be 1-D, non-empty and of one length (the same starts), "
                         f"got shapes {a.shape} and {b.shape}")
    return {"n": len(a), "crashed": paired_rate_difference(a == crashed, b == crashed, level),
            "docked": paired_rate_difference(a == docked, b == docked, level)}


def episode_bootstrap(values, episode, n_boot: int = 2000, seed: int = 0, level: float = 0.95,
                      scale=None) -> dict:
    """Percentile intervals of per-column means, resampling episodes (clusters) with replacement.

    ``values`` (n_rows, k), e.g. |tree − policy| per output; ``episode`` (n_rows,) the
    episode of each row. Each resample draws E episodes with replacement out of the E
    present (numbered in sorted order of their ids), with ``np.random.default_rng(seed)
    .integers(0, E, size=(n_boot, E))``, and takes the ratio estimator Σ values / Σ rows
    over the drawn episodes (the mean over their rows; episodes differ in length). States
    of one episode are correlated, so the episode is the unit of resampling (the cluster
    bootstrap; Davison & Hinkley 1997, "Bootstrap Methods and their Application", §3.8);
    a state bootstrap would understate the spread. Percentile interval (Efron & Tibshirani
    1993, ch. 13). Vectorised: per-episode sums and counts, and a (n_boot, E) matrix of
    draw counts times them.

    Returns ``{"mean": (k,), "lo": (k,), "hi": (k,), "max": float, "max_lo", "max_hi",
    "n_episodes", "n_boot", "seed"}``; "max" is the largest column mean ÷ ``scale``
    (k,) (default 1), its interval the percentile interval of that maximum over the
    resamples. Allowed input: n_rows ≥ 1, n_boot an integer ≥ 1, 0 < level < 1.
    """
    level = _check_level(level)
    if isinstance(n_boot, bool) or int(n_boot) != n_boot or n_boot < 1:
        raise ValueError(f"n_boot must be an integer >= 1, got {n_boot!r}")
    v = np.asarray(values, dtype=np.float64)
    if v.ndim == 1:
        v = v[:, None]
    ep = np.asarray(episode)
    if v.ndim != 2 or ep.ndim != 1 or len(ep) != len(v):
        raise ValueError(f"values must be (n_rows, k) and episode (n_rows,), got {np.shape(values)} and "
                         f"{np.shape(episode)}")
    if len(v) == 0:
        raise ValueError("values must hold at least one row (n_rows >= 1), got 0")
    s = np.ones(v.shape[1]) if scale is None else np.asarray(scale, dtype=np.float64)
    if s.shape != (v.shape[1],) or not np.all(s > 0):
        raise ValueError(f"scale must be {v.shape[1]} positive numbers, got {scale!r}")
    _, inv = np.unique(ep, return_inverse=True)
    inv = inv.ravel()
    E = int(inv.max()) + 1
    sums = np.zeros((E, v.shape[1]))
    np.add.at(sums, inv, v)
    counts = np.bincount(inv, minlength=E).astype(np.float64)
    rng = np.random.default_rng(seed)
    draws = rng.integers(0, E, size=(int(n_boot), E))
    # times[b, e] = how often resample b drew episode e; one matrix product gives every resample's sums
    times = np.bincount((draws + E * np.arange(int(n_boot))[:, None]).ravel(), minlength=int(n_boot) * E)
    times = times.reshape(int(n_boot), E).astype(np.float64)
    means = (times @ sums) / (times @ counts)[:, None]
    q = [(1 - level) / 2, (1 + level) / 2]
    lo, hi = np.quantile(means, q, axis=0)
    mx = (means / s).max(axis=1)
    mean = v.mean(axis=0)
    max_lo, max_hi = np.quantile(mx, q)
    return {"mean": mean, "lo": lo, "hi": hi, "max": float((mean / s).max()), "max_lo": float(max_lo),
            "max_hi": float(max_hi), "n_episodes": E, "n_boot": int(n_boot), "seed": seed}


def t_interval(values, level: float = 0.95) -> tuple[float, float | None, float | None]:
    """(mean, lo, hi): Student-t interval of the mean of independent repeats (e.g. seeds).

    mean ± t_{n−1, (1+level)/2} · s / sqrt(n), s the sample standard deviation (Student
    1908). With one value there is no spread to estimate: (mean, None, None).
    Allowed input: at least one finite value; 0 < level < 1.
    """
    from scipy.stats import t

    level = _check_level(level)
    x = np.asarray(values, dtype=np.float64).ravel()
    if len(x) == 0 or not np.all(np.isfinite(x)):
        raise ValueError(f"values must be at least one finite number, got {values!r}")
    m = float(x.mean())
    if len(x) == 1:
        return m, None, None
    half = float(t.ppf((1 + level) / 2, len(x) - 1) * x.std(ddof=1) / math.sqrt(len(x)))
    return m, m - half, m + half
