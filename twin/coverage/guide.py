"""The failure-aware proposal's guide, per user and compiled: coarse prism shadows cut to the disc.

q_fa = beta q_G + (1 - beta) U(C). The guide q_G is built for each (user disc C, UAV) from a
*coarse city*: every building cut into a few convex parts (a convex footprint stays whole; an L,
a U or a courtyard is split, :func:`_convex_parts`), each part replaced by its convex hull (at
most ``MAX_VERTICES`` vertices, grown by ``grow_m``) and raised by ``raise_m`` (both ``GROW_M``). A convex prism's ground
shadow is the convex hull of its footprint F and of F's homothetic copy about the UAV's ground
point with scale s = (p_z - z_u) / (p_z - h) (``twin.radio.shadows``), so each building that can
shadow C gives one convex polygon, which is clipped to the regular 32-gon circumscribing C (a
"piece"). q_G picks a piece with probability proportional to its area and a uniform point in it,
so its density is q_G(z) = (number of pieces containing z) / (sum of the piece areas).

Culling: a building of (coarse) height h_b only matters where a segment from C to the UAV is
still below h_b, that is along the first t_b = (h_b - z_u) / (p_z - z_u) of the way; a building
whose bounding circle lies further than r from that part of the segment from C's centre towards
the UAV is skipped. Buildings are sorted by x, so each user touches the buildings of one x-range.

No rays are spent on the guide, and whatever it covers the estimate stays unbiased: q_fa >=
(1 - beta) / |C| on C, so every weight p / q_fa <= 1 / (1 - beta). A user with no piece, or whose
UAV sits inside a (coarse) building, samples U(C) alone (beta = 0 for that row). On a street
region R within the disc (``twin verify``'s default region), :meth:`Guide.sample_within` cuts the
guide to R: beta q_G 1_R / G(R) + (1 - beta) U(R), G(R) exact from the pieces' intersections with R.

This is the product's one failure-aware proposal (docs/COVERAGE.md says why).

The compiled loops (culling, pieces, draws, density) are in :mod:`twin.coverage.kernels`.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import shapely

from twin.coverage.kernels import (
    GON_AREA,
    GUIDE_NORMALS,
    MAX_VERTICES,
    guide_count,
    guide_cull,
    guide_draw,
    guide_pieces,
    guide_terms,
)
from twin.coverage.region import Discs
from twin.errors import TwinError

MIN_STREET_MASS = 0.05
"""A row whose guide puts less than this share of its mass on its street region samples U(region)
alone (the guide cut to the region draws by rejection: at most 1 / MIN_STREET_MASS tries a draw)."""
MAX_TRIES = 10_000
"""Rejection rounds of :meth:`Guide.sample_within` before it gives up."""

GROW_M = 0.05
"""The coarse hulls' growth and height margin [m]: a hull prism already contains its building, so
its shadow contains the building's; the margin only covers the float32 of the rays and the mesh."""


class CoarseCity:
    """Convex, grown, raised stand-ins for the buildings, as flat arrays for the compiled guide.

    Args:
        footprints: (B,) shapely Polygons / MultiPolygons [m] (holes and concavities are covered
            by the hull).
        heights: (B,) building heights [m].
        grow_m: every hull is grown by this much [m]; raise_m: every height is raised by it [m].
    """

    def __init__(self, footprints: Any, heights: Any, grow_m: float = GROW_M, raise_m: float = GROW_M) -> None:
        hs = np.asarray(heights, dtype=np.float64).reshape(-1)
        if len(footprints) != len(hs):
            raise TwinError(f"{len(footprints)} footprints but {len(hs)} heights; give one height per footprint")
        rings, hh = [], []
        for geom, h in zip(footprints, hs):
            for part in getattr(geom, "geoms", [geom]):
                if not isinstance(part, shapely.Polygon) or part.is_empty or not part.area > 0:
                    continue
                for piece in _convex_parts(part):
                    rings.append(_coarse_ring(piece, grow_m))
                    hh.append(h + raise_m)
        n = len(rings)
        cen = np.array([r.mean(0) for r in rings]) if n else np.zeros((0, 2))
        rad = np.array([np.sqrt(((r - c) ** 2).sum(1)).max() for r, c in zip(rings, cen)]) if n else np.zeros(0)
        order = np.argsort(cen[:, 0], kind="stable") if n else np.zeros(0, np.int64)
        self.count = n
        self.center = np.ascontiguousarray(cen[order])
        self.cx = np.ascontiguousarray(self.center[:, 0]) if n else np.zeros(0)
        self.radius = np.ascontiguousarray(rad[order])
        self.height = np.asarray(hh, dtype=np.float64)[order] if n else np.zeros(0)
        ordered = [rings[i] for i in order]
        self.verts = np.concatenate(ordered) if n else np.zeros((0, 2))
        self.start = np.concatenate([[0], np.cumsum([len(r) for r in ordered])]).astype(np.int64)
        self.max_radius = float(rad.max()) if n else 0.0

    @classmethod
    def of(cls, scn: Any) -> CoarseCity:
        """The scenario's coarse city, built once and kept on the scenario object."""
        cached = getattr(scn, "_coarse_city", None)
        if cached is None:
            cached = cls(scn.city.footprints, scn.city.heights)
            try:
                scn._coarse_city = cached
            except AttributeError:  # a scenario object without a __dict__: rebuild each time
                pass
        return cached

    def polygons(self) -> list:
        """The coarse footprints as shapely polygons (in the sorted order)."""
        return [shapely.Polygon(self.verts[self.start[i]:self.start[i + 1]]) for i in range(self.count)]


CONVEX_SLACK = 0.02
"""A footprint (or a merged part) whose convex hull exceeds its area by at most this share is
taken as convex."""


def _convex_parts(poly: shapely.Polygon) -> list:
    """``poly`` as a few (nearly) convex polygons whose union is ``poly``: its constrained Delaunay
    triangles, merged greedily with neighbours while the merge stays convex (Hertel-Mehlhorn).
    The union of the parts' prism shadows is the building's shadow, where the hull's is larger
    (an L, a U or a courtyard)."""
    if poly.convex_hull.area <= (1.0 + CONVEX_SLACK) * poly.area:
        return [poly]
    parts = list(shapely.get_parts(shapely.constrained_delaunay_triangles(poly)))
    changed = True
    while changed:
        changed = False
        a = 0
        while a < len(parts):
            b = a + 1
            while b < len(parts):
                shared = shapely.intersection(parts[a], parts[b])
                if shared.length > 1e-9:
                    u = shapely.union(parts[a], parts[b])
                    if isinstance(u, shapely.Polygon) and u.convex_hull.area <= (1.0 + CONVEX_SLACK) * u.area:
                        parts[a] = u
                        del parts[b]
                        changed = True
                        continue
                b += 1
            a += 1
    return parts


def _coarse_ring(poly: shapely.Polygon, grow_m: float) -> np.ndarray:
    """(k, 2) counter-clockwise vertices, k <= MAX_VERTICES, of a convex polygon that contains
    ``poly`` grown by ``grow_m`` [m]."""
    hull = poly.convex_hull
    tol = 0.0
    while len(hull.exterior.coords) - 1 > MAX_VERTICES:
        tol = max(2.0 * tol, 0.05)
        hull = shapely.simplify(poly.convex_hull, tol).convex_hull  # vertices a subset: within tol of the hull
    grown = shapely.buffer(hull, grow_m + tol, join_style="mitre", mitre_limit=10.0)
    grown = shapely.orient_polygons(grown) if hasattr(shapely, "orient_polygons") else \
        shapely.geometry.polygon.orient(grown, 1.0)
    xy = np.asarray(grown.exterior.coords)[:-1]
    if len(xy) > MAX_VERTICES:  # a mitre buffer keeps the count; the envelope is the fallback
        xy = np.asarray(shapely.oriented_envelope(grown).exterior.coords)[:-1]
        if _signed_area(xy) < 0:
            xy = xy[::-1]
    return np.ascontiguousarray(xy, dtype=np.float64)


def _signed_area(xy: np.ndarray) -> float:
    x, y = xy[:, 0], xy[:, 1]
    return 0.5 * float((x * np.roll(y, -1) - np.roll(x, -1) * y).sum())


class Guide:
    """The guide pieces of m (disc, UAV) rows and the proposal q_fa they define.

    Rows own consecutive pieces ``row_start[i]:row_start[i + 1]``; each piece has ``nv`` CCW
    vertices in ``verts`` (P, V, 2) (V: the kernels' vertex cap) and its ``area``; ``total`` (m,)
    is the sum of a row's piece areas and ``beta_row`` (m,) the mixture weight (0: the row
    samples U(C)).
    """

    def __init__(self, region: Discs, coarse: CoarseCity, uavs: np.ndarray, user_height: float,
                 beta: float) -> None:
        self.region = region
        self.m = len(region)
        u = np.asarray(uavs, dtype=np.float64)
        if u.shape != (self.m, 3):
            u = np.ascontiguousarray(np.broadcast_to(u, (self.m, 3)))
        c, r = region.centers, region.radii
        cu, cb = guide_cull(c, r, u, float(user_height), coarse.cx, coarse.center, coarse.radius, coarse.height,
                       coarse.max_radius)
        (self.verts, self.nv, self.area, self.bbox, self.tri_cum, self.row_start, self.total,
         self.beta_row) = guide_pieces(cu, cb, c, r, u, float(user_height), coarse.start, coarse.verts, coarse.height,
                                  self.m, GUIDE_NORMALS, GON_AREA, float(beta))

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """(m, n, 2) draws from q_fa (4 uniforms per draw, in one rng call)."""
        u = rng.random((self.m * n, 4))
        return guide_draw(u, n, self.beta_row, self.region.centers, self.region.radii, self.row_start, self.verts,
                     self.nv, self.area, self.total, self.tri_cum).reshape(self.m, n, 2)

    def counts(self, z: np.ndarray) -> np.ndarray:
        """(m, n) int: the number of the row's pieces containing each z (m, n, 2)."""
        return guide_count(np.ascontiguousarray(z, dtype=np.float64), self.row_start, self.verts, self.nv, self.area,
                      self.bbox)

    def terms(self, z: np.ndarray, user_height: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """For draws z (m, n, 2): inside C (m, n), q_fa (m, n), and the LoS query of the inside
        draws in row-major order: points (k, 3) [m] and their flat indices (k,)."""
        return guide_terms(np.ascontiguousarray(z, dtype=np.float64), self.region.centers, self.region.radii,
                      self.region.area, self.beta_row, self.total, self.row_start, self.verts, self.nv, self.area,
                      self.bbox, float(user_height))

    def sample_within(self, region: Any, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Draws of beta q_G|R + (1 - beta) U(R) for m polygons R within the rows' discs (street
        regions), q_G|R = q_G 1_R / G(R) the guide cut to R (rejection; G(R), q_G's mass in R, by
        :meth:`mass_in`), beta = 0 where G(R) < MIN_STREET_MASS: z (m, n, 2), all in R, and q there."""
        gr = self.mass_in(region)
        beta = np.where(gr >= MIN_STREET_MASS, self.beta_row, 0.0)
        todo = rng.random((self.m, n)) < beta[:, None]
        z = region.sample_uniform(n, rng)
        for _ in range(MAX_TRIES):
            rows = np.flatnonzero(todo.any(1))
            if len(rows) == 0:
                break
            zg = self._guided(rows, n, rng)  # n draws of q_G for each row still short of draws in R
            t = todo[rows]
            r, j = np.nonzero(t)
            ok = shapely.contains_xy(region.polys[rows[r]], zg[r, j, 0], zg[r, j, 1])
            z[rows[r[ok]], j[ok]] = zg[r[ok], j[ok]]
            todo[rows[r[ok]], j[ok]] = False
        else:
            raise TwinError("the failure-aware guide hardly meets a street region; use coverage.region = 'disc'")
        den = (self.total * gr)[:, None]
        g = np.divide(self.counts(z), den, out=np.zeros(z.shape[:2]), where=den > 0)
        return z, beta[:, None] * g + (1.0 - beta[:, None]) / region.area[:, None]

    def _guided(self, rows: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
        """(len(rows), n, 2) draws of q_G alone for the listed rows (each with pieces)."""
        counts = self.row_start[rows + 1] - self.row_start[rows]
        idx = np.repeat(self.row_start[rows] - np.cumsum(counts) + counts, counts) + np.arange(int(counts.sum()))
        start = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        u = rng.random((len(rows) * n, 4))
        return guide_draw(u, n, np.ones(len(rows)), self.region.centers[rows], self.region.radii[rows], start,
                          self.verts[idx], self.nv[idx], self.area[idx], self.total[rows],
                          self.tri_cum[idx]).reshape(len(rows), n, 2)

    def mass_in(self, region: Any) -> np.ndarray:
        """(m,) q_G's mass inside m polygons: the row's sum of area(piece ∩ polygon) over its total."""
        p = np.flatnonzero(self.area > 0)
        owner = np.searchsorted(self.row_start, p, side="right") - 1
        pieces = np.array([shapely.Polygon(self.verts[k, :self.nv[k]]) for k in p], dtype=object).reshape(-1)
        cut = shapely.area(shapely.intersection(pieces, region.polys[owner]))
        s = np.bincount(owner, weights=cut, minlength=self.m)
        return np.divide(s, self.total, out=np.zeros(self.m), where=self.total > 0)

    def pdf(self, z: np.ndarray, inside: np.ndarray | None = None) -> np.ndarray:
        """(m, n) q_fa density [1/m^2] at z (m, n, 2)."""
        ins = self.region.contains(z) if inside is None else inside
        return self._q(ins, self.counts(z))

    def _q(self, inside: np.ndarray, cnt: np.ndarray) -> np.ndarray:
        b = self.beta_row[:, None]
        g = np.divide(cnt, self.total[:, None], out=np.zeros(cnt.shape), where=self.total[:, None] > 0)
        return (1.0 - b) * inside / self.region.area[:, None] + b * g
