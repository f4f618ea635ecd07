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
UAV sits inside a (coarse) building, samples U(C) alone (beta = 0 for that row).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import shapely

from twin.coverage.region import Discs
from twin.errors import TwinError
from twin.jit import compiled

GROW_M = 0.05
"""The coarse hulls' growth and height margin [m]: a hull prism already contains its building, so
its shadow contains the building's; the margin only covers the float32 of the rays and the mesh."""
MAX_VERTICES = 24
"""Coarse footprints are simplified until their hull has at most this many vertices."""
SIDES = 32
"""Pieces are clipped to the regular polygon with this many sides circumscribing the disc."""
_VMAX = 2 * MAX_VERTICES + SIDES + 4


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
    vertices in ``verts`` (P, _VMAX, 2) and its ``area``; ``total`` (m,) is the sum of a row's
    piece areas and ``beta_row`` (m,) the mixture weight (0: the row samples U(C)).
    """

    def __init__(self, region: Discs, coarse: CoarseCity, uavs: np.ndarray, user_height: float,
                 beta: float) -> None:
        self.region = region
        self.m = len(region)
        u = np.asarray(uavs, dtype=np.float64)
        if u.shape != (self.m, 3):
            u = np.ascontiguousarray(np.broadcast_to(u, (self.m, 3)))
        c, r = region.centers, region.radii
        cu, cb = _cull(c, r, u, float(user_height), coarse.cx, coarse.center, coarse.radius, coarse.height,
                       coarse.max_radius)
        (self.verts, self.nv, self.area, self.bbox, self.tri_cum, self.row_start, self.total,
         self.beta_row) = _pieces(cu, cb, c, r, u, float(user_height), coarse.start, coarse.verts, coarse.height,
                                  self.m, _NORMALS, _GON_AREA, float(beta))

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """(m, n, 2) draws from q_fa (4 uniforms per draw, in one rng call)."""
        u = rng.random((self.m * n, 4))
        return _draw(u, n, self.beta_row, self.region.centers, self.region.radii, self.row_start, self.verts,
                     self.nv, self.area, self.total, self.tri_cum).reshape(self.m, n, 2)

    def counts(self, z: np.ndarray) -> np.ndarray:
        """(m, n) int: the number of the row's pieces containing each z (m, n, 2)."""
        return _count(np.ascontiguousarray(z, dtype=np.float64), self.row_start, self.verts, self.nv, self.area,
                      self.bbox)

    def terms(self, z: np.ndarray, user_height: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """For draws z (m, n, 2): inside C (m, n), q_fa (m, n), and the LoS query of the inside
        draws in row-major order: points (k, 3) [m] and their flat indices (k,)."""
        return _terms(np.ascontiguousarray(z, dtype=np.float64), self.region.centers, self.region.radii,
                      self.region.area, self.beta_row, self.total, self.row_start, self.verts, self.nv, self.area,
                      self.bbox, float(user_height))

    def pdf(self, z: np.ndarray, inside: np.ndarray | None = None) -> np.ndarray:
        """(m, n) q_fa density [1/m^2] at z (m, n, 2)."""
        ins = self.region.contains(z) if inside is None else inside
        return self._q(ins, self.counts(z))

    def _q(self, inside: np.ndarray, cnt: np.ndarray) -> np.ndarray:
        b = self.beta_row[:, None]
        g = np.divide(cnt, self.total[:, None], out=np.zeros(cnt.shape), where=self.total[:, None] > 0)
        return (1.0 - b) * inside / self.region.area[:, None] + b * g


@compiled
def _cull(centers: np.ndarray, radii: np.ndarray, uavs: np.ndarray, zu: float, bx: np.ndarray, bc: np.ndarray, br: np.ndarray,
          bh: np.ndarray, rmax: float) -> tuple[np.ndarray, np.ndarray]:
    """(user, building) pairs, users in order: the buildings that can shadow each disc."""
    m = centers.shape[0]
    cap = 64
    cu = np.empty(cap, dtype=np.int64)
    cb = np.empty(cap, dtype=np.int64)
    k = 0
    for i in range(m):
        cx, cy, r = centers[i, 0], centers[i, 1], radii[i]
        ux, uy, uz = uavs[i, 0], uavs[i, 1], uavs[i, 2]
        dz = uz - zu
        lo_x = min(cx, ux) - r - rmax
        hi_x = max(cx, ux) + r + rmax
        j0 = np.searchsorted(bx, lo_x)
        j1 = np.searchsorted(bx, hi_x, side="right")
        for b in range(j0, j1):
            h = bh[b]
            if h <= zu:
                continue
            t = 1.0 if dz <= 0.0 or h >= uz else (h - zu) / dz
            ex, ey = t * (ux - cx), t * (uy - cy)  # the segment from the centre, as far as it is below h
            px, py = bc[b, 0] - cx, bc[b, 1] - cy
            ll = ex * ex + ey * ey
            s = 0.0 if ll <= 0.0 else min(1.0, max(0.0, (px * ex + py * ey) / ll))
            qx, qy = px - s * ex, py - s * ey
            lim = r + br[b]
            if qx * qx + qy * qy > lim * lim:
                continue
            if k == cap:
                cap *= 2
                ncu = np.empty(cap, dtype=np.int64)
                ncb = np.empty(cap, dtype=np.int64)
                ncu[:k] = cu[:k]
                ncb[:k] = cb[:k]
                cu, cb = ncu, ncb
            cu[k] = i
            cb[k] = b
            k += 1
    return cu[:k].copy(), cb[:k].copy()


@compiled
def _hull(pts: np.ndarray, n: int, out: np.ndarray) -> int:
    """Convex hull (Andrew's monotone chain, CCW, no repeated end) of pts[:n] into out; vertex count."""
    # insertion sort by (x, y)
    for a in range(1, n):
        x, y = pts[a, 0], pts[a, 1]
        b = a - 1
        while b >= 0 and (pts[b, 0] > x or (pts[b, 0] == x and pts[b, 1] > y)):
            pts[b + 1, 0], pts[b + 1, 1] = pts[b, 0], pts[b, 1]
            b -= 1
        pts[b + 1, 0], pts[b + 1, 1] = x, y
    k = 0
    for a in range(n):  # lower hull
        while k >= 2 and ((out[k - 1, 0] - out[k - 2, 0]) * (pts[a, 1] - out[k - 2, 1])
                          - (out[k - 1, 1] - out[k - 2, 1]) * (pts[a, 0] - out[k - 2, 0])) <= 0.0:
            k -= 1
        out[k, 0], out[k, 1] = pts[a, 0], pts[a, 1]
        k += 1
    lo = k + 1
    for a in range(n - 2, -1, -1):  # upper hull
        while k >= lo and ((out[k - 1, 0] - out[k - 2, 0]) * (pts[a, 1] - out[k - 2, 1])
                           - (out[k - 1, 1] - out[k - 2, 1]) * (pts[a, 0] - out[k - 2, 0])) <= 0.0:
            k -= 1
        out[k, 0], out[k, 1] = pts[a, 0], pts[a, 1]
        k += 1
    return k - 1 if k > 1 else k


_NORMALS = np.stack([np.cos(2 * np.pi * np.arange(SIDES) / SIDES), np.sin(2 * np.pi * np.arange(SIDES) / SIDES)], 1)
_GON_AREA = SIDES * math.tan(math.pi / SIDES)
"""The circumscribing polygon's area over r^2."""


@compiled
def _clip(poly: np.ndarray, n: int, cx: float, cy: float, apothem: float, tmp: np.ndarray,
          normals: np.ndarray) -> int:
    """Clip the CCW convex polygon poly[:n] (in place) to the regular SIDES-gon with the given
    apothem about (cx, cy) (Sutherland-Hodgman, only the sides some vertex is beyond); the new
    vertex count."""
    for side in range(SIDES):
        nx, ny = normals[side, 0], normals[side, 1]
        out = False
        for a in range(n):
            if (poly[a, 0] - cx) * nx + (poly[a, 1] - cy) * ny > apothem:
                out = True
                break
        if not out:
            continue
        k = 0
        for a in range(n):
            b = (a + 1) % n
            da = (poly[a, 0] - cx) * nx + (poly[a, 1] - cy) * ny - apothem
            db = (poly[b, 0] - cx) * nx + (poly[b, 1] - cy) * ny - apothem
            if da <= 0.0:
                tmp[k, 0], tmp[k, 1] = poly[a, 0], poly[a, 1]
                k += 1
            if (da < 0.0 < db) or (db < 0.0 < da):
                f = da / (da - db)
                tmp[k, 0] = poly[a, 0] + f * (poly[b, 0] - poly[a, 0])
                tmp[k, 1] = poly[a, 1] + f * (poly[b, 1] - poly[a, 1])
                k += 1
        for a in range(k):
            poly[a, 0], poly[a, 1] = tmp[a, 0], tmp[a, 1]
        n = k
        if n < 3:
            return 0
    return n


@compiled
def _area(poly: np.ndarray, n: int) -> float:
    s = 0.0
    for a in range(n):
        b = (a + 1) % n
        s += poly[a, 0] * poly[b, 1] - poly[b, 0] * poly[a, 1]
    return 0.5 * s


@compiled
def _pieces(cu: np.ndarray, cb: np.ndarray, centers: np.ndarray, radii: np.ndarray, uavs: np.ndarray, zu: float,
            start: np.ndarray, verts: np.ndarray, bh: np.ndarray, m: int, normals: np.ndarray,
            gon_area: float, beta: float) -> tuple:
    """Each (user, building) pair's shadow piece: hull of F and its scaled copy, clipped to the
    32-gon around the disc. Also (m,) bool: the disc is all coarse shadow (the UAV inside a
    coarse building, or a piece covering the whole 32-gon)."""
    p_count = cu.shape[0]
    out = np.zeros((p_count, _VMAX, 2))
    nv = np.zeros(p_count, dtype=np.int64)
    area = np.zeros(p_count)
    bbox = np.zeros((p_count, 4))
    tri_cum = np.zeros((p_count, _VMAX))
    full = np.zeros(m, dtype=np.bool_)
    pts = np.empty((_VMAX, 2))
    tmp = np.empty((_VMAX, 2))
    rgon = 1.0 / math.cos(math.pi / SIDES)  # circumradius / apothem of the clipping polygon
    for p in range(p_count):
        i, b = cu[p], cb[p]
        if full[i]:
            continue
        ux, uy, uz = uavs[i, 0], uavs[i, 1], uavs[i, 2]
        h = bh[b]
        s0, s1 = start[b], start[b + 1]
        k = s1 - s0
        # distance from the UAV's ground point to the (convex, CCW) footprint; 0 inside
        inside = True
        dmin = np.inf
        for a in range(k):
            ax, ay = verts[s0 + a, 0], verts[s0 + a, 1]
            bx, by = verts[s0 + (a + 1) % k, 0], verts[s0 + (a + 1) % k, 1]
            ex, ey = bx - ax, by - ay
            if ex * (uy - ay) - ey * (ux - ax) < 0.0:
                inside = False
            ll = ex * ex + ey * ey
            t = 0.0 if ll <= 0.0 else min(1.0, max(0.0, ((ux - ax) * ex + (uy - ay) * ey) / ll))
            qx, qy = ux - ax - t * ex, uy - ay - t * ey
            dmin = min(dmin, math.sqrt(qx * qx + qy * qy))
        if inside:
            dmin = 0.0
        reach = math.sqrt((centers[i, 0] - ux) ** 2 + (centers[i, 1] - uy) ** 2) + radii[i] * 1.1
        if h >= uz:
            if dmin <= 0.0:
                full[i] = True
                continue
            s = 1.0 + reach / dmin
        else:
            s = (uz - zu) / (uz - h)
            if dmin > 0.0:
                s = min(s, 1.0 + reach / dmin)
        s = min(s, 1e6)
        for a in range(k):
            x, y = verts[s0 + a, 0], verts[s0 + a, 1]
            pts[a, 0], pts[a, 1] = x, y
            pts[k + a, 0] = ux + s * (x - ux)
            pts[k + a, 1] = uy + s * (y - uy)
        nh = _hull(pts, 2 * k, out[p])
        # the disc against the hull's edges: outside one by more than r: no piece; inside all by
        # the clipping polygon's circumradius: the disc is all shadow
        cx, cy, r = centers[i, 0], centers[i, 1], radii[i]
        contain, apart = nh >= 3, nh < 3
        for a in range(nh):
            bb = a + 1 if a + 1 < nh else 0
            ex, ey = out[p, bb, 0] - out[p, a, 0], out[p, bb, 1] - out[p, a, 1]
            ll = math.sqrt(ex * ex + ey * ey)
            if ll <= 0.0:
                continue
            d = (ex * (cy - out[p, a, 1]) - ey * (cx - out[p, a, 0])) / ll
            if d < rgon * r:
                contain = False
            if d < -r:
                apart = True
                break
        if apart:
            continue
        if contain:
            full[i] = True
            continue
        nc = _clip(out[p], nh, centers[i, 0], centers[i, 1], radii[i], tmp, normals) if nh >= 3 else 0
        nv[p] = nc
        area[p] = _area(out[p], nc) if nc >= 3 else 0.0
        if area[p] >= (1.0 - 1e-9) * gon_area * radii[i] * radii[i]:
            full[i] = True  # the coarse shadow covers the whole disc: U(C) alone
        if nc >= 3:
            bbox[p, 0], bbox[p, 1] = out[p, :nc, 0].min(), out[p, :nc, 1].min()
            bbox[p, 2], bbox[p, 3] = out[p, :nc, 0].max(), out[p, :nc, 1].max()
            acc = 0.0
            for j in range(1, nc - 1):  # the fan triangles' cumulative areas
                ax, ay = out[p, 0, 0], out[p, 0, 1]
                acc += 0.5 * ((out[p, j, 0] - ax) * (out[p, j + 1, 1] - ay)
                              - (out[p, j + 1, 0] - ax) * (out[p, j, 1] - ay))
                tri_cum[p, j] = acc
    row_start = np.zeros(m + 1, dtype=np.int64)
    total = np.zeros(m)
    for p in range(p_count):
        row_start[cu[p] + 1] += 1
        if full[cu[p]]:
            area[p] = 0.0  # rows that sample U(C) alone keep no pieces
        total[cu[p]] += area[p]
    for i in range(m):
        row_start[i + 1] += row_start[i]
    beta_row = np.zeros(m)
    for i in range(m):
        if total[i] > 0.0 and not full[i]:
            beta_row[i] = beta
    return out, nv, area, bbox, tri_cum, row_start, total, beta_row


@compiled
def _draw(u: np.ndarray, n: int, beta: np.ndarray, centers: np.ndarray, radii: np.ndarray, row_start: np.ndarray,
          verts: np.ndarray, nv: np.ndarray, area: np.ndarray, total: np.ndarray, tri_cum: np.ndarray) -> np.ndarray:
    """(m * n, 2) draws of q_fa from the uniforms u (m * n, 4): u0 picks the component; for q_G,
    u1 the piece and its fan triangle (by area) and u2, u3 the point in the triangle; for U(C),
    (u1, u2) a point of the disc's bounding square, kept when inside the disc (pi / 4 of the time,
    no trigonometry), else the polar point of (u0 given u0 >= beta, u3), which is independent of
    the rejected pair: uniform on the disc either way."""
    out = np.empty((u.shape[0], 2))
    for t in range(u.shape[0]):
        i = t // n
        if u[t, 0] < beta[i]:
            target = u[t, 1] * total[i]
            p = row_start[i]
            acc = 0.0
            for q in range(row_start[i], row_start[i + 1]):  # the piece, by area
                if area[q] > 0.0:
                    p = q
                    if acc + area[q] >= target:
                        break
                    acc += area[q]
            target -= acc
            j = nv[p] - 2
            for jj in range(1, nv[p] - 1):  # its fan triangle, by area
                if tri_cum[p, jj] >= target and tri_cum[p, jj] > tri_cum[p, jj - 1]:
                    j = jj
                    break
            s, r2 = u[t, 2], u[t, 3]
            if s + r2 > 1.0:
                s, r2 = 1.0 - s, 1.0 - r2
            ax, ay = verts[p, 0, 0], verts[p, 0, 1]
            out[t, 0] = ax + s * (verts[p, j, 0] - ax) + r2 * (verts[p, j + 1, 0] - ax)
            out[t, 1] = ay + s * (verts[p, j, 1] - ay) + r2 * (verts[p, j + 1, 1] - ay)
            continue
        x, y = 2.0 * u[t, 1] - 1.0, 2.0 * u[t, 2] - 1.0
        if x * x + y * y < 1.0:
            out[t, 0] = centers[i, 0] + radii[i] * x
            out[t, 1] = centers[i, 1] + radii[i] * y
        else:
            rho = radii[i] * math.sqrt((u[t, 0] - beta[i]) / (1.0 - beta[i])) * (1.0 - 1e-12)
            ang = 2.0 * math.pi * u[t, 3]
            out[t, 0] = centers[i, 0] + rho * math.cos(ang)
            out[t, 1] = centers[i, 1] + rho * math.sin(ang)
    return out


@compiled
def _count_one(x: float, y: float, p0: int, p1: int, verts: np.ndarray, nv: np.ndarray, area: np.ndarray,
               bbox: np.ndarray) -> int:
    """The number of pieces p0..p1-1 (closed, CCW, convex) containing (x, y)."""
    c = 0
    for p in range(p0, p1):
        if area[p] <= 0.0 or x < bbox[p, 0] or y < bbox[p, 1] or x > bbox[p, 2] or y > bbox[p, 3]:
            continue
        k = nv[p]
        ok = True
        for a in range(k):
            b = a + 1 if a + 1 < k else 0
            if (verts[p, b, 0] - verts[p, a, 0]) * (y - verts[p, a, 1]) \
                    - (verts[p, b, 1] - verts[p, a, 1]) * (x - verts[p, a, 0]) < 0.0:
                ok = False
                break
        if ok:
            c += 1
    return c


@compiled
def _count(z: np.ndarray, row_start: np.ndarray, verts: np.ndarray, nv: np.ndarray, area: np.ndarray,
           bbox: np.ndarray) -> np.ndarray:
    """(m, n) the number of the row's pieces containing z[i, j]."""
    m, n = z.shape[0], z.shape[1]
    out = np.zeros((m, n), dtype=np.int64)
    for i in range(m):
        for j in range(n):
            out[i, j] = _count_one(z[i, j, 0], z[i, j, 1], row_start[i], row_start[i + 1], verts, nv, area, bbox)
    return out


@compiled
def _terms(z: np.ndarray, centers: np.ndarray, radii: np.ndarray, area_c: np.ndarray, beta: np.ndarray,
           total: np.ndarray, row_start: np.ndarray, verts: np.ndarray, nv: np.ndarray, area: np.ndarray,
           bbox: np.ndarray, user_height: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Inside C, q_fa and the LoS query of the inside draws (Guide.terms)."""
    m, n = z.shape[0], z.shape[1]
    inside = np.zeros((m, n), dtype=np.bool_)
    q = np.zeros((m, n))
    pts = np.empty((m * n, 3))
    idx = np.empty(m * n, dtype=np.int64)
    k = 0
    for i in range(m):
        cx, cy, r2 = centers[i, 0], centers[i, 1], radii[i] * radii[i]
        b = beta[i]
        base = (1.0 - b) / area_c[i]
        for j in range(n):
            x, y = z[i, j, 0], z[i, j, 1]
            ex, ey = x - cx, y - cy
            if ex * ex + ey * ey > r2:
                continue
            inside[i, j] = True
            qq = base
            if b > 0.0:
                qq += b * _count_one(x, y, row_start[i], row_start[i + 1], verts, nv, area, bbox) / total[i]
            q[i, j] = qq
            pts[k, 0], pts[k, 1], pts[k, 2] = x, y, user_height
            idx[k] = i * n + j
            k += 1
    return inside, q, pts[:k], idx[:k]

