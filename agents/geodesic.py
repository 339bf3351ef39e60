"""Geodesic (path) distance to the berth through the harbour's water, for reward shaping.

Why: the env's progress term and the shaping's ``k_dist`` pull along the straight line to
the berth. From a start in a slip behind Pir 1 or Pir 2 that line runs through the pier,
and a policy shaped by the straight-line pull crashes there (~15 % of starts lie behind
the piers, and they make most of such a policy's crashes). A potential on the distance
*around* the obstacles, Φ = -k · G(p), pays for every metre along the way round instead
(Ng et al. 1999: a potential changes the credit per step, not which policies are optimal).

G solves the eikonal equation |∇G| = c(p) on a grid with Dijkstra's algorithm on a
16-neighbour stencil (edge lengths 1, √2, √5 cells: a path between two stencil
directions φ apart is at most 1/cos(φ/2) - 1 too long, 2.75 % here against the
8-neighbour stencil's 8.2 %). The cost c is 1 in open water and rises towards obstacles,

    c(p) = 1 + penalty · clip((margin - s(p)) / margin, 0, 1)²,   s = signed clearance (m)

so the geodesics keep off quays and pier tips (the hull reaches 19.3 m ahead of the CG);
with ``free_radius`` R > 0 the penalty fades in between R and 2R from the berth point (factor
clip((r - R) / R, 0, 1)), so that near the berth, which lies beside a quay, G is the plain
path length and its pull points straight at the berth;
with ``margin_kinds`` (e.g. ``("pier",)``) only obstacles of those kinds raise the cost, so
that G is the straight line wherever the berth is in sight clear of the piers' margin
(beside the quay too), and bends only round the pier tips; with ``line_of_sight`` G is
exactly |p - p_berth| wherever that segment crosses only cost-1 water (no stencil error, so
the pull there is the straight-line pull, in direction and size) and Dijkstra from those
cells elsewhere, which is continuous across the edge of sight;
cells inside obstacles or outside the water cost ``solid_cost`` (finite, so that G is
defined wherever a CG can be, e.g. during a contact).
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np
import torch

# 16-neighbour stencil, one half (the graph is symmetric): (di, dj) with gcd 1.
_STENCIL = ((0, 1), (1, 0), (1, 1), (1, -1), (1, 2), (2, 1), (1, -2), (2, -1))


@dataclasses.dataclass(frozen=True)
class GeodesicField:
    """G (m, cost-weighted) on a regular grid: ``values[i, j]`` at (x0 + j·h, y0 + i·h)."""

    x0: float
    y0: float
    resolution: float  # h, m
    values: np.ndarray  # (ny, nx) float32
    berth: tuple[float, float, float]  # (x, y, ψ) of the berth the distance is measured to

    def __call__(self, xy: np.ndarray) -> np.ndarray:
        """G at world points (N, 2), bilinear (NumPy; the torch twin is :func:`geodesic_potential`)."""
        return interpolate(torch.as_tensor(np.asarray(xy, dtype=np.float64)), self).numpy()

    @functools.cached_property
    def tensor(self) -> torch.Tensor:
        return torch.from_numpy(self.values)


def _validate(resolution: float, margin: float, penalty: float, solid_cost: float) -> None:
    if not (math.isfinite(resolution) and 0.25 <= resolution <= 20.0):
        raise ValueError(f"geodesic resolution must be in [0.25, 20] m, got {resolution}")
    if not (math.isfinite(margin) and margin > 0):
        raise ValueError(f"geodesic margin must be a finite number > 0 m, got {margin}")
    if not (math.isfinite(penalty) and penalty >= 0):
        raise ValueError(f"geodesic penalty must be a finite number >= 0, got {penalty}")
    if not (math.isfinite(solid_cost) and solid_cost >= 1):
        raise ValueError(f"geodesic solid_cost must be a finite number >= 1, got {solid_cost}")


def cell_cost(clearance: np.ndarray, navigable: np.ndarray, margin: float, penalty: float,
              solid_cost: float, berth_distance: np.ndarray | None = None, free_radius: float = 0.0) -> np.ndarray:
    """c(p) of the module docstring from signed clearance (m), a water mask and, for
    ``free_radius`` > 0, the distance (m) from the berth point."""
    z = np.clip((margin - clearance) / margin, 0.0, 1.0)
    extra = penalty * z * z
    if free_radius > 0:
        extra = extra * np.clip((berth_distance - free_radius) / free_radius, 0.0, 1.0)
    return np.where(navigable, 1.0 + extra, solid_cost)


def solve_eikonal(cost: np.ndarray, source: tuple[int, int], resolution: float,
                  seeds: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """Shortest cost-weighted path length (m) from ``source`` (row, col) to every cell.

    An edge between cells a, b of length L (m) costs L · (c_a + c_b) / 2 (trapezoid rule).
    ``seeds`` = (flat cell indices, values m): those cells start at their values instead
    (a virtual source joined to each by an edge of that length), the source at 0.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    ny, nx = cost.shape
    idx = np.arange(ny * nx).reshape(ny, nx)
    rows, cols, weights = [], [], []
    for di, dj in _STENCIL:
        length = resolution * math.hypot(di, dj)
        i0, i1 = max(0, -di), ny - max(0, di)
        j0, j1 = max(0, -dj), nx - max(0, dj)
        a = idx[i0:i1, j0:j1]
        b = idx[i0 + di:i1 + di, j0 + dj:j1 + dj]
        w = length * 0.5 * (cost[i0:i1, j0:j1] + cost[i0 + di:i1 + di, j0 + dj:j1 + dj])
        rows.append(a.ravel())
        cols.append(b.ravel())
        weights.append(w.ravel())
    n = ny * nx
    if seeds is not None:  # node n is the virtual source; an edge of weight 0 would be dropped
        cells, values = np.asarray(seeds[0], dtype=np.int64), np.asarray(seeds[1], dtype=np.float64)
        cells, values = np.append(cells, idx[source]), np.append(values, 0.0)
        rows.append(np.full(cells.size, n))
        cols.append(cells)
        weights.append(values + 1e-9)
    r, c, w = np.concatenate(rows), np.concatenate(cols), np.concatenate(weights)
    size = n + (seeds is not None)
    graph = coo_matrix((w, (r, c)), shape=(size, size)).tocsr()
    start = n if seeds is not None else int(idx[source])
    dist = dijkstra(graph, directed=False, indices=start)[:n]
    if seeds is not None:
        dist = np.maximum(dist - 1e-9, 0.0)
    return dist.reshape(ny, nx)


def in_sight(blocked: np.ndarray, source: tuple[int, int], rays: int = 16384) -> np.ndarray:
    """Cells whose straight segment to ``source`` (row, col) crosses no ``blocked`` cell.

    Ray casting from the source: each of ``rays`` rays is sampled every half cell up to its
    first blocked cell (nearest-cell test); a cell is in sight when it lies short of that
    point on both rays that bracket its bearing (at 1000 m rays are 0.4 m apart)."""
    ny, nx = blocked.shape
    si, sj = source
    r_max = math.hypot(max(si, ny - 1 - si), max(sj, nx - 1 - sj)) + 1.0
    radii = np.arange(0.0, r_max, 0.5)  # cells
    theta = 2 * np.pi * np.arange(rays) / rays
    reach = np.empty(rays)
    for k0 in range(0, rays, 1024):
        t = theta[k0:k0 + 1024, None]
        ii = np.rint(si + radii * np.sin(t)).astype(np.int64)
        jj = np.rint(sj + radii * np.cos(t)).astype(np.int64)
        off = (ii < 0) | (ii >= ny) | (jj < 0) | (jj >= nx)
        hit = off | blocked[ii.clip(0, ny - 1), jj.clip(0, nx - 1)]
        hit[:, 0] = False  # the source's own cell
        first = np.where(hit.any(axis=1), hit.argmax(axis=1), radii.size)
        reach[k0:k0 + 1024] = np.where(first < radii.size, radii[np.minimum(first, radii.size - 1)], r_max)
    gi, gj = np.mgrid[0:ny, 0:nx]
    r = np.hypot(gi - si, gj - sj)
    k = np.floor(np.mod(np.arctan2(gi - si, gj - sj), 2 * np.pi) / (2 * np.pi) * rays).astype(np.int64) % rays
    return (r < np.minimum(reach[k], reach[(k + 1) % rays]) - 0.5) & ~blocked


def parse_margin_kinds(kinds: str | tuple[str, ...]) -> tuple[str, ...]:
    """("pier", ...) from "pier,quay" or a tuple; () = every obstacle. Unknown kinds are an error."""
    from envs.harbour import OBSTACLE_KINDS

    if isinstance(kinds, str):
        kinds = tuple(k.strip() for k in kinds.split(",") if k.strip())
    bad = [k for k in kinds if k not in OBSTACLE_KINDS]
    if bad:
        raise ValueError(f"geodesic margin kinds {bad} unknown; allowed: {list(OBSTACLE_KINDS)} "
                         "(comma-separated, empty = every obstacle)")
    return tuple(sorted(set(kinds)))


@functools.lru_cache(maxsize=8)
def geodesic_field(harbour_name: str, berth_index: int, resolution: float = 2.0, margin: float = 25.0,
                   penalty: float = 2.0, solid_cost: float = 20.0, free_radius: float = 0.0,
                   margin_kinds: tuple[str, ...] = (), line_of_sight: bool = False) -> GeodesicField:
    """G to berth ``berth_index`` of harbour ``harbour_name`` (cached: ~5 s for Trondheim at 2 m)."""
    from envs.harbour import as_polygon, get_harbour, signed_distance_to_polygons

    _validate(resolution, margin, penalty, solid_cost)
    if not (math.isfinite(free_radius) and free_radius >= 0):
        raise ValueError(f"geodesic free_radius must be a finite number >= 0 m, got {free_radius}")
    margin_kinds = parse_margin_kinds(margin_kinds)
    harbour = get_harbour(harbour_name).with_berth(berth_index)
    bx, by, bpsi = harbour.berth.pose
    xmin, ymin, xmax, ymax = harbour.bounds
    # Grid nodes on the berth point, so the source is exact.
    j_lo, j_hi = math.floor((xmin - bx) / resolution), math.ceil((xmax - bx) / resolution)
    i_lo, i_hi = math.floor((ymin - by) / resolution), math.ceil((ymax - by) / resolution)
    xs = bx + resolution * np.arange(j_lo, j_hi + 1)
    ys = by + resolution * np.arange(i_lo, i_hi + 1)
    gx, gy = np.meshgrid(xs, ys)
    pts = np.stack([gx.ravel(), gy.ravel()], axis=1)
    if margin_kinds:
        polys = [as_polygon(o.outline) for o in harbour.obstacles if o.kind in margin_kinds]
        if not polys:
            raise ValueError(f"harbour {harbour_name!r} has no obstacle of kinds {list(margin_kinds)}")
        clearance = signed_distance_to_polygons(pts, polys).reshape(gx.shape)
    else:
        clearance = harbour.signed_distance(pts).reshape(gx.shape)
    navigable = harbour.is_navigable(pts).reshape(gx.shape)
    cost = cell_cost(clearance, navigable, margin, penalty, solid_cost, np.hypot(gx - bx, gy - by), free_radius)
    source = (-i_lo, -j_lo)
    seeds = None
    if line_of_sight:  # exact straight line where the berth is in sight over cost-1 water
        sight = in_sight(cost > 1.0 + 1e-12, source)
        cells = np.flatnonzero(sight)
        seeds = (cells, np.hypot(gx - bx, gy - by).ravel()[cells])
    values = solve_eikonal(cost, source, resolution, seeds)
    if not np.all(np.isfinite(values)):
        raise ValueError(f"harbour {harbour_name!r}: some grid cells are unreachable from the berth")
    return GeodesicField(float(xs[0]), float(ys[0]), float(resolution), values.astype(np.float32),
                         (float(bx), float(by), float(bpsi)))


def interpolate(xy: torch.Tensor, field: GeodesicField) -> torch.Tensor:
    """Bilinear G at world points (…, 2); points off the grid read its edge (clamped)."""
    g = field.tensor.to(xy.dtype)
    ny, nx = g.shape
    fx = ((xy[..., 0] - field.x0) / field.resolution).clamp(0.0, nx - 1.0)
    fy = ((xy[..., 1] - field.y0) / field.resolution).clamp(0.0, ny - 1.0)
    # Cell indices clamped to the last cell (float32 cannot hold nx - 1 - 1e-6 apart from nx - 1).
    j = fx.floor().long().clamp(0, nx - 2)
    i = fy.floor().long().clamp(0, ny - 2)
    tx, ty = fx - j, fy - i
    g00, g01 = g[i, j], g[i, j + 1]
    g10, g11 = g[i + 1, j], g[i + 1, j + 1]
    return (1 - ty) * ((1 - tx) * g00 + tx * g01) + ty * ((1 - tx) * g10 + tx * g11)


def world_position(obs: torch.Tensor, berth: tuple[float, float, float]) -> torch.Tensor:
    """CG position (…, 2) in the harbour frame from observations (…, 9) (paper eq. 2).

    ψ = ψ_b - ψ̃ and [x̃, ỹ] = R(ψ)ᵀ (p_b - p), so p = p_b - R(ψ) [x̃, ỹ].
    """
    bx, by, bpsi = berth
    psi = bpsi - obs[..., 2]
    c, s = torch.cos(psi), torch.sin(psi)
    x, y = obs[..., 0], obs[..., 1]
    return torch.stack([bx - (c * x - s * y), by - (s * x + c * y)], dim=-1)


def geodesic_distance(obs: torch.Tensor, field: GeodesicField) -> torch.Tensor:
    """G (…) at the CG of each observation (…, 9)."""
    return interpolate(world_position(obs, field.berth), field)
