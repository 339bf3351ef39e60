"""What the agent sees: the navigation system's noise and latency on top of the true state.

The task (reward, outcome) and ``info`` always use the true state; only the observation is
corrupted. The navigation estimates — position (x, y), heading ψ, body velocities (u, v) and
yaw rate r — get noise, and x̃, ỹ, ψ̃ are computed from the noisy pose exactly as the true
ones are from the true pose (``_kernels.observe``). The contact flag l and the obstacle range
and bearing (d_o, ψ̃_o: a ranging sensor fixed to the hull, which measures relative to the hull
itself) stay true.

Noise model, per control step, independent between steps (white at the 4 Hz control rate),
seeded per episode from the episode's generator:

========================  =========================  ==================================================
quantity                  standard deviation          source
========================  =========================  ==================================================
x, y (each axis)          0.45 m / √2 = 0.32 m        DGNSS receiver: NovAtel SMART-AG, technical
                                                      specifications (user manual, appendix A.1):
                                                      DGPS position accuracy 0.45 m RMS, read as the
                                                      horizontal RMS and split equally over the axes
u, v (each axis)          0.03 m/s                    the same table: velocity accuracy 0.03 m/s RMS
ψ                         0.25° · sec φ = 0.56°       IMO Resolution A.424(XI), performance standards
                                                      for gyro-compasses, §4.1.2: RMS of the readings
                                                      about their mean < 0.25° × secant latitude
ψ bias (per episode)      U[-1.68°, 1.68°]            the same §4.1.2: settle point error within
                                                      ±0.75° × secant latitude
r                         0.5 °/min                   IMO Resolution A.526(13), performance standards
                                                      for rate-of-turn indicators: error within
                                                      0.5 °/min plus 5 % of the indicated rate (the
                                                      proportional part left out)
========================  =========================  ==================================================

φ = 63.44° N (``NAV_LATITUDE``, Trondheim: ``TRONDHEIM.origin_lat``), sec φ = 2.24. The IMO figures
are the minimum a type-approved gyro-compass must meet, so they are an upper bound on a real one's
error, not a typical value.

**Delay**: an observation ``delay`` of k control steps shows the agent, at step t, the
measurement of step max(t - k, 0) (the reset's measurement until k steps have passed).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from .harbour import TRONDHEIM

NAV_LATITUDE = TRONDHEIM.origin_lat  # deg N
_SEC = 1.0 / math.cos(math.radians(NAV_LATITUDE))
POSITION_NOISE = 0.45 / math.sqrt(2.0)  # m, each axis
VELOCITY_NOISE = 0.03  # m/s, each axis
HEADING_NOISE = math.radians(0.25) * _SEC  # rad
HEADING_BIAS = math.radians(0.75) * _SEC  # rad, |bias| at most
YAW_RATE_NOISE = math.radians(0.5) / 60.0  # rad/s
MAX_DELAY = 40  # control steps (10 s): beyond, the observation is too stale to dock on
NOISE_LIMITS = {"position_noise": (10.0, "m"), "heading_noise": (math.radians(10.0), "rad"),
                "heading_bias": (math.radians(10.0), "rad"), "velocity_noise": (1.0, "m/s"),
                "yaw_rate_noise": (0.1, "rad/s")}


@numba.njit(cache=True, nogil=True)
def _measure(pose, nu, true_obs, noise, bias, berth, out):
    """out (n, 9) = the observation computed from the noisy pose and velocities (noise (n, 6) in
    [x, y, ψ, u, v, r] order, heading bias (n,)); l, d_o, ψ̃_o copied from ``true_obs``."""
    n = pose.shape[0]
    for i in range(n):
        x = pose[i, 0] + noise[i, 0]
        y = pose[i, 1] + noise[i, 1]
        psi = pose[i, 2] + noise[i, 2] + bias[i]
        c, s = math.cos(psi), math.sin(psi)
        dx, dy = berth[0] - x, berth[1] - y
        out[i, 0] = c * dx + s * dy
        out[i, 1] = -s * dx + c * dy
        a = berth[2] - psi
        out[i, 2] = (a + math.pi) % (2.0 * math.pi) - math.pi
        out[i, 3] = nu[i, 0] + noise[i, 3]
        out[i, 4] = nu[i, 1] + noise[i, 4]
        out[i, 5] = nu[i, 2] + noise[i, 5]
        for j in range(6, 9):
            out[i, j] = true_obs[i, j]


@numba.njit(cache=True, nogil=True)
def _take_noise(pool, used, hulls, noise):
    """noise[h] = the next unused row of hull h's pool, for h in ``hulls``; returns how many of
    them have used their pool up (to be refilled before the next take)."""
    empty = 0
    for h in hulls:
        k = used[h]
        for j in range(6):
            noise[h, j] = pool[h, k, j]
        used[h] = k + 1
        if k + 1 == pool.shape[1]:
            empty += 1
    return empty


@numba.njit(cache=True, nogil=True)
def _delay_line(measured, ring, steps, delay, obs):
    """Store each hull's measurement of step ``steps`` in its delay line and show it the one of
    step max(steps - delay, 0)."""
    k = delay + 1
    for i in range(measured.shape[0]):
        slot = steps[i] % k
        for j in range(9):
            ring[i, slot, j] = measured[i, j]
        shown = max(steps[i] - delay, 0) % k
        for j in range(9):
            obs[i, j] = ring[i, shown, j]


@numba.njit(cache=True, nogil=True)
def step_kernel(noisy, measure, pool, used, rows, noise, pose, nu, true_obs, bias, berth, measured, ring, steps,
             delay, obs):
    """``ObservationModel.step`` in one call: take the noise (if ``noisy``), measure (if
    ``measure``, else the true observation), delay. Returns how many pools were used up."""
    empty = _take_noise(pool, used, rows, noise) if noisy else 0
    if measure:
        _measure(pose, nu, true_obs, noise, bias, berth, measured)
    else:  # delay alone: the true observation, bit for bit
        measured[:] = true_obs
    _delay_line(measured, ring, steps, delay, obs)
    return empty


class ObservationModel:
    """The agent's observations of the hulls of one ``HarbourSimulation``: noise and delay.

    ``position_noise`` (m), ``heading_noise`` (rad), ``velocity_noise`` (m/s), ``yaw_rate_noise``
    (rad/s): standard deviations; ``heading_bias`` (rad): each episode's constant heading error is
    drawn from U[-heading_bias, heading_bias]; ``delay``: control steps.
    """

    # Each episode's noise comes from its own generator, one draw of 6 per measurement. They are
    # drawn POOL rows at a time: numpy's Generator gives the same stream in one call of (POOL, 6)
    # as in POOL calls of 6, so the pool changes no bit and costs one Python call per POOL steps.
    POOL = 64

    def __init__(self, sim, *, position_noise: float = 0.0, heading_noise: float = 0.0,
                 heading_bias: float = 0.0, velocity_noise: float = 0.0, yaw_rate_noise: float = 0.0,
                 delay: int = 0):
        n = sim.n
        self.sigma = np.array([position_noise, position_noise, heading_noise, velocity_noise, velocity_noise,
                               yaw_rate_noise], dtype=np.float64)
        self.heading_bias = float(heading_bias)
        self.noisy = bool(np.any(self.sigma > 0))
        self.delay = int(delay)
        self.berth = sim._berth
        self.bias = np.zeros(n)
        self.rngs: list[np.random.Generator | None] = [None] * n
        self.pool = np.zeros((n, self.POOL if self.noisy else 0, 6))  # noise rows, already scaled by sigma
        self.used = np.zeros(n, dtype=np.int64)  # rows of each hull's pool taken
        self.noise = np.zeros((n, 6))
        self.measured = np.zeros((n, 9))
        self.ring = np.zeros((n, self.delay + 1, 9))  # slot t % (delay + 1): measurement of step t
        self.obs = np.zeros((n, 9))  # what the agent sees now
        self._rows = np.arange(n)
        self.pools_empty = np.zeros(1, dtype=np.int64)  # how many pools the last compiled step used up

    @property
    def measures(self) -> bool:
        """Whether the observation is computed from a corrupted pose (else: the true one, delayed)."""
        return self.noisy or self.heading_bias != 0.0

    def kernel_arrays(self) -> dict:
        """The arrays of the compiled control step's sensor model (``_kernels.hook_arrays``), held
        by address; after a step that leaves ``pools_empty[0]`` above 0, call ``refill``."""
        return dict(noise_pool=self.pool, noise_used=self.used, noise=self.noise, heading_bias=self.bias,
                    measured=self.measured, delay_ring=self.ring, agent_obs=self.obs, pools_empty=self.pools_empty)

    def refill(self) -> None:
        """Draw new noise for every hull whose pool is used up."""
        for h in np.flatnonzero(self.used == self.POOL):
            self._refill(int(h))

    def draw(self, hull: int, rng: np.random.Generator) -> None:
        """Draw hull ``hull``'s episode from ``rng``: the heading bias, then the seed of its noise."""
        self.bias[hull] = rng.uniform(-self.heading_bias, self.heading_bias) if self.heading_bias > 0 else 0.0
        if self.noisy:
            self.rngs[hull] = np.random.default_rng(int(rng.integers(2**63)))
            self._refill(hull)

    def _refill(self, hull: int) -> None:
        self.pool[hull] = self.rngs[hull].standard_normal((self.POOL, 6)) * self.sigma
        self.used[hull] = 0

    def _measure(self, sensed: dict, hulls) -> None:
        if not self.noisy and self.heading_bias == 0.0:  # delay alone: the true observation, bit for bit
            self.measured[:] = sensed["obs"]
            return
        if self.noisy and _take_noise(self.pool, self.used, hulls, self.noise):
            self.refill()
        _measure(sensed["pose"], sensed["nu"], sensed["obs"], self.noise, self.bias, self.berth, self.measured)

    def reset(self, hulls: np.ndarray, sensed: dict) -> np.ndarray:
        """The reset observation of ``hulls`` (fills their delay line); returns the (n, 9) agent view."""
        self._measure(sensed, np.asarray(hulls, dtype=np.int64))
        self.ring[hulls] = self.measured[hulls, None, :]
        self.obs[hulls] = self.measured[hulls]
        return self.obs

    def step(self, sensed: dict, steps: np.ndarray) -> np.ndarray:
        """The observation of every hull after a control step (``steps``: steps taken so far)."""
        # What reset's _measure and the delay line do, in one compiled call a step.
        if step_kernel(self.noisy, self.measures, self.pool, self.used, self._rows, self.noise,
                    sensed["pose"], sensed["nu"], sensed["obs"], self.bias, self.berth, self.measured, self.ring,
                    steps, self.delay, self.obs):
            self.refill()
        return self.obs
