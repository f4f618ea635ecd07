"""The culling grid: cells of a city whose columns are provably inside a building.

A segment with a point inside a building is blocked for certain, so the LoS engines test a few
samples along each segment against this grid and never trace the ones it proves blocked (see
docs/RADIO.md, "Culling"). Built once per engine from the scene-frame mesh with embreex's
vertical INTERSECT / OCCLUDED casts.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

CULL_SAMPLES = (0.1, 0.2, 0.3, 0.4, 0.5)
"""Where along each segment (fraction of its length, from the point) a sample inside a building
proves the segment blocked before it is traced."""

CULL_CELLS = 160_000
"""About how many cells the culling grid has (a 1.5 km city: 3.75 m cells, 0.6 MB)."""


class SolidGrid:
    """Cells of a 2D grid (scene frame) whose columns are provably inside a building, for culling.

    ``top`` (nx * ny,) float32: for a solid cell, the z [m, scene frame] below which (down to
    ``zlo``) every point of the cell's column lies at least ``delta`` inside the closed mesh; -inf
    elsewhere. A ray sample that falls below ``top`` and above ``zlo`` is inside a building, so
    the segment through it is blocked: Embree must cross the surface before reaching it (the
    UAV, where it starts, is outside, or the UAV is inside and nothing is visible anyway).

    Built only for a closed, consistently wound mesh (see :func:`closed_faces`). A cell is solid
    when no non-horizontal triangle's 2D bounding box comes within ``delta`` of it (so only
    horizontal faces, spanning the whole cell, cross its column) and, at its centre, the first
    face from above faces up, the first face from below faces down, and nothing lies between
    them. The outer ring of cells is never solid (samples outside the grid are clipped onto it).
    """

    __slots__ = ("x0", "y0", "ig", "nx", "ny", "zlo", "top")

    def __init__(self, x0: float, y0: float, ig: float, nx: int, ny: int, zlo: float, top: np.ndarray) -> None:
        self.x0, self.y0, self.ig, self.nx, self.ny, self.zlo = x0, y0, ig, nx, ny, zlo
        self.top = top

    def params(self) -> str:
        return " ".join(repr(float(v)) for v in (self.x0, self.y0, self.ig, self.nx, self.ny, self.zlo))

    @classmethod
    def from_params(cls, text: str, top: np.ndarray) -> SolidGrid:
        x0, y0, ig, nx, ny, zlo = (float(v) for v in text.split())
        return cls(x0, y0, ig, int(nx), int(ny), zlo, top)

    @classmethod
    def build(cls, scene: Any, vertices: np.ndarray, faces: np.ndarray, cells: int = CULL_CELLS) -> SolidGrid | None:
        """From the scene-frame float32 ``vertices`` (v, 3) and ``faces`` (f, 3); None when the mesh
        is not closed or nothing is solid."""
        paired = closed_faces(vertices, faces) if len(faces) else None
        if paired is None:
            return None
        v = vertices.astype(np.float64)
        lo, hi = v.min(axis=0), v.max(axis=0)
        extent = float(max(hi[0] - lo[0], hi[1] - lo[1], 1.0))
        delta = 0.01 + 1e-5 * extent  # >> float32 rounding of scene coordinates (<= ~1e-4 m)
        g = max(0.25, math.sqrt(max(hi[0] - lo[0], 1.0) * max(hi[1] - lo[1], 1.0) / cells))
        x0, y0 = lo[0] - 2 * g, lo[1] - 2 * g
        nx = int((hi[0] - x0) / g) + 3
        ny = int((hi[1] - y0) / g) + 3
        # cells near a non-horizontal triangle (2D bounding box grown by delta): a difference array
        tri = v[faces]  # (f, 3, 3)
        wall = tri[:, :, 2].max(axis=1) > tri[:, :, 2].min(axis=1)
        t = tri[wall]
        i0 = np.clip(np.floor((t[:, :, 0].min(axis=1) - delta - x0) / g).astype(np.int64), 0, nx - 1)
        i1 = np.clip(np.floor((t[:, :, 0].max(axis=1) + delta - x0) / g).astype(np.int64), 0, nx - 1)
        j0 = np.clip(np.floor((t[:, :, 1].min(axis=1) - delta - y0) / g).astype(np.int64), 0, ny - 1)
        j1 = np.clip(np.floor((t[:, :, 1].max(axis=1) + delta - y0) / g).astype(np.int64), 0, ny - 1)
        diff = np.zeros((nx + 1, ny + 1), np.int64)
        np.add.at(diff, (i0, j0), 1)
        np.add.at(diff, (i1 + 1, j0), -1)
        np.add.at(diff, (i0, j1 + 1), -1)
        np.add.at(diff, (i1 + 1, j1 + 1), 1)
        free = np.cumsum(np.cumsum(diff, axis=0), axis=1)[:nx, :ny] == 0
        free[[0, -1], :] = False
        free[:, [0, -1]] = False
        ci, cj = np.nonzero(free)
        top = np.full(nx * ny, -np.inf, np.float32)
        if len(ci) == 0:
            return None
        # column structure at each free cell's centre (a hair off-centre, off any grid-aligned edge)
        cx = x0 + (ci + 0.5 + 1e-4) * g
        cy = y0 + (cj + 0.5 + 2e-4) * g
        ztop, zbot = hi[2] + 1.0, lo[2] - 1.0
        m = len(ci)

        def cast(z: np.ndarray, up: bool, query: str, tfar: np.ndarray | None = None) -> Any:
            o = np.c_[cx, cy, z].astype(np.float32)
            d = np.tile(np.array([0.0, 0.0, 1.0 if up else -1.0], np.float32), (len(o), 1))
            if query == "OCCLUDED":
                return scene.run(o, d, dists=tfar.astype(np.float32), query="OCCLUDED") == 0
            return scene.run(o, d, query="INTERSECT", output=1)

        a = cast(np.full(m, ztop), False, "INTERSECT")
        b = cast(np.full(m, zbot), True, "INTERSECT")
        za = ztop - a["tfar"].astype(np.float64)
        zb = zbot + b["tfar"].astype(np.float64)
        ok = (a["primID"] >= 0) & (a["Ng"][:, 2] > 0) & (b["primID"] >= 0) & (b["Ng"][:, 2] < 0) & (za - zb > 4 * delta)
        ok &= ~paired[np.maximum(a["primID"], 0)] & ~paired[np.maximum(b["primID"], 0)]
        # nothing strictly between the two faces: (zb + delta, za - delta) clear, and the first
        # face up from za - delta / down from zb + delta is the top / bottom face itself (same
        # height, same orientation: not the far side of a slab thinner than delta)
        ok &= ~cast(zb + delta, True, "OCCLUDED", tfar=za - zb - 2 * delta)
        up = cast(za - delta, True, "INTERSECT")
        dn = cast(zb + delta, False, "INTERSECT")
        ok &= (up["primID"] >= 0) & (up["Ng"][:, 2] > 0) & (za - delta + up["tfar"] >= za - 0.1 * delta)
        ok &= (dn["primID"] >= 0) & (dn["Ng"][:, 2] < 0) & (zb + delta - dn["tfar"] <= zb + 0.1 * delta)
        if not ok.any():
            return None
        # one floor for all solid cells: those standing within delta / 2 of the lowest bottom
        zfloor = float(zb[ok].min())
        ok &= zb <= zfloor + 0.5 * delta
        top[ci[ok] * ny + cj[ok]] = (za[ok] - delta).astype(np.float32)
        return cls(x0, y0, 1.0 / g, nx, ny, zfloor + delta, top)


def closed_faces(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray | None:
    """For a closed, consistently wound mesh (vertices merged by position; degenerate triangles,
    which nothing can hit, left out): every directed edge a -> b is matched by as many b -> a,
    i.e. the surface has no boundary. Returns (f,) bool, True for a face that shares its three
    vertices with another face (a two-sided sheet: not a wall of a solid), or None when the mesh
    is not closed."""
    _, inv = np.unique(vertices, axis=0, return_inverse=True)
    f = inv.reshape(-1)[faces].astype(np.int64)
    good = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])
    g = f[good]
    n = int(f.max()) + 1
    a, b = g.reshape(-1), g[:, [1, 2, 0]].reshape(-1)
    if not np.array_equal(np.sort(a * n + b), np.sort(b * n + a)):
        return None
    s = np.sort(f, axis=1)
    _, first, counts = np.unique(s[:, 0] * n * n + s[:, 1] * n + s[:, 2], return_inverse=True, return_counts=True)
    return counts[first.reshape(-1)] > 1


