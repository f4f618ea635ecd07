"""Exact line of sight for prism buildings: ground shadows as polygons.

A building is a prism: footprint F (a shapely polygon, holes allowed) from z = 0 to height h.
For a UAV at p and the horizontal plane z = z_u below it, the segment from a plane point x to p
crosses the prism iff, for some t in [0, 1] with z(t) <= h, p_xy + t (x - p_xy) lies in F; that is
iff x lies in the homothetic copy of F about c = p_xy with scale lambda = 1/t, for some lambda in
[1, s], s = (p_z - z_u) / (p_z - h) (s unbounded when h >= p_z; no shadow when h <= z_u).

The shadow of one building is therefore F swept by homothety from scale 1 to s:

- convex footprint: the convex hull of F and its scaled copy;
- any other footprint (non-convex, holes): F, its scaled copy, and each ring edge's swept
  quadrilateral (a, b, c + s (b - c), c + s (a - c)).

An unbounded (or very long) sweep is cut at the scale where it leaves the clip box (the city
bounds grown by ``margin_m``): beyond scale R / dist(c, F), R = the farthest box corner from c,
nothing new falls inside the box. Shadows are kept per building (not unioned) in an STRtree and
cached per UAV pose, so that a small region only touches the few shadows near it.

The engine keeps the contract of :mod:`twin.radio.los` (the methods of ``LosEngine`` and the
stated answers): a point inside a building is NLoS; a UAV inside a building (closed prism) sees
nothing; points on shadow boundaries count as NLoS. Beyond the contract it gives the shadow
itself (:meth:`ShadowLos.shadow`) and exact NLoS area fractions (:meth:`ShadowLos.nlos_fraction`).
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import shapely
from shapely import STRtree

from twin.errors import TwinError
from twin.radio.los import check_points, check_segments, check_uav

_MAX_SCALE = 1e7  # a sweep is never scaled further (only reached when c is within ~0.2 mm of F)


@dataclass
class _Shadow:
    """The shadow pieces of one pose: (k,) polygons (one per casting building) and their tree."""

    pieces: np.ndarray
    tree: STRtree
    union: shapely.Geometry | None = None


class ShadowLos:
    """Exact LoS for prism buildings.

    Args:
        footprints: (m,) shapely Polygons [m] (MultiPolygons are split into their parts).
        heights: (m,) float64 building heights [m], > 0.
        bounds: (xmin, ymin, xmax, ymax) of the city [m].
        margin_m: shadows are kept up to this far outside ``bounds`` [m]; regions given to
            :meth:`nlos_fraction` must lie within the grown box.
        cache_size: UAV poses whose shadows are kept.
    """

    def __init__(self, footprints: Sequence[shapely.Geometry], heights: npt.ArrayLike, bounds: Sequence[float],
                 margin_m: float = 300.0, cache_size: int = 64) -> None:
        polys, hs = [], []
        heights = np.asarray(heights, dtype=np.float64).reshape(-1)
        if len(footprints) != len(heights):
            raise TwinError(f"{len(footprints)} footprints but {len(heights)} heights; give one height per footprint")
        for geom, h in zip(footprints, heights):
            for part in getattr(geom, "geoms", [geom]):
                if not isinstance(part, shapely.Polygon) or part.is_empty:
                    continue
                polys.append(part)
                hs.append(h)
        self.heights = np.asarray(hs, dtype=np.float64)
        if len(self.heights) and not (np.isfinite(self.heights).all() and self.heights.min() > 0):
            raise TwinError("building heights must be finite and > 0; rebuild the city")
        self.footprints = np.array(polys, dtype=object)
        self.bounds = tuple(float(v) for v in bounds)
        xmin, ymin, xmax, ymax = self.bounds
        self.clip_box = shapely.box(xmin - margin_m, ymin - margin_m, xmax + margin_m, ymax + margin_m)
        self._corners = np.array(shapely.get_coordinates(self.clip_box.exterior)[:4])
        self._tree = STRtree(self.footprints)
        shapely.prepare(self.footprints)
        self._convex = np.array([len(p.interiors) == 0 and p.convex_hull.area - p.area <= 1e-9 * max(p.area, 1.0)
                                 for p in polys], dtype=bool)
        # convex footprints: their exterior vertices, flat, with the owning building index
        rings = [shapely.get_coordinates(polys[i].exterior)[:-1] for i in np.flatnonzero(self._convex)]
        self._cv_xy = np.concatenate(rings) if rings else np.zeros((0, 2))
        self._cv_owner = np.repeat(np.flatnonzero(self._convex), [len(r) for r in rings]).astype(np.int64)
        self._cache: OrderedDict[tuple[bytes, float], _Shadow] = OrderedDict()
        self._cache_size = int(cache_size)

    # ------------------------------------------------------------------ public
    def prepare(self, uav: npt.ArrayLike, user_height: float) -> int:
        """Build (or find cached) the shadows for ``uav`` (3,) [m] on the plane z = ``user_height``;
        returns the number of shadow pieces."""
        return len(self._shadow(check_uav(uav), float(user_height)).pieces)

    def shadow(self, uav: npt.ArrayLike, user_height: float) -> shapely.Geometry:
        """The NLoS region of the plane z = ``user_height`` [m] for ``uav`` (3,) [m], as one
        shapely geometry within the clip box (cached per pose)."""
        sh = self._shadow(check_uav(uav), float(user_height))
        if sh.union is None:
            sh.union = shapely.union_all(sh.pieces) if len(sh.pieces) else shapely.Polygon()
        return sh.union

    def nlos_fraction(self, region: shapely.Geometry, uav: npt.ArrayLike, user_height: float) -> float:
        """Exact NLoS share of the area of ``region`` (shapely polygon(s), [m]) on the plane
        z = ``user_height`` for ``uav`` (3,) [m]; in [0, 1]."""
        area = float(region.area) if region is not None else 0.0
        if not area > 0.0:
            raise TwinError("nlos_fraction needs a region with positive area; pass a polygon such as a disc")
        if not shapely.within(region, self.clip_box):
            raise TwinError("the region reaches beyond the city bounds + margin; grow ShadowLos margin_m")
        sh = self._shadow(check_uav(uav), float(user_height))
        cand = sh.tree.query(region)
        if len(cand) == 0:
            return 0.0
        parts = shapely.intersection(sh.pieces[cand], region)
        blocked = parts[0].area if len(parts) == 1 else shapely.union_all(parts).area
        return float(min(max(blocked / area, 0.0), 1.0))

    def visible(self, points: np.ndarray, uav: np.ndarray) -> np.ndarray:
        """(n,) bool: True where the segment from ``points`` (n, 3) [m] to ``uav`` (3,) is clear.

        Points that share a few heights below the UAV (users, coverage samples) are looked up in
        the cached shadows; any others are tested segment by segment, exactly.
        """
        p = check_points(points)
        c = check_uav(uav)
        out = np.ones(len(p), dtype=bool)
        if len(p) == 0 or len(self.heights) == 0:
            return out
        inbox = shapely.contains_xy(self.clip_box, p[:, 0], p[:, 1])
        zs, inv = np.unique(p[:, 2], return_inverse=True)
        general = ~inbox | (p[:, 2] >= c[2])
        if len(zs) <= 4:
            for k, z in enumerate(zs):
                sel = np.flatnonzero((inv == k) & ~general)
                if len(sel):
                    out[sel] = ~self._in_shadow(self._shadow(c, float(z)), p[sel, :2])
        else:
            general[:] = True
        sel = np.flatnonzero(general)
        if len(sel):
            out[sel] = ~self.blocked_segments(p[sel], c)
        return out

    def visible_pairs(self, points: np.ndarray, uavs: np.ndarray) -> np.ndarray:
        """(n, m) bool: True where the segment from ``points[i]`` to ``uavs[j]`` is clear."""
        p = check_points(points)
        q = check_points(uavs, "UAV positions")
        out = np.ones((len(p), len(q)), dtype=bool)
        for j in range(len(q)):
            out[:, j] = self.visible(p, q[j])
        return out

    def visible_segments(self, points: np.ndarray, uavs: np.ndarray) -> np.ndarray:
        """(n,) bool: True where the segment from ``points[i]`` to ``uavs[i]`` (both (n, 3) [m])
        is clear; rows are grouped by UAV pose."""
        return self._segments(*check_segments(points, uavs))

    def visible_segments_unchecked(self, points: np.ndarray, uavs: np.ndarray) -> np.ndarray:
        """:meth:`visible_segments` for input the caller guarantees (finite (n, 3) float64 rows,
        z >= 0, every UAV outside buildings), without the input checks."""
        return self._segments(np.asarray(points, dtype=np.float64), np.asarray(uavs, dtype=np.float64))

    def uav_inside(self, uav: np.ndarray) -> bool:
        """Whether ``uav`` (3,) [m] lies in a building's closed prism (roof included)."""
        return self._uav_inside(check_uav(uav))

    def close(self) -> None:
        """Nothing to release (no threads); part of the engine contract."""

    def __enter__(self) -> ShadowLos:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _segments(self, p: np.ndarray, q: np.ndarray) -> np.ndarray:
        out = np.ones(len(p), dtype=bool)
        if len(p) == 0:
            return out
        uq, inv = np.unique(q, axis=0, return_inverse=True)
        inv = inv.reshape(-1)
        if len(uq) * 20 > len(p):  # few segments per pose: shadows would not pay for themselves
            inside = np.array([self._uav_inside(u) for u in uq], dtype=bool)
            out[:] = ~self.blocked_segments(p, q)
            out[inside[inv]] = False
            return out
        order = np.argsort(inv, kind="stable")
        cuts = np.searchsorted(inv[order], np.arange(len(uq) + 1))
        for k in range(len(uq)):
            rows = order[cuts[k]:cuts[k + 1]]
            out[rows] = self.visible(p[rows], uq[k])
        return out

    def blocked_segments(self, points: np.ndarray, uavs: np.ndarray) -> np.ndarray:
        """(n,) bool: exact segment-prism test, True where the segment from ``points[i]`` (n, 3)
        to ``uavs`` ((3,) or (n, 3)) [m] meets a building (closed prisms). Any heights."""
        p = np.asarray(points, dtype=np.float64)
        n = len(p)
        q = np.broadcast_to(np.asarray(uavs, dtype=np.float64), (n, 3))
        blocked = np.zeros(n, dtype=bool)
        if n == 0 or len(self.heights) == 0:
            return blocked
        i, j = self._tree.query(_segments(p[:, :2], q[:, :2]))
        if len(i) == 0:
            return blocked
        # the part of each segment with z(t) <= h_j, t in [0, 1] from the point to the UAV
        qz, h = p[i, 2], self.heights[j]
        dz = q[i, 2] - qz
        flat = np.abs(dz) < 1e-12
        with np.errstate(divide="ignore", invalid="ignore"):
            t_h = (h - qz) / dz
        t0 = np.where(flat, 0.0, np.where(dz > 0, 0.0, np.maximum(t_h, 0.0)))
        t1 = np.where(flat, np.where(qz <= h, 1.0, -1.0), np.where(dz > 0, np.minimum(t_h, 1.0), 1.0))
        keep = t0 <= t1
        i, j, t0, t1 = i[keep], j[keep], t0[keep], t1[keep]
        d = q[i, :2] - p[i, :2]
        a = p[i, :2] + t0[:, None] * d
        b = p[i, :2] + t1[:, None] * d
        hit = shapely.intersects(self.footprints[j], _segments(a, b))
        blocked[i[hit]] = True
        return blocked

    # ------------------------------------------------------------------ internals
    def _uav_inside(self, c: np.ndarray) -> bool:
        """Whether ``c`` (3,) [m] lies in a building's closed prism."""
        hit = self._tree.query(shapely.Point(c[:2]), predicate="intersects")
        return bool(len(hit) and self.heights[hit].max() >= c[2])

    def _shadow(self, c: np.ndarray, z_u: float) -> _Shadow:
        key = (c.tobytes(), z_u)
        sh = self._cache.get(key)
        if sh is not None:
            self._cache.move_to_end(key)
            return sh
        if not c[2] > z_u:
            raise TwinError(f"UAV at z = {c[2]:.6g} m is not above the user plane z = {z_u:.6g} m; "
                            "fly above the users")
        sh = self._build(c, z_u)
        self._cache[key] = sh
        if len(self._cache) > self._cache_size:
            self._cache.popitem(last=False)
        return sh

    def _build(self, c: np.ndarray, z_u: float) -> _Shadow:
        cxy = c[:2]
        casting = self.heights >= z_u
        centre = shapely.Point(cxy)
        dist = shapely.distance(self.footprints, centre)
        if np.any(casting & (self.heights >= c[2]) & (dist <= 0.0)):
            pieces = np.array([self.clip_box], dtype=object)  # the UAV is inside a building
            return _Shadow(pieces, STRtree(pieces))
        far = float(np.sqrt(((self._corners - cxy) ** 2).sum(axis=1)).max())
        with np.errstate(divide="ignore"):
            s = np.where(self.heights < c[2], (c[2] - z_u) / np.maximum(c[2] - self.heights, 1e-300), np.inf)
            s_cover = np.where(dist > 0.0, far / dist * (1.0 + 1e-9) + 1.0, np.inf)
        s = np.minimum(np.minimum(s, s_cover), _MAX_SCALE)
        s[~casting] = 0.0
        pieces = []
        # convex footprints, vectorised: hull of the vertices and their images at scale s
        if len(self._cv_owner):
            own = self._cv_owner
            use = casting[own]
            own, v = own[use], self._cv_xy[use]
            if len(own):
                scaled = cxy + s[own, None] * (v - cxy)
                idx = np.concatenate([own, own])
                order = np.argsort(idx, kind="stable")
                dense = np.unique(idx[order], return_inverse=True)[1].reshape(-1)  # 0..k-1
                mp = shapely.multipoints(np.concatenate([v, scaled])[order], indices=dense)
                pieces.append(shapely.convex_hull(mp))
        for k in np.flatnonzero(casting & ~self._convex):
            pieces.append(np.array([_sweep(self.footprints[k], cxy, float(s[k]))], dtype=object))
        allp = np.concatenate(pieces) if pieces else np.zeros(0, dtype=object)
        if len(allp):
            lo = shapely.bounds(allp)
            bx = shapely.bounds(self.clip_box)
            out = (lo[:, 0] < bx[0]) | (lo[:, 1] < bx[1]) | (lo[:, 2] > bx[2]) | (lo[:, 3] > bx[3])
            if out.any():
                allp = allp.copy()
                allp[out] = shapely.intersection(allp[out], self.clip_box)
            allp = allp[~shapely.is_empty(allp) & (shapely.area(allp) > 0.0)]
        return _Shadow(allp, STRtree(allp))

    @staticmethod
    def _in_shadow(sh: _Shadow, xy: np.ndarray) -> np.ndarray:
        """(n,) bool: points xy (n, 2) inside (or on) any shadow piece."""
        inside = np.zeros(len(xy), dtype=bool)
        if len(sh.pieces) == 0:
            return inside
        i, j = sh.tree.query(shapely.points(xy))
        if len(i):
            hit = shapely.intersects_xy(sh.pieces[j], xy[i, 0], xy[i, 1])
            inside[i[hit]] = True
        return inside


def _segments(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(n,) shapely LineStrings a[i] -> b[i] ((n, 2) each), Points where a[i] == b[i]."""
    same = np.all(a == b, axis=1)
    out = np.empty(len(a), dtype=object)
    if (~same).any():
        out[~same] = shapely.linestrings(np.stack([a[~same], b[~same]], axis=1))
    if same.any():
        out[same] = shapely.points(a[same])
    return out


def _sweep(poly: shapely.Polygon, c: np.ndarray, s: float) -> shapely.Geometry:
    """``poly`` swept by homothety about ``c`` (2,) from scale 1 to ``s``: the polygon, its
    scaled copy and every ring edge's swept quadrilateral."""
    scaled = shapely.transform(poly, lambda xy: c + s * (xy - c))
    quads = []
    for ring in [poly.exterior, *poly.interiors]:
        xy = shapely.get_coordinates(ring)
        a, b = xy[:-1], xy[1:]
        cross = (a[:, 0] - c[0]) * (b[:, 1] - c[1]) - (a[:, 1] - c[1]) * (b[:, 0] - c[0])
        ok = np.abs(cross) > 1e-12 * (1.0 + np.abs(a - c).sum(axis=1) * np.abs(b - c).sum(axis=1))
        a, b = a[ok], b[ok]
        q = np.stack([a, b, c + s * (b - c), c + s * (a - c)], axis=1)
        if len(q):
            quads.append(shapely.polygons(q))
    parts = [poly, scaled, *(np.concatenate(quads) if quads else [])]
    return shapely.union_all(parts)
