"""Optional reward shaping for docking: a TorchRL transform (``DockingShaping``) and its weights.

``ShapingParams`` holds the weights; every weight is 0 by default, and then ``agents.trainer``
does not add the transform. The training recipe sets them through ``env.shaping`` (its values are in
``agents.config``). Docking needs an aligned, slow approach that ends in the env's
3 m / 10° / 0.5 m/s box at the berth, about 7 m of hull clearance off the quay, and the
env's own straight-line progress reward (0.1 /m) pays almost nothing per step over the
last metres. The terms below reward that approach without changing which outcome
counts as docked.

Potential-based terms (Ng et al. 1999 with γ = 1)::

    Φ(s) = -k_dist · d_t - (k_heading · |ψ̃| / π + k_speed · U) · exp(-d_t / ℓ)
           - k_near · ℓ_near · (1 - exp(-d_t / ℓ_near)) - k_obstacle · exp(-d_o / ℓ_o)
           - k_geodesic · G(p)
    r'   = r + scale · (Φ(s') - Φ(s))

``d_t`` (m) is the distance from the CG to a target point ``offset`` m from the berth
point towards open water (the berth frame's +y, away from the quay), ψ̃ (rad) the heading
error, U = |(u, v)| (m/s) the speed and d_o (m) the hull's distance to the nearest
obstacle, all read from the raw observation (paper eq. 2: the berth in the body frame is
(x̃, ỹ), the berth frame's +y axis in the body frame is (-sin ψ̃, cos ψ̃)). Over an episode
these terms sum to Φ(s_T) - Φ(s_0), so they cannot be farmed by circling.

* **Distance pull** ``k_dist`` (1/m): the straight-line pull towards the target.
* **Heading and speed near the berth** ``k_heading`` (per π rad of heading error),
  ``k_speed`` (1/(m/s)), fading over ``length`` ℓ (m): arrive aligned and slow.
* **Near-field pull** ``k_near`` (1/m at the berth), fading beyond ``near_length`` ℓ_near
  (m). Why: the final metres pay 0.1-0.2 /m at 0.1-0.3 m/s, ~0.005 a step, which is lost
  in the critic's noise; without this pull the deterministic policy parks 10-15 m off
  the berth.
* **Soft wall** ``k_obstacle`` (the potential at contact, d_o = 0), fading over
  ``obstacle_length`` ℓ_o (m), before the hard one (contact = crash, -50). With
  k_obstacle 2 and ℓ_o 5 m it pushes 0.27 /m at d_o = 2 m and costs 0.47 at the berth
  (d_o = 7.2 m); it refunds what it took when the hull moves away. Without it the policy
  scrapes the quay at 0.1-0.5 m/s 7-15 m from the berth.
* **Geodesic pull** ``k_geodesic`` (1/m of path length, ``agents.geodesic``): G is the
  cost-weighted path length from the CG to the berth through the water (the CG's position
  p is recovered from x̃, ỹ, ψ̃ and the berth pose), on a grid of ``geodesic_resolution``
  m, with a path cost rising by up to ``geodesic_penalty`` per metre within
  ``geodesic_margin`` m of the obstacles (of the kinds in ``geodesic_margin_kinds``, all
  when empty; faded out within ``geodesic_free_radius`` m of the berth); with ``geodesic_line_of_sight`` 1 it is
  the straight-line distance wherever the berth is in sight. Used instead of the
  straight-line pull (env ``c_progress`` and ``k_dist`` 0), it pays for every metre of the
  detour out of the slips behind Pir 1 and Pir 2, where the straight line runs through the
  pier.

Two per-step costs are *not* potential-based, on purpose; they change which policies are
optimal, never what counts as docked:

* **Linger cost** ``k_linger`` (per step), ``linger_length`` ℓ_linger (m)::

      r' -= scale · k_linger · min(d_t', ℓ_linger) / ℓ_linger        (d_t' after the step)

  k_linger per step beyond ℓ_linger (a time cost), fading to 0 at the target. Why: a
  potential pays as much for a slow arrival as for a quick one, so nothing but the
  discount asks for speed; without this cost a policy crawls the last 10 m at
  0.1-0.2 m/s, docks after a median of 905 of the 1500 steps and times out 3-12 m off
  the berth on some starts.
* **Closing-speed cost** ``k_closing`` (per step per m/s), ``closing_time`` T_close (s)::

      r' -= scale · k_closing · max(0, w' - d_o' / T_close),   w = u cos ψ̃_o + v sin ψ̃_o

  on the speed w towards the nearest obstacle point above what would reach it in T_close
  (10 s: 2 m/s at 20 m, 0.7 m/s at the berth's 7.2 m). Why: the soft wall takes back at
  most k_obstacle whatever the speed, while a hull at 3 m/s needs tens of metres to stop
  or turn; without this cost policies crash onto Pir 1's tip at 3-4 m/s. It asks for
  braking, never for distance.

Choosing the weights: the near-field heading and speed terms grow as d_t shrinks, so
unless the vessel is already aligned and slow they pull *away* from the berth by up to
(k_heading + k_speed · U) / ℓ per metre. Keep that below the distance pull (env
``c_progress`` + ``k_dist``, or ``k_geodesic``), or the potential has a barrier: with
k_heading 5, k_speed 2, ℓ 20 m the deterministic policy holds an aligned pose 20-50 m off
the berth and times out. k_heading 1, k_speed 0.5 keep the barrier under 0.1 /m against a
0.2 /m pull. ``scale`` multiplies every term.
"""

from __future__ import annotations

import dataclasses
import math

import numba
import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.data import Unbounded
from torchrl.envs.transforms import Transform


@dataclasses.dataclass(frozen=True)
class ShapingParams:
    offset: float = 0.0  # m, target point from the berth towards open water (+y of the berth frame)
    k_dist: float = 0.0  # 1/m
    k_heading: float = 0.0
    k_speed: float = 0.0  # 1/(m/s)
    length: float = 20.0  # m
    k_near: float = 0.0  # 1/m at the berth
    near_length: float = 15.0  # m
    k_obstacle: float = 0.0  # potential at contact (d_o = 0)
    obstacle_length: float = 5.0  # m
    k_geodesic: float = 0.0  # 1/m of cost-weighted path length G (agents.geodesic)
    k_linger: float = 0.0  # cost per step at or beyond linger_length (not potential-based)
    linger_length: float = 15.0  # m
    k_closing: float = 0.0  # cost per step per m/s of closing speed above d_o / closing_time (not potential-based)
    closing_time: float = 10.0  # s, time to reach the nearest obstacle at which the closing speed starts to cost
    geodesic_resolution: float = 2.0  # m, grid of G
    geodesic_margin: float = 25.0  # m, clearance below which the path cost rises
    geodesic_penalty: float = 2.0  # extra path cost per metre at zero clearance
    geodesic_free_radius: float = 0.0  # m from the berth within which the penalty is off (fading to 2x)
    # Obstacle kinds (comma-separated, envs.harbour.OBSTACLE_KINDS) whose clearance raises G's
    # cost; "" = every obstacle. "pier": G is the straight line except round the pier tips.
    geodesic_margin_kinds: str = ""
    # 1: G is exactly the straight-line distance wherever the berth is in sight over cost-1
    # water (agents.geodesic, line_of_sight); 0: the grid's path length everywhere.
    geodesic_line_of_sight: float = 0.0
    scale: float = 1.0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.name == "geodesic_margin_kinds":
                if not isinstance(value, str):
                    raise ValueError(f"shaping geodesic_margin_kinds must be a string such as 'pier', got {value!r}")
                from .geodesic import parse_margin_kinds

                parse_margin_kinds(value)
                continue
            if not (isinstance(value, (int, float)) and math.isfinite(value)):
                raise ValueError(f"shaping {f.name} must be a finite number, got {value!r}")
        for name, unit in (("length", "m"), ("near_length", "m"), ("obstacle_length", "m"),
                           ("linger_length", "m"), ("closing_time", "s")):
            if getattr(self, name) <= 0:
                raise ValueError(f"shaping {name} must be > 0 {unit}, got {getattr(self, name)!r}")
        if self.geodesic_line_of_sight not in (0, 1):
            raise ValueError(f"shaping geodesic_line_of_sight must be 0 or 1, got {self.geodesic_line_of_sight!r}")
        if self.k_linger < 0:
            raise ValueError(f"shaping k_linger must be >= 0 (a cost per step), got {self.k_linger!r}")
        if self.k_closing < 0:
            raise ValueError(f"shaping k_closing must be >= 0 (a cost per step per m/s), got {self.k_closing!r}")

    @property
    def active(self) -> bool:
        return any(v != 0.0 for v in (self.k_dist, self.k_heading, self.k_speed, self.k_near, self.k_obstacle,
                                      self.k_geodesic, self.k_linger, self.k_closing))

    def field(self, harbour_name: str, berth_index: int):
        """The geodesic field this shaping reads (None when ``k_geodesic`` is 0)."""
        if not self.k_geodesic:
            return None
        from .geodesic import geodesic_field, parse_margin_kinds

        return geodesic_field(harbour_name, int(berth_index), float(self.geodesic_resolution),
                              float(self.geodesic_margin), float(self.geodesic_penalty),
                              free_radius=float(self.geodesic_free_radius),
                              margin_kinds=parse_margin_kinds(self.geodesic_margin_kinds),
                              line_of_sight=bool(self.geodesic_line_of_sight))


def target_distance(obs: torch.Tensor, p: ShapingParams) -> torch.Tensor:
    """d_t (m): CG to the target point ``offset`` m from the berth towards open water, (…, 9) → (…)."""
    x, y, psi = obs[..., 0], obs[..., 1], obs[..., 2]
    return torch.hypot(x - p.offset * torch.sin(psi), y + p.offset * torch.cos(psi))


def linger_cost(obs: torch.Tensor, p: ShapingParams) -> torch.Tensor:
    """k_linger · min(d_t, ℓ_linger) / ℓ_linger for raw observations (…, 9) → (…, 1) (≥ 0)."""
    d = target_distance(obs, p)
    return (p.k_linger * d.clamp(max=p.linger_length) / p.linger_length).unsqueeze(-1)


def closing_speed(obs: torch.Tensor) -> torch.Tensor:
    """w (m/s): the CG's speed towards the nearest obstacle point, (…, 9) → (…).

    ψ̃_o is that point's bearing from the CG relative to the heading, so its unit vector in
    the body frame is (cos ψ̃_o, sin ψ̃_o), and w = u cos ψ̃_o + v sin ψ̃_o (Fossen ch. 2:
    ν = (u, v) is the body-frame velocity, rotated into the world by R(ψ)).
    """
    u, v, bearing = obs[..., 3], obs[..., 4], obs[..., 8]
    return u * torch.cos(bearing) + v * torch.sin(bearing)


def closing_cost(obs: torch.Tensor, p: ShapingParams) -> torch.Tensor:
    """k_closing · max(0, w - d_o / T) for raw observations (…, 9) → (…, 1) (≥ 0)."""
    allowed = obs[..., 7].clamp(min=0.0) / p.closing_time
    return (p.k_closing * (closing_speed(obs) - allowed).clamp(min=0.0)).unsqueeze(-1)


def potential(obs: torch.Tensor, p: ShapingParams, field=None) -> torch.Tensor:
    """Φ(s) for raw observations (…, 9) → (…, 1) in their dtype; ``field`` is ``p.field(...)``
    when k_geodesic ≠ 0. One compiled loop over the rows (``_potential_rows``) in float64,
    rounded once to the observations' dtype: the formula of ``potential_torch`` (tested against
    it), without its ~30 small tensor operations on every control step of training."""
    if p.k_geodesic and field is None:
        raise ValueError("shaping k_geodesic != 0 needs the harbour's geodesic field (ShapingParams.field)")
    rows = np.ascontiguousarray(obs.detach().cpu().numpy().reshape(-1, obs.shape[-1]), dtype=np.float64)
    coef = np.array([p.offset, p.k_dist, p.k_heading, p.k_speed, p.length, p.k_near, p.near_length,
                     p.k_obstacle, p.obstacle_length, p.k_geodesic], dtype=np.float64)
    if p.k_geodesic:
        grid = field.values
        where = np.array([field.x0, field.y0, field.resolution, *field.berth], dtype=np.float64)
    else:
        grid, where = _NO_GRID, np.zeros(6)
    out = np.empty(len(rows))
    _potential_rows(rows, coef, grid, where, out)
    return torch.from_numpy(out).to(obs.dtype).reshape(*obs.shape[:-1], 1)


_NO_GRID = np.zeros((2, 2), dtype=np.float32)


@numba.njit(cache=True, nogil=True)
def _potential_rows(obs, coef, grid, where, out):
    """``potential``'s rows: coef = (offset, k_dist, k_heading, k_speed, ℓ, k_near, ℓ_near,
    k_obstacle, ℓ_o, k_geodesic); where = (x0, y0, h, berth x, y, ψ) of ``grid`` (G)."""
    offset, k_dist, k_heading, k_speed, length, k_near, near_length, k_obstacle, obstacle_length, k_geo = coef
    x0, y0, h, bx, by, bpsi = where
    ny, nx = grid.shape
    for n in range(obs.shape[0]):
        x, y, psi, u, v = obs[n, 0], obs[n, 1], obs[n, 2], obs[n, 3], obs[n, 4]
        d = math.hypot(x - offset * math.sin(psi), y + offset * math.cos(psi))
        phi = -k_dist * d - (k_heading * abs(psi) / math.pi + k_speed * math.hypot(u, v)) * math.exp(-d / length)
        if k_near != 0.0:
            phi -= k_near * near_length * (1.0 - math.exp(-d / near_length))
        if k_obstacle != 0.0:
            phi -= k_obstacle * math.exp(-max(obs[n, 7], 0.0) / obstacle_length)
        if k_geo != 0.0:
            # the CG in the harbour frame (agents.geodesic.world_position), then G bilinear
            # with the grid's edge for points off it (agents.geodesic.interpolate)
            c, s = math.cos(bpsi - psi), math.sin(bpsi - psi)
            fx = min(max((bx - (c * x - s * y) - x0) / h, 0.0), nx - 1.0)
            fy = min(max((by - (s * x + c * y) - y0) / h, 0.0), ny - 1.0)
            j = min(max(int(math.floor(fx)), 0), nx - 2)
            i = min(max(int(math.floor(fy)), 0), ny - 2)
            tx, ty = fx - j, fy - i
            g = ((1.0 - ty) * ((1.0 - tx) * grid[i, j] + tx * grid[i, j + 1])
                 + ty * ((1.0 - tx) * grid[i + 1, j] + tx * grid[i + 1, j + 1]))
            phi -= k_geo * g
        out[n] = phi


def potential_torch(obs: torch.Tensor, p: ShapingParams, field=None) -> torch.Tensor:
    """``potential`` as tensor operations in ``obs``'s dtype: the formula's reference."""
    psi, u, v = obs[..., 2], obs[..., 3], obs[..., 4]
    d = target_distance(obs, p)
    near = torch.exp(-d / p.length)
    phi = -p.k_dist * d - (p.k_heading * psi.abs() / torch.pi + p.k_speed * torch.hypot(u, v)) * near
    if p.k_near:
        phi = phi - p.k_near * p.near_length * (1.0 - torch.exp(-d / p.near_length))
    if p.k_obstacle:
        phi = phi - p.k_obstacle * torch.exp(-obs[..., 7].clamp(min=0.0) / p.obstacle_length)
    if p.k_geodesic:
        if field is None:
            raise ValueError("shaping k_geodesic != 0 needs the harbour's geodesic field (ShapingParams.field)")
        from .geodesic import geodesic_distance

        phi = phi - p.k_geodesic * geodesic_distance(obs, field).to(phi.dtype)
    return phi.unsqueeze(-1)


class DockingShaping(Transform):
    """Adds ``scale · (Φ(s') - Φ(s) - linger(s') - closing(s'))`` to ``reward``; carries Φ(s) as ``shaping_potential``.

    Must come before ``ObservationNorm`` in the transform stack (it reads raw observations).
    """

    def __init__(self, params: ShapingParams, harbour_name: str = "trondheim", berth_index: int = 0, *,
                 berths: list[tuple[str, int]] | None = None):
        """``berths``: (harbour name, berth index) of each vessel, for a mixed env whose vessels
        dock at different berths (the geodesic field is the berth's); None: all at the one given."""
        super().__init__(in_keys=["observation"], out_keys=["shaping_potential"])
        self.params = params
        self.field = params.field(harbour_name, berth_index)
        self._groups = None
        if berths is not None and len(set(berths)) > 1:
            keys = sorted(set(berths))
            self._groups = [(torch.tensor([i for i, b in enumerate(berths) if b == key]), params.field(*key))
                            for key in keys]

    def potential(self, obs: torch.Tensor) -> torch.Tensor:
        """Φ of raw observations (N, 9) → (N, 1), each vessel's with its berth's field."""
        if self._groups is None:
            return potential(obs, self.params, self.field)
        out = torch.empty(obs.shape[0], 1, dtype=obs.dtype)
        for rows, field in self._groups:
            out[rows] = potential(obs[rows], self.params, field).to(obs.dtype)
        return out

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        tensordict_reset.set("shaping_potential", self.potential(tensordict_reset.get("observation")))
        return tensordict_reset

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        phi_next = self.potential(next_tensordict.get("observation"))
        phi = tensordict.get("shaping_potential")
        reward = next_tensordict.get("reward")
        extra = phi_next - phi
        if self.params.k_linger:
            extra = extra - linger_cost(next_tensordict.get("observation"), self.params)
        if self.params.k_closing:
            extra = extra - closing_cost(next_tensordict.get("observation"), self.params)
        next_tensordict.set("reward", reward + self.params.scale * extra.to(reward.dtype))
        next_tensordict.set("shaping_potential", phi_next)
        return next_tensordict

    def transform_observation_spec(self, observation_spec):
        shape = (*self.parent.batch_size, 1)
        observation_spec["shaping_potential"] = Unbounded(shape=shape, dtype=torch.float32,
                                                         device=observation_spec.device)
        return observation_spec

    def _apply_transform(self, obs: torch.Tensor) -> torch.Tensor:  # not used (no in_keys mapping)
        return obs
