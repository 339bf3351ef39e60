"""Harbours as data: obstacle outlines, their convex decomposition, berths, water.

Why this module exists: MuJoCo collides a mesh as its convex hull (a box
inside the notch of a U-shaped mesh reports contacts), so a non-convex quay must be split into convex pieces
before it becomes collision geometry. Everything here is pure Python/NumPy:
the MJCF is built from this data by :mod:`envs.compose`, and the geometry
helpers (point-in-polygon, signed distance, navigability) are an independent
cross-check of MuJoCo's own distance queries and a cheap prefilter for start
sampling.

Frame (fixed for the whole project): world x east, y north, z up, metres.
Angles are radians, ψ measured from +x (east) counter-clockwise, so ψ = 0 is
heading east and ψ = π/2 heading north.

The default harbour, :data:`TRONDHEIM`, is a *schematic* model of Trondheim's
inner harbour (Brattøra, Pir 1, Pir 2, the Nidelva mouth, Nyhavna and a
breakwater), hand-digitised from general public map knowledge, not surveyed.
Accuracy and provenance: ``models/xml/README.md``.

Convex decomposition: ear-clipping triangulation followed by a greedy
Hertel-Mehlhorn merge (remove a diagonal whenever the union of the two pieces
it separates stays convex; longest diagonals first). Hertel-Mehlhorn gives at
most four times the optimal number of pieces (de Berg et al., Computational
Geometry, ch. 3 notes); for the rectilinear outlines here it is near optimal.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import math
from dataclasses import dataclass, field
from typing import Iterable, Sequence

import numpy as np

__all__ = [
    "BERTH_STANDOFF",
    "Berth",
    "Obstacle",
    "Piece",
    "Harbour",
    "TRONDHEIM",
    "BASIN",
    "HARBOURS",
    "get_harbour",
    "as_polygon",
    "signed_area",
    "is_convex",
    "is_simple",
    "point_in_polygon",
    "boundary_distance",
    "signed_distance_to_polygons",
    "triangulate",
    "convex_decomposition",
    "convex_polygon_distance",
    "min_enclosing_circle",
    "HULL_BOX",
    "hull_footprint",
    "lonlat_to_local",
    "local_to_lonlat",
]

# Distance (m) from a quay face to the berthing point (the CG at the end of the
# berthing phase; the mooring phase's last sideways push onto the fenders, which the
# paper leaves out, starts here). Chosen so that no pose inside the docking tolerance
# box (envs.task: 3 m, 10°) touches the quay, with margin: by the conservative
# HULL_BOX, half of Gunnerus's 9.6 m beam (envs.vessel) + 3.0 m position
# tolerance + 19.3 m (CG to stem) · sin 10° (3.35 m) = 11.15 m, rounded up to 12 m;
# the real hull (pointed bow) then clears the quay by ≥ 2.26 m everywhere in the box
# (tests/test_compose.py). A 5.5 m standoff (0.7 m fender gap) put the tolerance box
# across the crash region, and PPO learned to hold off the berth.
BERTH_STANDOFF = 12.0

_EARTH_RADIUS = 6_371_008.8  # m, IUGG mean Earth radius


# --------------------------------------------------------------------------
# Polygon primitives (pure NumPy)
# --------------------------------------------------------------------------

Polygon = np.ndarray  # (n, 2) float64, counter-clockwise


def signed_area(poly: Sequence[Sequence[float]]) -> float:
    """Shoelace area (m²): positive for counter-clockwise vertex order."""
    p = np.asarray(poly, dtype=float)
    x, y = p[:, 0], p[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def _cross(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """z of (a - o) × (b - o): > 0 when o→a→b turns left."""
    return float((a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]))


def _scale_eps(p: np.ndarray) -> float:
    """Tolerance for cross products, relative to the polygon's size."""
    span = float(np.max(np.ptp(p, axis=0))) if len(p) else 1.0
    return 1e-12 * max(span, 1.0) ** 2


def _segments_intersect(a, b, c, d) -> bool:
    """True when closed segments ab and cd share a point."""

    def orient(p, q, r):
        v = (q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0])
        return 0 if abs(v) < 1e-9 else (1 if v > 0 else -1)

    def on_seg(p, q, r):
        return (min(p[0], r[0]) - 1e-9 <= q[0] <= max(p[0], r[0]) + 1e-9
                and min(p[1], r[1]) - 1e-9 <= q[1] <= max(p[1], r[1]) + 1e-9)

    o1, o2, o3, o4 = orient(a, b, c), orient(a, b, d), orient(c, d, a), orient(c, d, b)
    if o1 != o2 and o3 != o4:
        return True
    return ((o1 == 0 and on_seg(a, c, b)) or (o2 == 0 and on_seg(a, d, b))
            or (o3 == 0 and on_seg(c, a, d)) or (o4 == 0 and on_seg(c, b, d)))


def is_simple(poly: Sequence[Sequence[float]]) -> bool:
    """No two non-adjacent edges touch and no vertex repeats (O(n²))."""
    p = np.asarray(poly, dtype=float)
    n = len(p)
    if n < 3:
        return False
    if len({(float(x), float(y)) for x, y in p}) != n:
        return False
    for i in range(n):
        a, b = p[i], p[(i + 1) % n]
        for j in range(i + 1, n):
            if j == i or (j + 1) % n == i or (i + 1) % n == j:
                continue  # adjacent edges share a vertex by construction
            if _segments_intersect(a, b, p[j], p[(j + 1) % n]):
                return False
    return abs(signed_area(p)) > _scale_eps(p)


def _drop_collinear(p: np.ndarray) -> np.ndarray:
    """Remove vertices lying on the straight line through their neighbours."""
    eps = _scale_eps(p)
    pts = [q for q in p]
    changed = True
    while changed and len(pts) > 3:
        changed = False
        for i in range(len(pts)):
            if abs(_cross(pts[i - 1], pts[i], pts[(i + 1) % len(pts)])) <= eps:
                del pts[i]
                changed = True
                break
    return np.array(pts, dtype=float)


def as_polygon(points: Iterable[Sequence[float]], *, name: str = "polygon") -> Polygon:
    """Validate a simple polygon and return it as a CCW (n, 2) float array.

    Raises ValueError for fewer than 3 vertices, non-finite values, repeated
    vertices or self-intersections: every later step assumes a simple polygon.
    """
    p = np.asarray(list(points), dtype=float)
    if p.ndim != 2 or p.shape[1] != 2 or p.shape[0] < 3:
        raise ValueError(f"{name}: need an (n>=3, 2) array of x, y vertices, got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError(f"{name}: vertices must be finite")
    if np.allclose(p[0], p[-1]):
        p = p[:-1]  # tolerate a closed ring
    if not is_simple(p):
        raise ValueError(f"{name}: polygon must be simple (no repeated vertices, no self-intersection)")
    if signed_area(p) < 0:
        p = p[::-1].copy()
    return p


def is_convex(poly: Sequence[Sequence[float]]) -> bool:
    """True when every turn of the CCW polygon is left or straight."""
    p = np.asarray(poly, dtype=float)
    if signed_area(p) < 0:
        p = p[::-1]
    eps = _scale_eps(p)
    n = len(p)
    return all(_cross(p[i - 1], p[i], p[(i + 1) % n]) >= -eps for i in range(n))


def point_in_polygon(points: np.ndarray, poly: Sequence[Sequence[float]]) -> np.ndarray:
    """Even-odd ray test, vectorised over points (N, 2) → bool (N,).

    Points exactly on an edge may fall either way; callers that care use
    :func:`boundary_distance` as well.
    """
    pts = np.atleast_2d(np.asarray(points, dtype=float))
    p = np.asarray(poly, dtype=float)
    x, y = pts[:, 0:1], pts[:, 1:2]
    x0, y0 = p[:, 0], p[:, 1]
    x1, y1 = np.roll(x0, -1), np.roll(y0, -1)
    straddle = (y0 > y) != (y1 > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        xcross = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
    hits = straddle & (x < xcross)
    return (np.count_nonzero(hits, axis=1) % 2) == 1


def boundary_distance(points: np.ndarray, poly: Sequence[Sequence[float]]) -> np.ndarray:
    """Euclidean distance (m) from each point (N, 2) to the polygon's edges."""
    pts = np.atleast_2d(np.asarray(points, dtype=float))
    a = np.asarray(poly, dtype=float)
    b = np.roll(a, -1, axis=0)
    ab = b - a  # (E, 2)
    ap = pts[:, None, :] - a[None, :, :]  # (N, E, 2)
    len2 = np.maximum(np.sum(ab * ab, axis=1), 1e-300)
    t = np.clip(np.sum(ap * ab[None], axis=2) / len2[None], 0.0, 1.0)
    closest = a[None] + t[..., None] * ab[None]
    d = np.linalg.norm(pts[:, None, :] - closest, axis=2)
    return d.min(axis=1)


def signed_distance_to_polygons(points: np.ndarray, polys: Sequence[np.ndarray]) -> np.ndarray:
    """Signed distance (m) from points (N, 2) to a set of polygons.

    Positive outside every polygon: the distance to the nearest one (exact
    for their union). Negative inside: minus the distance to the boundary of
    the polygon the point is in (where obstacles abut, this under-estimates
    the depth below the union's surface; the sign is always right).
    """
    pts = np.atleast_2d(np.asarray(points, dtype=float))
    dist = np.full(len(pts), np.inf)
    inside = np.zeros(len(pts), dtype=bool)
    inner = np.full(len(pts), np.inf)
    for poly in polys:
        d = boundary_distance(pts, poly)
        ins = point_in_polygon(pts, poly)
        dist = np.minimum(dist, d)
        inner = np.where(ins, np.minimum(inner, d), inner)
        inside |= ins
    return np.where(inside, -inner, dist)


# --------------------------------------------------------------------------
# Triangulation and convex decomposition
# --------------------------------------------------------------------------


def _in_triangle_closed(q, a, b, c, eps) -> bool:
    """q inside or on the CCW triangle abc."""
    return _cross(a, b, q) >= -eps and _cross(b, c, q) >= -eps and _cross(c, a, q) >= -eps


def triangulate(poly: Sequence[Sequence[float]], start: int = 0) -> list[tuple[int, int, int]]:
    """Ear-clipping triangulation of a simple polygon (O(n³), n is small here).

    Returns index triples into ``as_polygon(poly)`` (CCW order, collinear
    vertices kept). Among the valid ears the fattest (largest smallest
    angle) is clipped first, which gives the merge step better triangles;
    ``start`` rotates the tie-breaking order (used to try several
    triangulations).
    """
    p = as_polygon(poly)
    eps = _scale_eps(p)
    n0 = len(p)
    idx = [(i + start) % n0 for i in range(n0)]
    tris: list[tuple[int, int, int]] = []
    while len(idx) > 3:
        m = len(idx)
        best, best_k = -1.0, -1
        for k in range(m):
            i0, i1, i2 = idx[k - 1], idx[k], idx[(k + 1) % m]
            a, b, c = p[i0], p[i1], p[i2]
            if _cross(a, b, c) <= eps:
                continue  # reflex or straight: not an ear
            if any(_in_triangle_closed(p[j], a, b, c, eps) for j in idx if j not in (i0, i1, i2)):
                continue
            score = _min_angle(a, b, c)
            if score > best + 1e-9:
                best, best_k = score, k
        if best_k < 0:
            raise ValueError("triangulate: no ear found; the polygon is not simple")
        k = best_k
        tris.append((idx[k - 1], idx[k], idx[(k + 1) % m]))
        idx.pop(k)
    if abs(_cross(p[idx[0]], p[idx[1]], p[idx[2]])) > eps:
        tris.append((idx[0], idx[1], idx[2]))
    return tris


def _min_angle(a, b, c) -> float:
    def ang(o, u, v):
        d1, d2 = u - o, v - o
        cosv = np.dot(d1, d2) / (np.linalg.norm(d1) * np.linalg.norm(d2))
        return math.acos(max(-1.0, min(1.0, float(cosv))))

    return min(ang(a, b, c), ang(b, c, a), ang(c, a, b))


def _cycle_convex(p: np.ndarray, cyc: list[int], eps: float) -> bool:
    n = len(cyc)
    return all(_cross(p[cyc[i - 1]], p[cyc[i]], p[cyc[(i + 1) % n]]) >= -eps for i in range(n))


def convex_decomposition(poly: Sequence[Sequence[float]]) -> list[Polygon]:
    """Split a simple polygon into convex polygons with disjoint interiors.

    Ear-clipping triangulation, then Hertel-Mehlhorn: repeatedly delete a
    diagonal (an edge shared by two pieces) whenever the merged piece is
    convex, trying longer diagonals first. Pieces are returned CCW without
    collinear vertices; their areas sum to the polygon's area.
    """
    p = as_polygon(poly)
    if is_convex(p):
        return [_drop_collinear(p)]
    # The greedy merge depends on the triangulation: try one per start vertex
    # and keep the fewest pieces (first wins ties, so the result is deterministic).
    best: list[Polygon] | None = None
    for start in range(len(p)):
        out = _hertel_mehlhorn(p, triangulate(p, start))
        if best is None or len(out) < len(best):
            best = out
    assert best is not None
    return best


def _hertel_mehlhorn(p: np.ndarray, tris: list[tuple[int, int, int]]) -> list[Polygon]:
    """Greedy diagonal removal over a triangulation of the CCW polygon p."""
    eps = _scale_eps(p)
    pieces: list[list[int] | None] = [list(t) for t in tris]

    def edges(cyc):
        return [(cyc[i], cyc[(i + 1) % len(cyc)]) for i in range(len(cyc))]

    changed = True
    while changed:
        changed = False
        owner: dict[tuple[int, int], int] = {}
        for k, cyc in enumerate(pieces):
            if cyc is not None:
                for e in edges(cyc):
                    owner[e] = k
        diagonals = [(i, j) for (i, j) in owner if i < j and (j, i) in owner]
        diagonals.sort(key=lambda e: (-float(np.linalg.norm(p[e[0]] - p[e[1]])), e))
        for i, j in diagonals:
            ka, kb = owner.get((i, j)), owner.get((j, i))
            if ka is None or kb is None or ka == kb or pieces[ka] is None or pieces[kb] is None:
                continue
            A, B = pieces[ka], pieces[kb]
            # A holds edge i→j: rotate A to run j … i; B holds j→i: run i … j.
            ra = A.index(j)
            pa = A[ra:] + A[:ra]
            rb = B.index(i)
            pb = B[rb:] + B[:rb]
            merged = pa + pb[1:-1]
            if _cycle_convex(p, merged, eps):
                pieces[ka] = merged
                pieces[kb] = None
                for e in edges(merged):
                    owner[e] = ka
                changed = True
    out = []
    for cyc in pieces:
        if cyc is not None:
            out.append(_drop_collinear(p[cyc]))
    return out


def convex_polygon_distance(a: Sequence[Sequence[float]], b: Sequence[Sequence[float]]) -> float:
    """Distance (m) between two convex polygons; 0.0 when they overlap or touch.

    Separating-axis test for overlap, otherwise the minimum vertex-to-edge
    distance both ways (exact for disjoint convex polygons).
    """
    A = np.asarray(a, dtype=float)
    B = np.asarray(b, dtype=float)
    for P, Q in ((A, B), (B, A)):
        e = np.roll(P, -1, axis=0) - P
        normals = np.stack([e[:, 1], -e[:, 0]], axis=1)
        pa = P @ normals.T
        qa = Q @ normals.T
        if np.any(qa.min(axis=0) > pa.max(axis=0)) or np.any(qa.max(axis=0) < pa.min(axis=0)):
            break  # found a separating axis
    else:
        return 0.0
    return float(min(boundary_distance(A, B).min(), boundary_distance(B, A).min()))


def min_enclosing_circle(points: Sequence[Sequence[float]]) -> tuple[float, float, float]:
    """Smallest circle (cx, cy, r) containing the points, by brute force.

    The optimum is fixed by 2 or 3 of the points; with ≤ ~20 vertices a piece
    trying every pair and triple is instant and obviously correct.
    """
    P = np.asarray(points, dtype=float)
    best = None

    def consider(c, r):
        nonlocal best
        if np.all(np.linalg.norm(P - c, axis=1) <= r * (1 + 1e-9) + 1e-9):
            if best is None or r < best[2]:
                best = (float(c[0]), float(c[1]), float(r))

    for i, j in itertools.combinations(range(len(P)), 2):
        c = 0.5 * (P[i] + P[j])
        consider(c, float(np.linalg.norm(P[i] - c)))
    for i, j, k in itertools.combinations(range(len(P)), 3):
        a, b, c = P[i], P[j], P[k]
        d = 2.0 * (a[0] * (b[1] - c[1]) + b[0] * (c[1] - a[1]) + c[0] * (a[1] - b[1]))
        if abs(d) < 1e-12:
            continue
        ux = ((a @ a) * (b[1] - c[1]) + (b @ b) * (c[1] - a[1]) + (c @ c) * (a[1] - b[1])) / d
        uy = ((a @ a) * (c[0] - b[0]) + (b @ b) * (a[0] - c[0]) + (c @ c) * (b[0] - a[0])) / d
        cc = np.array([ux, uy])
        consider(cc, float(np.linalg.norm(a - cc)))
    assert best is not None
    return best


# Body-frame rectangle (m) enclosing the collision hull of models/xml/vessel.xml
# (transom x = -14.45, stem x = +19.3, beam 9.6): conservative for prefilters.
HULL_BOX: Outline = ((-14.45, -4.8), (19.3, -4.8), (19.3, 4.8), (-14.45, 4.8))


def hull_footprint(x: float, y: float, psi: float, outline: Sequence[Sequence[float]] = HULL_BOX) -> Polygon:
    """A body-frame outline (default :data:`HULL_BOX`) placed at (x, y, ψ) in the world.

    A prefilter for start sampling; the env's own overlap check is MuJoCo's.
    """
    c, s = math.cos(psi), math.sin(psi)
    R = np.array([[c, -s], [s, c]])
    return np.asarray(outline, dtype=float) @ R.T + np.array([x, y])


def lonlat_to_local(lat: float, lon: float, lat0: float, lon0: float) -> tuple[float, float]:
    """Equirectangular local tangent plane about (lat0, lon0): (x east, y north) in m.

    Error below 1 m within 2 km of the origin at Trondheim's latitude, far
    below the accuracy of the hand-digitised outlines.
    """
    x = math.radians(lon - lon0) * _EARTH_RADIUS * math.cos(math.radians(lat0))
    y = math.radians(lat - lat0) * _EARTH_RADIUS
    return x, y


def local_to_lonlat(x: float, y: float, lat0: float, lon0: float) -> tuple[float, float]:
    """Inverse of :func:`lonlat_to_local`: returns (lat, lon) in degrees."""
    lat = lat0 + math.degrees(y / _EARTH_RADIUS)
    lon = lon0 + math.degrees(x / (_EARTH_RADIUS * math.cos(math.radians(lat0))))
    return lat, lon


# --------------------------------------------------------------------------
# Harbour data
# --------------------------------------------------------------------------

Outline = tuple[tuple[float, float], ...]


def _outline(points: Iterable[Sequence[float]]) -> Outline:
    return tuple((float(x), float(y)) for x, y in points)


@dataclass(frozen=True)
class Berth:
    """Where the moored vessel's CG should be (x, y in m) and its heading ψ (rad)."""

    name: str
    x: float
    y: float
    psi: float
    note: str = ""

    @property
    def pose(self) -> np.ndarray:
        """(x, y, ψ) as float64."""
        return np.array([self.x, self.y, self.psi])


OBSTACLE_KINDS = ("land", "quay", "pier", "breakwater", "closure")


@dataclass(frozen=True)
class Obstacle:
    """One named obstacle outline (simple polygon, metres)."""

    name: str
    kind: str  # one of OBSTACLE_KINDS
    outline: Outline


@dataclass(frozen=True)
class Piece:
    """One convex piece of an obstacle: the unit MuJoCo collides.

    ``index`` k is the piece's position in :attr:`Harbour.pieces` and the k in
    the MJCF names ``obstacle_<k>`` (geom and mesh).
    """

    index: int
    obstacle: str
    kind: str
    vertices: Outline  # CCW, convex
    centre: tuple[float, float]  # minimal enclosing circle of the vertices
    radius: float


@dataclass(frozen=True)
class Harbour:
    """A harbour scene as data; :mod:`envs.compose` turns it into MJCF.

    Fields
    ------
    name: registry key and MJCF model name.
    obstacles: named outlines (land, quays, piers, breakwaters); they may
        abut but never overlap.
    water: outer outline of the water region (simple polygon, CCW). Water is
        where the vessel may be: inside ``water`` and outside every obstacle
        (obstacles lying inside ``water`` are islands / detached breakwaters).
    bounds: (xmin, ymin, xmax, ymax), m; ``water`` lies inside it.
    berths: candidate berths; ``berth_index`` picks the active one.
    start_radius: starts are drawn within this distance of the berth, m.
    z_bottom, z_top: vertical extent of the extruded obstacle prisms, m.
    origin_lat, origin_lon: geographic position of (0, 0), degrees (WGS84),
        or None for synthetic harbours; see ``frame``.
    frame: how the local frame is defined.
    source: what the outlines are drawn from and how accurate they are.
    landmarks: (label, x, y) for map annotation only.
    """

    name: str
    obstacles: tuple[Obstacle, ...]
    water: Outline
    bounds: tuple[float, float, float, float]
    berths: tuple[Berth, ...]
    berth_index: int = 0
    start_radius: float = 400.0
    z_bottom: float = -3.0
    z_top: float = 3.0
    origin_lat: float | None = None
    origin_lon: float | None = None
    frame: str = ""
    source: str = ""
    landmarks: tuple[tuple[str, float, float], ...] = field(default=())

    def __post_init__(self) -> None:
        if not self.name or not self.name.replace("_", "").isalnum():
            raise ValueError(f"Harbour.name must be a non-empty identifier, got {self.name!r}")
        xmin, ymin, xmax, ymax = self.bounds
        if not (xmin < xmax and ymin < ymax) or not all(map(math.isfinite, self.bounds)):
            raise ValueError(f"Harbour.bounds must be finite (xmin, ymin, xmax, ymax) with xmin<xmax, ymin<ymax, got {self.bounds}")
        if not self.obstacles:
            raise ValueError("Harbour.obstacles must not be empty")
        names = [o.name for o in self.obstacles]
        if len(set(names)) != len(names):
            raise ValueError(f"Harbour.obstacles: duplicate names in {names}")
        for o in self.obstacles:
            if o.kind not in OBSTACLE_KINDS:
                raise ValueError(f"obstacle {o.name!r}: kind must be one of {OBSTACLE_KINDS}, got {o.kind!r}")
            as_polygon(o.outline, name=f"obstacle {o.name!r}")
        w = as_polygon(self.water, name="water")
        if (w[:, 0].min() < xmin - 1e-9 or w[:, 0].max() > xmax + 1e-9
                or w[:, 1].min() < ymin - 1e-9 or w[:, 1].max() > ymax + 1e-9):
            raise ValueError("Harbour.water must lie inside bounds")
        if not self.berths:
            raise ValueError("Harbour.berths must not be empty")
        if not (isinstance(self.berth_index, int) and 0 <= self.berth_index < len(self.berths)):
            raise ValueError(f"berth_index must be an int in [0, {len(self.berths) - 1}], got {self.berth_index!r}")
        if not (math.isfinite(self.start_radius) and self.start_radius > 0):
            raise ValueError(f"start_radius must be > 0 m, got {self.start_radius}")
        if not self.z_bottom < 0 < self.z_top:
            raise ValueError(f"need z_bottom < 0 < z_top (the waterline z = 0 must cut the prisms), got {self.z_bottom}, {self.z_top}")

    # ---- derived data (computed once per instance) ----------------------

    @functools.cached_property
    def pieces(self) -> tuple[Piece, ...]:
        """Convex pieces of all obstacles, in obstacle order then piece order."""
        out: list[Piece] = []
        for o in self.obstacles:
            for poly in convex_decomposition(o.outline):
                cx, cy, r = min_enclosing_circle(poly)
                out.append(Piece(index=len(out), obstacle=o.name, kind=o.kind,
                                 vertices=_outline(poly), centre=(cx, cy), radius=r))
        return tuple(out)

    @property
    def piece_circles(self) -> np.ndarray:
        """(P, 3) array of bounding circles [cx, cy, r] (m), row k ↔ ``obstacle_<k>``."""
        return np.array([[*p.centre, p.radius] for p in self.pieces], dtype=float)

    @property
    def berth(self) -> Berth:
        """The active berth."""
        return self.berths[self.berth_index]

    def with_berth(self, index: int) -> "Harbour":
        """The same harbour with another active berth (a suite variant)."""
        if not (isinstance(index, (int, np.integer)) and 0 <= int(index) < len(self.berths)):
            raise ValueError(f"berth index must be an int in [0, {len(self.berths) - 1}], got {index!r}")
        return dataclasses.replace(self, berth_index=int(index))

    @functools.cached_property
    def obstacle_polygons(self) -> list[Polygon]:
        """Validated once (``as_polygon`` checks simplicity in O(n²)): start sampling asks often."""
        return [as_polygon(o.outline) for o in self.obstacles]

    @functools.cached_property
    def water_polygon(self) -> Polygon:
        return as_polygon(self.water)

    # ---- geometry queries (NumPy; MuJoCo's own queries are authoritative) ----

    def signed_distance(self, xy: np.ndarray) -> np.ndarray:
        """Signed distance (m) from points (N, 2) to the obstacle set (< 0 inside)."""
        return signed_distance_to_polygons(xy, self.obstacle_polygons)

    def is_navigable(self, xy: np.ndarray, clearance: float = 0.0) -> np.ndarray:
        """Points (N, 2) inside the water with at least ``clearance`` m to every
        obstacle and to the water's outer boundary (the bounds edges)."""
        if not (math.isfinite(clearance) and clearance >= 0):
            raise ValueError(f"clearance must be a finite number >= 0 m, got {clearance}")
        pts = np.atleast_2d(np.asarray(xy, dtype=float))
        w = self.water_polygon
        ok = point_in_polygon(pts, w) & (boundary_distance(pts, w) >= clearance)
        return ok & (self.signed_distance(pts) >= clearance)

    def footprint_clear(self, x: float, y: float, psi: float, clearance: float = 0.0,
                        outline: Sequence[Sequence[float]] = HULL_BOX) -> bool:
        """True when the convex hull outline at (x, y, ψ) lies in the water and keeps
        more than ``clearance`` m from every obstacle piece and the bounds (a
        NumPy prefilter for starts; MuJoCo's distance query is authoritative)."""
        if not (math.isfinite(clearance) and clearance >= 0):
            raise ValueError(f"clearance must be a finite number >= 0 m, got {clearance}")
        fp = hull_footprint(x, y, psi, outline)
        if not np.all(self.is_navigable(fp, 0.0)):
            return False
        if np.min(boundary_distance(fp, self.water_polygon)) <= clearance:
            return False
        reach = float(np.max(np.linalg.norm(np.asarray(outline, dtype=float), axis=1)))
        for p in self.pieces:
            if math.hypot(p.centre[0] - x, p.centre[1] - y) > p.radius + reach + clearance:
                continue
            if convex_polygon_distance(fp, p.vertices) <= clearance:
                return False
        return True


# --------------------------------------------------------------------------
# The harbours
# --------------------------------------------------------------------------

_F = -BERTH_STANDOFF  # y of Brattørkaia's quay face; the berth (origin) lies 12 m north of it


def _trondheim() -> Harbour:
    """Trondheim inner harbour, schematic (see module docstring and README)."""
    F = _F
    # Coastline from the west map edge to the east, water on the left (north).
    coast = [
        (-700.0, 40.0),  # Ila shore at the west edge
        (-560.0, -30.0),
        (-420.0, -65.0),  # Skansen: canal entrance, lifting railway bridge (closed)
        (-330.0, -45.0),  # Brattøra, west end
        (-290.0, F), (-290.0, 114.5), (-230.0, 114.5), (-230.0, F),  # Pir 1
        (180.0, F), (180.0, 124.5), (240.0, 124.5), (240.0, F),  # Brattørkaia, Pir 2
        (330.0, F),  # Brattørkaia east end
        (370.0, -45.0),
        (370.0, -200.0), (450.0, -200.0),  # Nidelva mouth, closed at the bridges
        (450.0, -40.0),  # Fosenkaia / Nedre Elvehavn
        (540.0, -15.0),
        (580.0, -15.0), (580.0, -170.0), (700.0, -170.0), (700.0, -15.0),  # Nyhavna basin
        (720.0, -15.0), (720.0, 80.0), (560.0, 80.0), (560.0, 100.0),  # breakwater, inner face
        (740.0, 100.0), (740.0, -15.0),  # breakwater, outer face
        (800.0, -15.0),  # east edge
    ]
    xmin, ymin, xmax, ymax = -700.0, -300.0, 800.0, 560.0
    water = coast + [(xmax, ymax), (xmin, ymax)]
    obstacles = (
        Obstacle("ila_skansen", "land", _outline([
            (xmin, ymin), (-330.0, ymin), (-330.0, -45.0), (-420.0, -65.0), (-560.0, -30.0), (xmin, 40.0)])),
        Obstacle("brattora", "quay", _outline([
            (-330.0, ymin), (370.0, ymin), (370.0, -45.0), (330.0, F), (240.0, F), (180.0, F),
            (-230.0, F), (-290.0, F), (-330.0, -45.0)])),
        Obstacle("pir1", "pier", _outline([(-290.0, F), (-230.0, F), (-230.0, 114.5), (-290.0, 114.5)])),
        Obstacle("pir2", "pier", _outline([(180.0, F), (240.0, F), (240.0, 124.5), (180.0, 124.5)])),
        Obstacle("nidelva_closure", "closure", _outline([(370.0, ymin), (450.0, ymin), (450.0, -200.0), (370.0, -200.0)])),
        Obstacle("nyhavna", "quay", _outline([
            (450.0, ymin), (xmax, ymin), (xmax, -15.0), (740.0, -15.0), (720.0, -15.0), (700.0, -15.0),
            (700.0, -170.0), (580.0, -170.0), (580.0, -15.0), (540.0, -15.0), (450.0, -40.0)])),
        Obstacle("breakwater", "breakwater", _outline([
            (720.0, -15.0), (740.0, -15.0), (740.0, 100.0), (560.0, 100.0), (560.0, 80.0), (720.0, 80.0)])),
    )
    berths = (
        Berth("brattorkaia", 0.0, 0.0, 0.0,
              "Brattørkaia main quay face (y = -12 m) between Pir 1 and Pir 2, bow east, quay to starboard"),
        Berth("pir2_east", 240.0 + BERTH_STANDOFF, 60.0, math.pi / 2,
              "outer (east) face of Pir 2, bow north (out of the slip), pier to port"),
        Berth("nyhavna_breakwater", 640.0, 80.0 - BERTH_STANDOFF, math.pi,
              "inside the breakwater's arm, bow west (towards the entrance), breakwater to starboard"),
    )
    return Harbour(
        name="trondheim",
        obstacles=obstacles,
        water=_outline(water),
        bounds=(xmin, ymin, xmax, ymax),
        berths=berths,
        origin_lat=63.4393,
        origin_lon=10.3990,
        frame=("local tangent plane (equirectangular) about the Brattørkaia berth, "
               "origin ≈ 63.4393 N, 10.3990 E (WGS84, approximate), x east, y north, m; "
               "map north = grid north (no rotation)"),
        source=("schematic, hand-digitised in metres from general public map knowledge of "
                "Trondheim's inner harbour (Brattøra with Pir 1 and Pir 2, the Nidelva mouth, "
                "Nyhavna and a breakwater); not surveyed: positions and extents are plausible to "
                "tens of metres at best, shapes simplified to straight edges; the Kanalen/Ravnkloa "
                "canal harbour behind Brattøra is treated as land (entrance at Skansen closed)"),
        landmarks=(
            ("Brattøra", 0.0, -150.0), ("Pir 1", -260.0, 140.0), ("Pir 2", 210.0, 150.0),
            ("Nidelva", 410.0, -120.0), ("Nyhavna", 640.0, -230.0), ("breakwater", 650.0, 125.0),
            ("Ila / Skansen", -560.0, -150.0), ("Trondheimsfjorden", -100.0, 480.0),
        ),
    )


def _basin() -> Harbour:
    """A synthetic open-quay basin: straight quay, one pier, a detached breakwater."""
    F = _F
    xmin, ymin, xmax, ymax = -500.0, -100.0, 500.0, 500.0
    coast = [(xmin, F), (150.0, F), (150.0, 100.0), (200.0, 100.0), (200.0, F), (xmax, F)]
    water = coast + [(xmax, ymax), (xmin, ymax)]
    obstacles = (
        Obstacle("quay", "quay", _outline([(xmin, ymin), (xmax, ymin), (xmax, F), (200.0, F), (150.0, F), (xmin, F)])),
        Obstacle("pier", "pier", _outline([(150.0, F), (200.0, F), (200.0, 100.0), (150.0, 100.0)])),
        Obstacle("breakwater", "breakwater", _outline([(-300.0, 220.0), (-60.0, 220.0), (-60.0, 240.0), (-300.0, 240.0)])),
    )
    berths = (
        Berth("quay_west", 0.0, 0.0, math.pi, "straight quay, bow west, quay to port"),
        Berth("pier_west", 150.0 - BERTH_STANDOFF, 50.0, -math.pi / 2, "west face of the pier, bow south, pier to port"),
    )
    return Harbour(
        name="basin",
        obstacles=obstacles,
        water=_outline(water),
        bounds=(xmin, ymin, xmax, ymax),
        berths=berths,
        frame="synthetic local frame, x east, y north, m; origin at the quay_west berth",
        source="synthetic test harbour: a straight quay, one pier and a detached breakwater",
        landmarks=(("quay", 0.0, -60.0), ("pier", 175.0, 120.0), ("breakwater", -180.0, 260.0)),
    )


TRONDHEIM: Harbour = _trondheim()
BASIN: Harbour = _basin()
HARBOURS: dict[str, Harbour] = {h.name: h for h in (TRONDHEIM, BASIN)}


def get_harbour(harbour: "Harbour | str") -> Harbour:
    """Resolve a registry name or pass a Harbour through; ValueError names the choices."""
    if isinstance(harbour, Harbour):
        return harbour
    if isinstance(harbour, str) and harbour in HARBOURS:
        return HARBOURS[harbour]
    raise ValueError(f"unknown harbour {harbour!r}; allowed: a Harbour instance or one of {sorted(HARBOURS)}")


def _summary(h: Harbour) -> str:
    lines = [f"harbour {h.name}: {len(h.obstacles)} obstacles, {len(h.pieces)} convex pieces, bounds {h.bounds}"]
    for b in h.berths:
        lines.append(f"  berth {b.name}: x={b.x:.2f} m y={b.y:.2f} m psi={b.psi:.4f} rad  {b.note}")
    for p in h.pieces:
        lines.append(f"  obstacle_{p.index}: {p.obstacle} ({p.kind}) {len(p.vertices)} vertices, "
                     f"circle ({p.centre[0]:.1f}, {p.centre[1]:.1f}) r={p.radius:.1f} m")
    return "\n".join(lines)


if __name__ == "__main__":  # python -m envs.harbour: print what the data decomposes into
    for _h in HARBOURS.values():
        print(_summary(_h))
