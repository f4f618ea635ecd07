"""The street area as a raster: Algorithm 1's region C cut to where users can be.

A user's disc of reach (radius |v| Delta t) is the paper's worst case: it reaches into building
interiors and private lots, where nobody walks or drives, and every such point is NLoS. On
``manhattan`` 12 % of a covered pedestrian's disc lies inside buildings, and only 7.5 % of the
users with LoS at the decision instant have a disc P_f below 1 % (the median is 0.23); over the
disc cut to the street area (walkable or drivable) the median is 0 and 55 % pass. The env's
check therefore uses C = disc ∩ street (``coverage.region = "street"``, the default).

The street area (the city's walkable ∪ drivable polygons) is rasterised once per bundle at
``CELL_M`` (cell centres inside the polygons) over the city's bounds and the polygons' own
(:func:`extent`), and cached in the bundle folder. For a disc the
share of its cells that are street is counted exactly on the raster (row prefix sums), so the
estimate P_f(C ∩ S) = sum over draws in C ∩ S of w 1_F / (N share) is unbiased for the rastered
region up to the raster's resolution at the disc's rim (w = p_disc / q; draws outside S count 0
and still count in N). A disc with no street cell centre (a user just off the rastered area, or a
disc smaller than a cell) is used whole, as the paper's disc.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Any

import numpy as np

from twin.jit import compiled
from twin.scenario import DAMAGED

log = logging.getLogger(__name__)

CELL_M = 1.0
"""Raster cell size [m]."""
FILE = "street-mask.npz"


def extent(city: Any) -> tuple[float, float, float, float]:
    """(x0, y0, x1, y1) [m] the raster covers: the city's bounds and its street polygons' (the outer
    streets' sidewalks reach past the network's bounds, 8.4 m on ``manhattan``, and users walk there)."""
    import shapely

    x0, y0, x1, y1 = (float(v) for v in city.bounds)
    for area in (city.walkable, city.drivable):
        if area is not None and not shapely.is_empty(area):
            a0, b0, a1, b1 = area.bounds
            x0, y0, x1, y1 = min(x0, a0), min(y0, b0), max(x1, a1), max(y1, b1)
    return x0, y0, x1, y1


class StreetMask:
    """The street raster of a city: ``mask`` (H, W) bool over cells of ``cell`` m from ``origin``."""

    def __init__(self, mask: np.ndarray, origin: tuple[float, float], cell: float) -> None:
        self.mask = np.ascontiguousarray(mask, dtype=np.bool_)
        self.origin = (float(origin[0]), float(origin[1]))
        self.cell = float(cell)
        cum = np.zeros((mask.shape[0], mask.shape[1] + 1), dtype=np.int32)
        np.cumsum(self.mask, axis=1, out=cum[:, 1:])
        self.cum = cum

    @classmethod
    def of(cls, scenario: Any, cell: float = CELL_M) -> StreetMask:
        """The scenario's street raster, read from its bundle or rasterised (and saved) now."""
        path = Path(scenario.folder) / FILE
        if path.is_file():
            try:
                got = cls._read(path, scenario.city, cell)
                if got is not None:
                    return got
            except DAMAGED as e:
                log.warning("%s: damaged street raster (%s); rasterising it again", path, str(e)[:80])
        m = cls.rasterise(scenario.city, cell)
        tmp = path.with_name(f".{FILE}.{os.getpid()}.tmp")
        try:
            with open(tmp, "wb") as f:
                np.savez(f, mask=m.mask, origin=np.array(m.origin), cell=np.array(cell))
            os.replace(tmp, path)
        except OSError:
            tmp.unlink(missing_ok=True)  # a read-only bundle: keep it in memory only
        return m

    @classmethod
    def _read(cls, path: Path, city: Any, cell: float) -> StreetMask | None:
        """The raster in ``path`` when it is this city's at ``cell`` m: a (H, W) bool mask of its
        :func:`extent`, a finite origin at its corner; None when it is another's (or an older layout)."""
        with np.load(path, allow_pickle=False) as d:
            mask, origin, c = d["mask"], d["origin"], d["cell"]
        x0, y0, x1, y1 = extent(city)
        shape = (max(1, int(np.ceil((y1 - y0) / cell))), max(1, int(np.ceil((x1 - x0) / cell))))
        if (c.shape != () or float(c) != cell or mask.dtype != np.bool_ or mask.shape != shape
                or origin.shape != (2,) or not np.allclose(origin, (x0, y0))):
            log.info("%s: a street raster of another city or cell size; rasterising it again", path)
            return None
        return cls(mask, (float(origin[0]), float(origin[1])), cell)

    @classmethod
    def rasterise(cls, city: Any, cell: float = CELL_M) -> StreetMask:
        """Cells whose centre lies in the city's walkable or drivable area.

        A scanline fill: every ring edge of a polygon gives its crossings with the rows of cell
        centres, each row's crossings of one polygon pair up (even-odd: holes are rings too) into
        runs of cells. Linear in the cells plus the rings' length in rows; testing every cell
        against the polygons costs ~2 us a cell (a 4 km city: 16 M cells). A centre exactly on a
        polygon's boundary may fall either way (contains_xy: outside); elsewhere the two agree."""
        import shapely

        x0, y0, x1, y1 = extent(city)
        w, h = max(1, int(np.ceil((x1 - x0) / cell))), max(1, int(np.ceil((y1 - y0) / cell)))
        starts, stops = [], []  # flat (row, column) indices where a run of street cells starts / ends
        parts = [p for area in (city.walkable, city.drivable) for p in shapely.get_parts(area) if not p.is_empty]
        for part in parts:
            a, b = [], []
            for ring in shapely.get_rings(part):
                xy = shapely.get_coordinates(ring)
                a.append(xy[:-1])
                b.append(xy[1:])
            pa, pb = np.concatenate(a), np.concatenate(b)
            lo, hi = np.minimum(pa[:, 1], pb[:, 1]), np.maximum(pa[:, 1], pb[:, 1])
            # rows whose centre y_c = y0 + (j + 0.5) cell lies in [lo, hi): half-open, so a vertex
            # shared by two edges is crossed once
            r0 = np.clip(np.ceil((lo - y0) / cell - 0.5).astype(np.int64), 0, h)
            r1 = np.clip(np.ceil((hi - y0) / cell - 0.5).astype(np.int64), 0, h)
            n = r1 - r0
            if n.sum() == 0:
                continue
            e = np.repeat(np.arange(len(pa)), n)
            row = r0[e] + (np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n))
            yc = y0 + (row + 0.5) * cell
            t = (yc - pa[e, 1]) / (pb[e, 1] - pa[e, 1])
            xc = pa[e, 0] + t * (pb[e, 0] - pa[e, 0])
            order = np.lexsort((xc, row))
            row, xc = row[order], xc[order]
            if len(row) % 2:  # an open ring (not a valid polygon): leave this part out
                continue
            r_in, x_in, x_out = row[0::2], xc[0::2], xc[1::2]
            # cells whose centre lies between the two crossings
            c_in = np.clip(np.floor((x_in - x0) / cell - 0.5).astype(np.int64) + 1, 0, w)
            c_out = np.clip(np.ceil((x_out - x0) / cell - 0.5).astype(np.int64), 0, w)
            keep = c_out > c_in
            starts.append(r_in[keep] * (w + 1) + c_in[keep])
            stops.append(r_in[keep] * (w + 1) + c_out[keep])
        size = h * (w + 1)
        runs = np.zeros(size, dtype=np.int32)
        if starts:
            runs += np.bincount(np.concatenate(starts), minlength=size).astype(np.int32)
            runs -= np.bincount(np.concatenate(stops), minlength=size).astype(np.int32)
        mask = np.cumsum(runs.reshape(h, w + 1), axis=1)[:, :w] > 0
        return cls(mask, (x0, y0), cell)

    def contains(self, z: np.ndarray) -> np.ndarray:
        """(...) bool: the points z (..., 2) lie on a street cell (outside the raster: no)."""
        flat = np.ascontiguousarray(z, dtype=np.float64).reshape(-1, 2)
        return _contains(flat, self.mask, self.origin[0], self.origin[1], self.cell).reshape(z.shape[:-1])

    def share(self, centers: np.ndarray, radii: np.ndarray) -> np.ndarray:
        """(k,) the share of each disc's cells (cell centres inside it) that are street; -1.0 where
        the disc holds no street cell (or no cell centre at all): such a disc is used whole."""
        return _share(np.ascontiguousarray(centers, dtype=np.float64), np.ascontiguousarray(radii, dtype=np.float64),
                      self.cum, self.origin[0], self.origin[1], self.cell)


@compiled
def _contains(z: np.ndarray, mask: np.ndarray, x0: float, y0: float, cell: float) -> np.ndarray:
    h, w = mask.shape
    out = np.zeros(z.shape[0], dtype=np.bool_)
    for t in range(z.shape[0]):
        fi, fj = (z[t, 0] - x0) / cell, (z[t, 1] - y0) / cell
        if fi < 0.0 or fj < 0.0:
            continue
        i, j = int(fi), int(fj)
        if i < w and j < h:
            out[t] = mask[j, i]
    return out


@compiled
def _share(centers: np.ndarray, radii: np.ndarray, cum: np.ndarray, x0: float, y0: float, cell: float) -> np.ndarray:
    h, w = cum.shape[0], cum.shape[1] - 1
    out = np.full(centers.shape[0], -1.0)
    for k in range(centers.shape[0]):
        cx, cy, r = centers[k, 0], centers[k, 1], radii[k]
        j0 = max(0, int(np.ceil((cy - r - y0) / cell - 0.5)))
        j1 = min(h - 1, int(np.floor((cy + r - y0) / cell - 0.5)))
        street, total = 0, 0
        for j in range(j0, j1 + 1):
            dy = y0 + (j + 0.5) * cell - cy
            rem = r * r - dy * dy
            if rem < 0.0:
                continue
            half = np.sqrt(rem)
            i0 = max(0, int(np.ceil((cx - half - x0) / cell - 0.5)))
            i1 = min(w - 1, int(np.floor((cx + half - x0) / cell - 0.5)))
            if i1 < i0:
                continue
            total += i1 - i0 + 1
            street += cum[j, i1 + 1] - cum[j, i0]
        if street > 0:
            out[k] = street / total
    return out
