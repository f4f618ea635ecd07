"""Line of sight between ground points and UAVs: one protocol, interchangeable engines.

A query asks whether the straight segment from a point (a user, a coverage sample) to a UAV is
clear of buildings. Every engine answers the same question:

- ``visible(points (n, 3) [m], uav (3,) [m]) -> (n,) bool``, True where the segment is clear;
- ``visible_pairs(points (n, 3), uavs (m, 3)) -> (n, m) bool``.

Engines: :class:`EmbreeLos` (triangle mesh, float32 Embree occlusion rays, threaded) and
:class:`twin.radio.shadows.ShadowLos` (exact, prism buildings, ground shadows as polygons).

Stated answers for awkward input (the same in every engine, tested in tests/radio/test_los.py):

- NaN or inf anywhere, a wrong shape, or any point / UAV below ground (z < 0): ``TwinError``.
- A point inside a building: not visible (the segment leaves the building through a wall/roof).
- A UAV inside a building (closed prism, roof included): nothing is visible from it.
- A zero-length segment (point == UAV, UAV outside buildings): visible.
- An empty city: everything is visible.
- Segments passing within ``EPS_M`` of a building surface may go either way (float32 rounding).
"""

from __future__ import annotations

import logging
import math
import os
import subprocess
import sys
import threading
import time
import weakref
from collections import OrderedDict
from multiprocessing import shared_memory
from typing import Any, Protocol

import numpy as np

from twin.errors import TwinError

log = logging.getLogger(__name__)

EPS_M = 1e-3
"""Segments are tested from the UAV up to EPS_M [m] short of the point: a point on a wall is clear."""

SPLIT_MIN_RAYS = 32768
"""Batches at least this large are split over the engine's parallel lanes (processes)."""

PROBE_BATCHES = 16
"""Every this many big batches, the way (split or one lane) measured slower is timed again."""

CULL_SAMPLES = (0.2, 0.4)
"""Where along each segment (fraction of its length, from the point) a sample inside a building
proves the segment blocked before it is traced (see ``_SolidGrid``)."""

CULL_CELLS = 160_000
"""About how many cells the culling grid has (a 1.5 km city: 3.75 m cells, 0.6 MB)."""


class LosEngine(Protocol):
    """What every LoS engine offers."""

    def visible(self, points: np.ndarray, uav: np.ndarray) -> np.ndarray:
        """(n,) bool: True where the segment from ``points[i]`` to ``uav`` is clear."""
        ...

    def visible_pairs(self, points: np.ndarray, uavs: np.ndarray) -> np.ndarray:
        """(n, m) bool: True where the segment from ``points[i]`` to ``uavs[j]`` is clear."""
        ...


def check_points(points: Any, what: str = "points") -> np.ndarray:
    """``points`` as a (n, 3) float64 array [m]; TwinError for a bad shape, NaN/inf or z < 0."""
    a = np.asarray(points, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3:
        raise TwinError(f"{what} must have shape (n, 3) [m], got {a.shape}; pass one x, y, z row per point")
    if a.shape[0] == 0:
        return a
    # one reduction on the fast path: the sum is finite iff every entry is (barring overflow,
    # which the exact check below then clears)
    if not math.isfinite(a.sum()) and not np.isfinite(a).all():
        row = int(np.flatnonzero(~np.isfinite(a).all(axis=1))[0])
        raise TwinError(f"{what} row {row} is not finite ({a[row].tolist()}); drop absent users before LoS queries")
    if a[:, 2].min() < 0.0:
        row = int(np.argmin(a[:, 2]))
        raise TwinError(f"{what} row {row} is below ground (z = {a[row, 2]:.6g} m); heights must be >= 0")
    return a


def check_uav(uav: Any) -> np.ndarray:
    """``uav`` as a (3,) float64 position [m]; TwinError for a bad shape, NaN/inf or z < 0."""
    a = np.asarray(uav, dtype=np.float64)
    if a.shape != (3,):
        raise TwinError(f"a UAV position must have shape (3,) [m], got {a.shape}; pass x, y, z")
    if not (math.isfinite(a[0]) and math.isfinite(a[1]) and math.isfinite(a[2])):
        raise TwinError(f"UAV position {a.tolist()} is not finite; check the planner's actions")
    if a[2] < 0.0:
        raise TwinError(f"UAV at z = {a[2]:.6g} m is below ground; clamp altitudes to [h_min, h_max]")
    return a


class _Pose:
    """One UAV position: world xyz (3,) float64, scene-frame xyz (3,) float32, inside flag, and a
    reusable (k, 3) float32 buffer of its scene-frame position (the rays' origins)."""

    __slots__ = ("xyz", "xyz32", "inside", "eps2", "_buf")

    def __init__(self, xyz: np.ndarray, xyz32: np.ndarray, inside: bool, eps2: float) -> None:
        self.xyz, self.xyz32, self.inside, self.eps2 = xyz, xyz32, inside, eps2
        self._buf = np.empty((0, 3), dtype=np.float32)

    def origins(self, n: int) -> np.ndarray:
        """(n, 3) float32 rows equal to ``xyz32`` (never written after it is filled)."""
        if len(self._buf) < n:
            buf = np.empty((max(n, 128), 3), dtype=np.float32)
            buf[...] = self.xyz32
            self._buf = buf
        return self._buf[:n]


class EmbreeLos:
    """LoS on a triangle mesh with Embree occlusion rays (trimesh's embreex).

    Embree works in float32. The scene is shifted so that the centre of the mesh's bounding box is
    the origin: a 1.5 km city then has coordinates <= ~1.1 km, where float32 spacing is ~0.06 mm,
    well below ``EPS_M`` = 1 mm. Each segment is cast from the UAV towards the point and stops
    ``EPS_M`` short of it (``tfar``), so a building behind the UAV or beyond the point never
    blocks (unlike trimesh's ``intersects_any``, which tests whole rays).

    Batches of at least ``SPLIT_MIN_RAYS`` rays are split over ``threads`` parallel lanes: this
    process plus ``threads - 1`` worker processes (started on first use, each with its own scene).
    Threads would not help: embreex takes the GIL back for every ray, so two threads trace no
    faster than one (measured, see docs/RADIO.md).

    Args:
        mesh: trimesh.Trimesh of closed building prisms [m] (any object with ``vertices`` (v, 3)
            and ``faces`` (f, 3)). An empty mesh makes every segment visible.
        threads: parallel lanes for big batches (1 = no worker processes); default: the CPUs.
        eps_m: how far short of the point a ray stops [m].
    """

    def __init__(self, mesh: Any, threads: int | None = None, eps_m: float = EPS_M) -> None:
        vertices = np.asarray(mesh.vertices, dtype=np.float64).reshape(-1, 3)
        faces = np.asarray(mesh.faces, dtype=np.int64).reshape(-1, 3)
        if not np.isfinite(vertices).all():
            raise TwinError("the city mesh has NaN/inf vertices; rebuild the city")
        self.eps_m = float(eps_m)
        self.threads = max(1, int(threads if threads is not None else (os.cpu_count() or 1)))
        self.origin = (
            0.5 * (vertices.min(axis=0) + vertices.max(axis=0)) if len(vertices) else np.zeros(3)
        )
        self._scene = None
        self._vertices32 = (vertices - self.origin).astype(np.float32)
        self._faces32 = faces.astype(np.int32)
        if len(faces):
            from embreex import rtcore_scene
            from embreex.mesh_construction import TriangleMesh

            self._scene = rtcore_scene.EmbreeScene()
            TriangleMesh(scene=self._scene, vertices=self._vertices32, indices=self._faces32)
        self._grid = _SolidGrid.build(self._scene, self._vertices32, self._faces32) if self._scene else None
        self._tracer = _Tracer(self._scene, self.origin, self.eps_m, self._grid)
        self._busy = threading.Lock()
        self._lanes: _Lanes | None = None
        self._poses: OrderedDict[bytes, _Pose] = OrderedDict()

    # ------------------------------------------------------------------ public
    def visible(self, points: np.ndarray, uav: np.ndarray) -> np.ndarray:
        """(n,) bool: True where the segment from ``points`` (n, 3) [m] to ``uav`` (3,) is clear."""
        p = np.asarray(points, dtype=np.float64)
        n = len(p) if p.ndim == 2 else 0
        if n == 0 or p.shape[1] != 3 or self._scene is None or n >= SPLIT_MIN_RAYS:
            return self._visible_checked(p, uav)
        pose = self._pose(uav)
        # lean path for small batches (one user's samples): three reductions validate the input
        # (NaN/inf reach the squared lengths; short segments and z < 0 need the slow path)
        d = p - pose.xyz
        length2 = np.einsum("ij,ij->i", d, d)
        if not (length2.max() < np.inf and length2.min() > pose.eps2 and p[:, 2].min() >= 0.0):
            return self._visible_checked(p, uav)
        if pose.inside:
            return np.zeros(n, dtype=bool)
        tfar = (1.0 - self.eps_m / np.sqrt(length2)).astype(np.float32)
        return self._scene.run(pose.origins(n), d.astype(np.float32), dists=tfar, query="OCCLUDED") != 0

    def visible_pairs(self, points: np.ndarray, uavs: np.ndarray) -> np.ndarray:
        """(n, m) bool: True where the segment from ``points[i]`` to ``uavs[j]`` is clear."""
        p = check_points(points)
        q = check_points(uavs, "UAV positions")
        n, m = len(p), len(q)
        if self._scene is None or n == 0 or m == 0:
            return np.ones((n, m), dtype=bool)
        out = self._clear(np.repeat(p, m, axis=0), np.tile(q, (n, 1))).reshape(n, m)
        inside = np.array([self.uav_inside(u) for u in q], dtype=bool)
        out[:, inside] = False
        return out

    def visible_segments(self, points: np.ndarray, uavs: np.ndarray) -> np.ndarray:
        """(n,) bool: True where the segment from ``points[i]`` to ``uavs[i]`` (both (n, 3) [m])
        is clear; one UAV per row (all users of a step, each to its own UAV)."""
        p = check_points(points)
        q = check_points(uavs, "UAV positions")
        if p.shape != q.shape:
            raise TwinError(f"points {p.shape} and uavs {q.shape} must match row for row")
        if self._scene is None or len(p) == 0:
            return np.ones(len(p), dtype=bool)
        out = self._clear(p, q)
        # runs of rows with the same UAV (callers list each UAV's segments together)
        starts = np.flatnonzero(np.r_[True, np.any(q[1:] != q[:-1], axis=1)])
        ends = np.r_[starts[1:], len(q)]
        for a, b in zip(starts, ends):
            if self.uav_inside(q[a]):
                out[a:b] = False
        return out

    def uav_inside(self, uav: np.ndarray) -> bool:
        """Whether ``uav`` (3,) [m] is inside a building (closed prism): the first face straight
        above it faces up. Cached per pose."""
        return self._pose(uav).inside

    def _pose(self, uav: Any) -> _Pose:
        """The validated, cached facts about one UAV position (the last 256 poses)."""
        key = uav.tobytes() if isinstance(uav, np.ndarray) and uav.dtype == np.float64 else None
        pose = self._poses.get(key) if key is not None else None
        if pose is None:
            c = check_uav(uav)
            key = c.tobytes()
            inside = False
            if self._scene is not None:
                o = (c - self.origin).astype(np.float32)[None]
                r = self._scene.run(o, np.array([[0.0, 0.0, 1.0]], np.float32), query="INTERSECT", output=1)
                inside = bool(r["primID"][0] >= 0 and r["Ng"][0, 2] > 0.0)
            pose = _Pose(c, (c - self.origin).astype(np.float32), inside, self.eps_m**2)
            self._poses[key] = pose
            if len(self._poses) > 256:
                self._poses.popitem(last=False)
        return pose

    def _visible_checked(self, points: np.ndarray, uav: Any) -> np.ndarray:
        p = check_points(points)
        pose = self._pose(uav)
        if self._scene is None or len(p) == 0:
            return np.ones(len(p), dtype=bool)
        if pose.inside:
            return np.zeros(len(p), dtype=bool)
        return self._clear(p, pose.xyz)

    def occluded_raw(self, origins: np.ndarray, directions: np.ndarray, tfar: np.ndarray) -> np.ndarray:
        """One single-threaded embreex OCCLUDED call on prepared float32 rays (scene frame).

        The floor that :meth:`visible` stands on, for the benchmark. Returns (n,) bool blocked.
        """
        if self._scene is None:
            return np.zeros(len(origins), dtype=bool)
        return self._scene.run(origins, directions, dists=tfar, query="OCCLUDED") == 0

    def prepare_rays(self, points: np.ndarray, uavs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The float32 rays :meth:`visible` traces for segments ``points`` (n, 3) -> ``uavs``
        ((n, 3) or (3,)) [m]: (origins (n, 3), directions (n, 3), tfar (n,)), scene frame.

        Each ray starts at the UAV and runs along point - UAV (not normalised) up to
        ``tfar = 1 - eps/length``, i.e. it stops ``eps_m`` short of the point; segments shorter
        than ``eps_m`` get tfar = 0 (clear).
        """
        p = np.asarray(points, dtype=np.float64)
        q = np.broadcast_to(np.asarray(uavs, dtype=np.float64), p.shape)
        n = len(p)
        o, d, t = np.empty((n, 3), np.float32), np.empty((n, 3), np.float32), np.empty(n, np.float32)
        tr = _Tracer(self._scene, self.origin, self.eps_m, None)
        for a in range(0, n, _CHUNK):
            b = min(a + _CHUNK, n)
            k = tr.prepare(p[a:b], q[a:b])
            o[a:b], d[a:b], t[a:b] = tr.oc[:, :k].T, tr.dc[:, :k].T, tr.t[:k]
        return o, d, t

    def close(self) -> None:
        """Stop the worker processes (safe to call twice)."""
        if self._lanes is not None:
            self._lanes.close()
            self._lanes = None

    def __enter__(self) -> EmbreeLos:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ internals
    def _clear(self, points: np.ndarray, targets: np.ndarray) -> np.ndarray:
        """(n,) clear flags for segments points (n, 3) -> targets (n, 3) or (3,)."""
        n = len(points)
        out = np.empty(n, dtype=bool)
        targets = np.broadcast_to(targets, points.shape)
        # the engine's buffers and lanes serve one call at a time; a concurrent call (another
        # thread) traces here with its own buffers
        if not self._busy.acquire(blocking=False):
            _Tracer(self._scene, self.origin, self.eps_m, self._grid).trace(points, targets, out)
            return out
        try:
            big = self.threads > 1 and n >= SPLIT_MIN_RAYS
            if self.threads > 1:
                try:
                    if self._lanes is None:  # started by the first batch of any size, not waited for
                        self._lanes = _Lanes(self._vertices32, self._faces32, self._grid, self.origin,
                                             self.eps_m, self.threads - 1)
                    if big and self._lanes.split_next():
                        t0 = time.perf_counter()
                        self._lanes.run(self._tracer, points, targets, out)
                        self._lanes.timed(True, (time.perf_counter() - t0) / n)
                        return out
                except (OSError, EOFError, BrokenPipeError, RuntimeError) as exc:
                    log.warning("LoS worker processes failed (%s); tracing on one core", exc)
                    self.close()
                    self.threads = 1
                    big = False
            t0 = time.perf_counter()
            self._tracer.trace(points, targets, out)
            if big and self._lanes is not None:
                self._lanes.timed(False, (time.perf_counter() - t0) / n)
            return out
        finally:
            self._busy.release()


_CHUNK = 8192


class _SolidGrid:
    """Cells of a 2D grid (scene frame) whose columns are provably inside a building, for culling.

    ``top`` (nx * ny,) float32: for a solid cell, the z [m, scene frame] below which (down to
    ``zlo``) every point of the cell's column lies at least ``delta`` inside the closed mesh; -inf
    elsewhere. A ray sample that falls below ``top`` and above ``zlo`` is inside a building, so
    the segment through it is blocked: Embree must cross the surface before reaching it (the
    UAV, where it starts, is outside, or the UAV is inside and nothing is visible anyway).

    Built only for a closed, consistently wound mesh (see :func:`_closed_faces`). A cell is solid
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
    def from_params(cls, text: str, top: np.ndarray) -> _SolidGrid:
        x0, y0, ig, nx, ny, zlo = (float(v) for v in text.split())
        return cls(x0, y0, ig, int(nx), int(ny), zlo, top)

    @classmethod
    def build(cls, scene: Any, vertices: np.ndarray, faces: np.ndarray, cells: int = CULL_CELLS) -> _SolidGrid | None:
        """From the scene-frame float32 ``vertices`` (v, 3) and ``faces`` (f, 3); None when the mesh
        is not closed or nothing is solid."""
        paired = _closed_faces(vertices, faces) if len(faces) else None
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


def _closed_faces(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray | None:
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


class _Tracer:
    """Prepares and traces rays chunk by chunk in reused cache-sized buffers (structure of
    arrays: contiguous columns; embreex takes the transposed views as they are), and skips the
    rays that a sample proves blocked (see :class:`_SolidGrid`)."""

    def __init__(self, scene: Any, origin: np.ndarray, eps: float, grid: _SolidGrid | None,
                 k: int = _CHUNK) -> None:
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

    def trace(self, points: np.ndarray, uavs: np.ndarray, out: np.ndarray, cull: bool = True) -> None:
        """Write clear flags of segments ``points`` (n, 3) -> ``uavs`` (n, 3) [m] into ``out`` (n,)."""
        run = self.scene.run
        for a in range(0, len(points), _CHUNK):
            b = min(a + _CHUNK, len(points))
            k = self.prepare(points[a:b], uavs[a:b])
            o, d, t = self.oc[:, :k].T, self.dc[:, :k].T, self.t[:k]
            hit = self.proven_blocked(k) if cull else None
            if hit is None:
                out[a:b] = run(o, d, dists=t, query="OCCLUDED") != 0
                continue
            keep = np.flatnonzero(~hit)
            res = out[a:b]
            res[...] = False
            if len(keep):
                # gather along the contiguous columns (5x faster than rows of the transposed views)
                res[keep] = run(np.take(self.oc[:, :k], keep, axis=1).T, np.take(self.dc[:, :k], keep, axis=1).T,
                                dists=np.take(t, keep), query="OCCLUDED") != 0


class _Lanes:
    """Worker processes, each with its own Embree scene, for big batches.

    embreex re-takes the GIL for every ray, so threads do not trace in parallel (measured: two
    threads are no faster than one); processes do. The workers are plain ``python -c``
    subprocesses (multiprocessing's spawn would re-import the caller's ``__main__``). The scene,
    the culling grid and each batch travel through shared memory; a line on stdin / stdout starts
    / ends a slice (the reply carries the worker's tracing time). The split follows the measured
    speed of each lane: this process's share also pays for copying the workers' inputs.
    Batch buffer layout for capacity C: points (C, 3) f64, uavs (C, 3) f64, flags (C,) bool.
    """

    def __init__(self, vertices32: np.ndarray, faces32: np.ndarray, grid: _SolidGrid | None,
                 origin: np.ndarray, eps: float, count: int) -> None:
        nv, nf = len(vertices32), len(faces32)
        ng = len(grid.top) if grid is not None else 0
        self._mesh = shared_memory.SharedMemory(create=True, size=max(12 * nv + 12 * nf + 4 * ng, 1))
        np.ndarray((nv, 3), np.float32, self._mesh.buf, 0)[:] = vertices32
        np.ndarray((nf, 3), np.int32, self._mesh.buf, 12 * nv)[:] = faces32
        if grid is not None:
            np.ndarray((ng,), np.float32, self._mesh.buf, 12 * nv + 12 * nf)[:] = grid.top
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p))
        init = f"{self._mesh.name} {nv} {nf} " + " ".join(repr(float(v)) for v in (*origin, eps))
        init += f" {ng} " + (grid.params() if grid is not None else "")
        self._procs = [
            subprocess.Popen([sys.executable, "-c", "from twin.radio.los import _lane_main; _lane_main()", init],
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env, text=True, bufsize=1)
            for _ in range(count)
        ]
        self._shm: list[shared_memory.SharedMemory | None] = [None]
        self._cap = 0
        self._share = 0.92 / (count + 1)  # this lane's fraction of a batch, then as measured
        self._batches, self._warm = 0, False
        self._split_s: float | None = None  # wall time per ray of split batches [s], smoothed
        self._alone_s: float | None = None  # ... and of big batches traced in this process alone
        self._finalizer = weakref.finalize(self, _Lanes._shutdown, self._procs, self._shm, self._mesh)

    def _buffers(self, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if n > self._cap:
            if self._shm[0] is not None:
                self._shm[0].close()
                self._shm[0].unlink()
            self._cap = max(n, 2 * self._cap)
            self._shm[0] = shared_memory.SharedMemory(create=True, size=self._cap * 49)
        buf, c = self._shm[0].buf, self._cap
        return (np.ndarray((c, 3), np.float64, buf, 0), np.ndarray((c, 3), np.float64, buf, 24 * c),
                np.ndarray((c,), np.bool_, buf, 48 * c))

    def run(self, tracer: _Tracer, points: np.ndarray, uavs: np.ndarray, out: np.ndarray) -> None:
        n = len(points)
        workers = len(self._procs)
        mine = min(max(int(n * self._share), 0), n - workers)
        rest = n - mine
        t0 = time.perf_counter()
        P, Q, F = self._buffers(rest)
        P[:rest] = points[mine:]
        Q[:rest] = uavs[mine:]
        cuts = np.linspace(0, rest, workers + 1).astype(int)
        for proc, a, b in zip(self._procs, cuts[:-1], cuts[1:]):
            proc.stdin.write(f"{self._shm[0].name} {self._cap} {a} {b}\n")
        t1 = time.perf_counter()
        tracer.trace(points[:mine], uavs[:mine], out[:mine])
        t2 = time.perf_counter()
        worker_s = []
        for proc in self._procs:
            reply = proc.stdout.readline().split()
            if not reply or reply[0] != "ok":
                raise RuntimeError(f"LoS worker: {' '.join(reply) or 'exited'}")
            worker_s.append(float(reply[1]))
        out[mine:] = F[:rest]
        del P, Q, F
        # next split: this lane's time per ray (tracing) and per copied ray against the workers'
        if mine > 0 and rest > 0 and min(worker_s) > 0:
            mine_s, copy_s = (t2 - t1) / mine, (t1 - t0) / rest
            lane_s = max(worker_s) / max(np.diff(cuts).max(), 1)  # the slowest worker per ray
            a = max(lane_s / workers - copy_s, 1e-12)  # seconds per ray taken off this lane
            share = a / (mine_s + a)
            self._share = min(max(0.5 * self._share + 0.5 * share, 0.05), 0.95)

    def split_next(self) -> bool:
        """Whether to split the next big batch: while both ways have been timed, the faster one
        (a busy or throttled machine can make splitting slower than one lane), trying the other
        every PROBE_BATCHES batches. Before that: split (waiting for the workers to be up, not
        timed), one lane (timed), split (timed)."""
        self._batches += 1
        if not self._warm or self._alone_s is None or self._split_s is None:
            return not self._warm or self._alone_s is not None
        faster = self._split_s < self._alone_s
        return faster != (self._batches % PROBE_BATCHES == 0)

    def timed(self, split: bool, per_ray_s: float) -> None:
        """Record a big batch's wall time per ray (the first split, which waits for the workers
        to start, is not counted)."""
        if split and not self._warm:
            self._warm = True
            return
        old = self._split_s if split else self._alone_s
        new = per_ray_s if old is None else 0.5 * (old + per_ray_s)
        if split:
            self._split_s = new
        else:
            self._alone_s = new

    def close(self) -> None:
        self._finalizer()

    @staticmethod
    def _shutdown(procs: list[Any], shm: list[Any], mesh: Any) -> None:
        for proc in procs:
            try:
                proc.stdin.close()
                proc.wait(timeout=5.0)
            except (OSError, subprocess.TimeoutExpired):
                proc.kill()
            if proc.stdout is not None:
                proc.stdout.close()
        for s in [*shm, mesh]:
            if s is not None:
                s.close()
                s.unlink()


def _attach(name: str) -> shared_memory.SharedMemory:
    """Attach to the parent's shared memory without letting this process's tracker unlink it."""
    from multiprocessing import resource_tracker

    shm = shared_memory.SharedMemory(name=name)
    resource_tracker.unregister(shm._name, "shared_memory")
    return shm


def _lane_main() -> None:
    """A worker process (see :class:`_Lanes`): build the scene, then trace the slices it is sent."""
    from embreex import rtcore_scene
    from embreex.mesh_construction import TriangleMesh

    args = sys.argv[1].split()
    mesh_name, nv, nf, ng = args[0], int(args[1]), int(args[2]), int(args[7])
    mesh = _attach(mesh_name)
    scene = rtcore_scene.EmbreeScene()
    TriangleMesh(scene=scene, vertices=np.ndarray((nv, 3), np.float32, mesh.buf, 0).copy(),
                 indices=np.ndarray((nf, 3), np.int32, mesh.buf, 12 * nv).copy())
    grid = None
    if ng:
        top = np.ndarray((ng,), np.float32, mesh.buf, 12 * nv + 12 * nf).copy()
        grid = _SolidGrid.from_params(" ".join(args[8:]), top)
    origin, eps_m = np.array([float(v) for v in args[3:6]]), float(args[6])
    tracer = _Tracer(scene, origin, eps_m, grid)
    shm, name = None, None
    for line in sys.stdin:
        try:
            new_name, cap, a, b = line.split()
            cap, a, b = int(cap), int(a), int(b)
            if new_name != name:
                if shm is not None:
                    shm.close()
                shm, name = _attach(new_name), new_name
            t0 = time.perf_counter()
            P = np.ndarray((cap, 3), np.float64, shm.buf, 0)
            Q = np.ndarray((cap, 3), np.float64, shm.buf, 24 * cap)
            F = np.ndarray((cap,), np.bool_, shm.buf, 48 * cap)
            tracer.trace(P[a:b], Q[a:b], F[a:b])
            del P, Q, F
            sys.stdout.write(f"ok {time.perf_counter() - t0!r}\n")
        except Exception as exc:  # noqa: BLE001 - reported to the parent, which falls back to one core
            sys.stdout.write(f"{type(exc).__name__}: {exc}\n")
        sys.stdout.flush()
    if shm is not None:
        shm.close()
    mesh.close()


def make_los(city: Any, engine: str = "embree", **kwargs: Any) -> LosEngine:
    """The LoS engine ``engine`` ("embree" | "exact") for a City (or any object with ``mesh``,
    ``footprints``, ``heights`` and ``bounds``); ``kwargs`` go to the engine's constructor."""
    if engine == "embree":
        return EmbreeLos(city.mesh, **kwargs)
    if engine == "exact":
        from twin.radio.shadows import ShadowLos

        return ShadowLos(city.footprints, city.heights, city.bounds, **kwargs)
    raise TwinError(f"unknown LoS engine {engine!r}; use 'embree' or 'exact'")
