"""Weather drawn per episode: current and mean wind from ranges, wind gusts from the NORSOK spectrum.

A variant names ranges (``DockingConfig``: ``current_speed_range``, ``current_direction_range``,
``wind_speed_range``, ``wind_direction_range``, ``wind_gusts``); each episode draws its own
weather from the episode's generator, so the same seed gives the same weather, gusts included.
Directions are those the current sets and the wind blows towards (rad, counter-clockwise from
east), as everywhere in ``envs.hydrodynamics``.

**Gusts** (longitudinal, along the mean wind direction): the NORSOK wind spectrum (NORSOK standard
N-003, the Frøya spectrum) as given in Fossen, *Handbook of Marine Craft Hydrodynamics and Motion
Control*, 2nd ed. (2021), ch. 10 (§10.1, wind), one-sided, in (m/s)²/Hz::

    S(f) = 320 (U₁₀/10)² (z/10)^0.45 / (1 + x^n)^(5/(3n)),
    x    = 172 f (z/10)^(2/3) (U₁₀/10)^(-3/4),      n = 0.468,

with f in Hz, U₁₀ the one-hour mean wind speed 10 m above the sea (m/s; here the episode's mean
wind) and z the height (m; ``GUST_HEIGHT`` = 10 m, the height the wind-load model's speed refers
to). It is used on 1/600 Hz ≤ f ≤ 0.5 Hz (``GUST_F_MIN``, ``GUST_F_MAX``; a choice): slower
changes than 10-minute periods belong to the episode's mean wind, and faster gusts than 2 s are
hardly coherent over a 30 m hull and a 0.25 s control step. The time series is a sum of sinusoids
with random phases::

    v_g(t) = Σ_k √(2 S(f_k) Δf) cos(2π f_k t + φ_k),   φ_k ~ U[0, 2π),

on the grid f_k = k Δf inside the band, Δf = 1 / max(600 s, episode duration), so that the series
never repeats within an episode and its variance is Σ S(f_k) Δf ≈ ∫ S df (U₁₀ = 10 m/s: σ = 0.91 m/s;
20 m/s: 2.35 m/s). The episode's wind speed at control step t is max(0, U₁₀ + v_g(t·dt)), held over
the step (zero-order hold at the 4 Hz control rate, 8 samples per period of the band's top frequency)
and applied before the step, as ``HullHydrodynamics.set_wind_speeds`` sets it, to both physics paths
(the compiled kernel's arrays and the engine plugin's state); the compiled control step does the
same products itself (``gust_kernel``, ``kernel_arrays``), the Python path through ``before_step``.

**Limits.** ``CURRENT_SPEED_LIMIT`` = 1.5 m/s and ``WIND_SPEED_LIMIT`` = 20 m/s are the suite's
envelope. Why there: Gunnerus can push at most about 119 kN sideways without turning (bow tunnel
50 kN at x = +18.28 m, balanced by the azimuths at x = -13.22 m; ``envs.vessel``); a 1.5 m/s beam
current takes 98 kN of it (the damping of ``envs.hydrodynamics`` at v_r = 1.5 m/s) and a 20 m/s
beam wind 35 kN more (``hydrodynamics.wind_force``), so the strongest draws are beyond what the
vessel can hold beam-on: headroom, not a task no heading can do (head-on, the same current takes
22 kN).
"""

from __future__ import annotations

import math

import numba
import numpy as np

CURRENT_SPEED_LIMIT = 1.5  # m/s, see the module docstring
WIND_SPEED_LIMIT = 20.0  # m/s, one-hour mean U10; gusts come on top
NORSOK_N = 0.468
GUST_HEIGHT = 10.0  # m
GUST_F_MIN = 1.0 / 600.0  # Hz, the band (module docstring)
GUST_F_MAX = 0.5  # Hz
GUST_MIN_PERIOD = 600.0  # s, the longest period of the band: the frequency grid's resolution


def norsok_spectrum(f, mean_speed: float, height: float = GUST_HEIGHT) -> np.ndarray:
    """NORSOK wind spectrum S(f) ((m/s)²/Hz) at frequencies ``f`` (Hz) for the one-hour mean wind
    ``mean_speed`` (m/s) at 10 m and the height ``height`` (m); zero wind has no gusts."""
    f = np.asarray(f, dtype=np.float64)
    if not (math.isfinite(mean_speed) and mean_speed >= 0):
        raise ValueError(f"mean_speed must be finite and >= 0 m/s, got {mean_speed!r}")
    if not (math.isfinite(height) and height > 0):
        raise ValueError(f"height must be finite and > 0 m, got {height!r}")
    if mean_speed == 0.0:
        return np.zeros_like(f)
    u, z = mean_speed / 10.0, height / 10.0
    x = 172.0 * f * z ** (2.0 / 3.0) * u ** -0.75
    return 320.0 * u**2 * z**0.45 / (1.0 + x**NORSOK_N) ** (5.0 / (3.0 * NORSOK_N))


def gust_frequencies(duration: float) -> tuple[np.ndarray, float]:
    """(f_k, Δf): the grid k Δf inside [GUST_F_MIN, GUST_F_MAX], Δf = 1 / max(600 s, duration)."""
    if not (math.isfinite(duration) and duration > 0):
        raise ValueError(f"duration must be finite and > 0 s, got {duration!r}")
    period = max(GUST_MIN_PERIOD, float(duration))
    df = 1.0 / period
    k = np.arange(math.ceil(GUST_F_MIN * period - 1e-9), math.floor(GUST_F_MAX * period + 1e-9) + 1)
    return k * df, df


@numba.njit(cache=True, nogil=True)
def _sum_of_cosines(freqs, amps, phases, dt, out):
    """out[j] = Σ_k amps[k] cos(2π freqs[k] j dt + phases[k])."""
    # Each term is rotated one step at a time (z ← z e^{iω dt}): four products instead of a cosine
    # per term and step, so a 1500-step episode of 300 terms costs ~0.5 ms at reset instead of ~14;
    # the rounding drift stays below 1e-12 of the amplitude (tests/envs/test_weather.py checks the spectrum).
    nk = freqs.shape[0]
    re, im = np.empty(nk), np.empty(nk)
    wr, wi = np.empty(nk), np.empty(nk)
    for k in range(nk):
        re[k], im[k] = amps[k] * math.cos(phases[k]), amps[k] * math.sin(phases[k])
        w = 2.0 * math.pi * freqs[k] * dt
        wr[k], wi[k] = math.cos(w), math.sin(w)
    for j in range(out.shape[0]):
        s = 0.0
        for k in range(nk):
            s += re[k]
            r = re[k] * wr[k] - im[k] * wi[k]
            im[k] = re[k] * wi[k] + im[k] * wr[k]
            re[k] = r
        out[j] = s


def gust_series(mean_speed: float, phases: np.ndarray, dt: float, n: int) -> np.ndarray:
    """v_g at t = 0, dt, …, (n-1)·dt (m/s) for the mean wind ``mean_speed`` and the component
    phases ``phases`` (one per frequency of ``gust_frequencies(n * dt)``)."""
    if int(n) != n or n < 1:
        raise ValueError(f"n must be an integer >= 1, got {n!r}")
    freqs, df = gust_frequencies(n * dt)
    phases = np.ascontiguousarray(phases, dtype=np.float64)
    if phases.shape != freqs.shape:
        raise ValueError(f"need one phase per frequency ({freqs.size}), got shape {phases.shape}")
    amps = np.sqrt(2.0 * norsok_spectrum(freqs, mean_speed) * df)
    out = np.empty(int(n))
    _sum_of_cosines(freqs, amps, phases, float(dt), out)
    return out


@numba.njit(cache=True, nogil=True)
def gust_kernel(mean_wind, gust, steps, out):
    """out[i] = max(mean speed + v_g of hull i's step ``steps[i]`` (the last past the end), 0), with
    numpy's maximum: it keeps a -0.0 and a NaN, as ``np.maximum(x, 0.0)`` does."""
    last = gust.shape[1] - 1
    for i in range(out.shape[0]):
        v = mean_wind[i, 0] + gust[i, min(steps[i], last)]
        out[i] = v if (v >= 0.0 or v != v) else 0.0
    return out


def check_range(name: str, value, low: float, high: float, unit: str):
    """``value`` as a (lo, hi) tuple of floats with low <= lo <= hi <= high, or None; ValueError
    naming ``name`` and the allowed range otherwise."""
    if value is None:
        return None
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be None or (low, high) in {unit}, got {value!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and low <= lo <= hi <= high):
        raise ValueError(f"{name} must be (low, high) with {low:g} <= low <= high <= {high:g} {unit}, "
                         f"got {value!r}")
    return (lo, hi)


class EpisodeWeather:
    """Per-hull weather of the episodes in one ``HarbourSimulation``: drawn at reset, gusts per step.

    ``current`` / ``wind``: (speed range, direction range) to draw from, or None to keep the
    simulation's fixed setting; ``gusts``: add NORSOK gusts to each episode's mean wind
    (``base_wind`` is the fixed mean wind (speed, direction) used when ``wind`` is None).
    """

    def __init__(self, sim, max_episode_steps: int, *, current=None, wind=None, gusts: bool = False,
                 base_wind: tuple[float, float] = (0.0, 0.0)):
        self.sim = sim
        self.current, self.wind, self.gusts = current, wind, bool(gusts)
        n, steps = sim.n, int(max_episode_steps)
        self.dt = sim.control_dt
        self.n_freqs = gust_frequencies(steps * self.dt)[0].size
        self.mean_wind = np.tile(np.asarray(base_wind, dtype=np.float64), (n, 1))  # (speed, direction)
        self.current_now = np.zeros((n, 2))
        self.gust = np.zeros((n, steps))  # v_g at the start of each control step
        self._speed = np.zeros(n)

    def draw(self, hull: int, rng: np.random.Generator) -> None:
        """Draw hull ``hull``'s episode weather from ``rng`` (current, mean wind, gust phases; only
        what the variant draws, in that order) and apply it."""
        hydro = self.sim.hydro
        if self.current is not None:
            (s_lo, s_hi), (d_lo, d_hi) = self.current
            speed, direction = rng.uniform(s_lo, s_hi), rng.uniform(d_lo, d_hi)
            self.current_now[hull] = speed, direction
            hydro.set_disturbance(current_speed=speed, current_direction=direction, hulls=[hull])
        if self.wind is not None:
            (s_lo, s_hi), (d_lo, d_hi) = self.wind
            self.mean_wind[hull] = rng.uniform(s_lo, s_hi), rng.uniform(d_lo, d_hi)
        if self.gusts:
            phases = rng.uniform(0.0, 2.0 * math.pi, self.n_freqs)
            self.gust[hull] = gust_series(float(self.mean_wind[hull, 0]), phases, self.dt, self.gust.shape[1])
        if self.wind is not None or self.gusts:
            speed = max(0.0, float(self.mean_wind[hull, 0] + self.gust[hull, 0]))
            hydro.set_disturbance(wind_speed=speed, wind_direction=float(self.mean_wind[hull, 1]), hulls=[hull])

    def wind_speed(self, steps: np.ndarray) -> np.ndarray:
        """(n,) wind speed (m/s) of each hull's control step ``steps`` (held at the last one past the end)."""
        return gust_kernel(self.mean_wind, self.gust, np.asarray(steps, dtype=np.int64), self._speed)

    def kernel_arrays(self) -> dict:
        """The arrays of the compiled control step's gusts (``_kernels.hook_arrays``), held by
        address: the mean winds, the gust series, the speeds it writes, and the applier's
        (``HullHydrodynamics.gust_arrays``)."""
        return dict(gust_mean=self.mean_wind, gust=self.gust, wind_speed=self._speed, **self.sim.hydro.gust_arrays())

    def before_step(self, steps: np.ndarray) -> None:
        """Set every hull's gusting wind for the control step that follows ``steps`` steps."""
        if self.gusts:
            self.sim.hydro.set_wind_speeds(self.wind_speed(steps))
