"""The fallback tracer: embreex's own OCCLUDED calls on one core, with numpy ray preparation
and culling in reused chunk buffers.

Used where the direct Embree kernel (:mod:`twin.radio.embree_direct`) is unavailable, and by
``twin bench los`` to prepare the rays of the raw embreex floor.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from twin.radio.solid_grid import CULL_SAMPLES, SolidGrid

CHUNK = 8192
"""Rays per chunk of the reused buffers."""


class EmbreexTracer:
    """Prepares and traces rays chunk by chunk in reused cache-sized buffers (structure of
    arrays: contiguous columns; embreex takes the transposed views as they are), and skips the
    rays that a sample proves blocked (see :class:`SolidGrid`)."""

    def __init__(self, scene: Any, origin: np.ndarray, eps: float, grid: SolidGrid | None,
                 k: int = CHUNK) -> None:
        self.scene, self.eps, self.grid = scene, float(eps), grid
        self.origin = np.asarray(origin, dtype=np.float64)
        self.d64 = np.empty((3, k))
        self.len64 = np.empty(k)
        self.oc = np.empty((3, k), np.float32)
        self.dc = np.empty((3, k), np.float32)
        self.t = np.empty(k, np.float32)
        self.f = [np.empty(k, np.float32) for _ in range(6)]
        self.idx = [np.empty(k, np.intp) for _ in range(2)]
        self.b = [np.empty(k, np.bool_) for _ in range(3)]
        self.res = np.empty(k, np.bool_)
        self.s = [np.float32(1.0 - u) for u in CULL_SAMPLES]  # ray parameters of the samples
        self.s_max = max(self.s)

    def prepare(self, points: np.ndarray, uavs: np.ndarray) -> int:
        """Fill the first k rays (columns ``oc``, ``dc`` (3, k), ``t`` (k,)) for segments
        ``points`` (k, 3) -> ``uavs`` (k, 3) [m]: from the UAV (scene frame) along point - UAV,
        stopping ``eps`` short of the point; segments shorter than ``eps`` get tfar = 0."""
        k = len(points)
        d64, ln, o, d, t = self.d64[:, :k], self.len64[:k], self.oc[:, :k], self.dc[:, :k], self.t[:k]
        for i in range(3):
            np.subtract(points[:, i], uavs[:, i], out=d64[i])
            np.subtract(uavs[:, i], self.origin[i], out=o[i])
        d[...] = d64
        np.multiply(d64[0], d64[0], out=ln)
        for i in (1, 2):
            ln += d64[i] * d64[i]
        np.sqrt(ln, out=ln)
        short = ln <= self.eps
        if short.any():
            d[0, short], d[1, short], d[2, short] = 0.0, 0.0, 1.0
            ln[short] = np.inf
            np.divide(self.eps, ln, out=ln)
            np.subtract(1.0, ln, out=t)
            t[short] = 0.0
        else:
            np.divide(self.eps, ln, out=ln)
            np.subtract(1.0, ln, out=t)
        return k

    def proven_blocked(self, k: int) -> np.ndarray | None:
        """(k,) bool: rays with a sample (at the fractions CULL_SAMPLES of the segment from its
        point) inside a building, i.e. blocked for certain; None without a grid."""
        g = self.grid
        if g is None:
            return None
        o, d, t = self.oc[:, :k], self.dc[:, :k], self.t[:k]
        X, Y, DX, DY, x, y = (a[:k] for a in self.f)
        ix, iy = (a[:k] for a in self.idx)
        hit, tmp, below = (a[:k] for a in self.b)
        # cell coordinates of origin and direction
        np.subtract(o[0], g.x0, out=X)
        X *= g.ig
        np.subtract(o[1], g.y0, out=Y)
        Y *= g.ig
        np.multiply(d[0], g.ig, out=DX)
        np.multiply(d[1], g.ig, out=DY)
        hit[...] = False
        for s in self.s:
            np.multiply(DX, s, out=x)
            x += X
            np.clip(x, 0.0, g.nx - 1, out=x)
            np.multiply(DY, s, out=y)
            y += Y
            np.clip(y, 0.0, g.ny - 1, out=y)
            np.copyto(ix, x, casting="unsafe")
            np.copyto(iy, y, casting="unsafe")
            ix *= g.ny
            ix += iy
            np.take(g.top, ix, out=x)  # x: the cell's solid top
            np.multiply(d[2], s, out=y)
            y += o[2]  # y: the sample's z
            np.less(y, x, out=below)
            np.greater(y, g.zlo, out=tmp)
            below &= tmp
            hit |= below
        # the samples lie on the traced ray (s <= tfar) except on segments shorter than eps / u
        np.greater_equal(t, self.s_max, out=tmp)
        hit &= tmp
        return hit

    def trace(self, points: np.ndarray, uavs: np.ndarray, out: np.ndarray, cull: bool = True) -> int:
        """Write clear flags of segments ``points`` (n, 3) -> ``uavs`` (n, 3) [m] into ``out`` (n,);
        returns how many were proven blocked without tracing."""
        run = self.scene.run
        culled = 0
        for a in range(0, len(points), CHUNK):
            b = min(a + CHUNK, len(points))
            k = self.prepare(points[a:b], uavs[a:b])
            o, d, t = self.oc[:, :k].T, self.dc[:, :k].T, self.t[:k]
            hit = self.proven_blocked(k) if cull else None
            if hit is None:
                out[a:b] = run(o, d, dists=t, query="OCCLUDED") != 0
                continue
            keep = np.flatnonzero(~hit)
            culled += k - len(keep)
            res = out[a:b]
            res[...] = False
            if len(keep):
                # gather along the contiguous columns (5x faster than rows of the transposed views)
                res[keep] = run(np.take(self.oc[:, :k], keep, axis=1).T, np.take(self.dc[:, :k], keep, axis=1).T,
                                dists=np.take(t, keep), query="OCCLUDED") != 0
        return culled
