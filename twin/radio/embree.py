"""The Embree engine: LoS on the city's triangle mesh with float32 occlusion rays, threaded.

It keeps the contract of :mod:`twin.radio.los` (the methods of ``LosEngine`` and the stated
answers for awkward input).
"""

from __future__ import annotations

import itertools
import logging
import math
import os
import threading
from collections import OrderedDict
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np
import numpy.typing as npt
import trimesh

from twin.errors import TwinError
from twin.radio.embree_direct import DirectScene
from twin.radio.embreex_tracer import EmbreexTracer
from twin.radio.los import EPS_M, check_points, check_segments, check_uav
from twin.radio.solid_grid import CULL_SAMPLES, SolidGrid

log = logging.getLogger(__name__)

SPLIT_MIN_RAYS = 8192
"""Batches at least this large are shared between the engine's threads."""

SPLIT_CHUNK = 4096
"""Rays per piece of a shared batch: each thread takes the next piece until none is left, so a
core that another process slows down simply traces fewer pieces."""


class _Pose:
    """One validated UAV position: world xyz (3,) float64 and whether it is inside a building."""

    __slots__ = ("xyz", "inside")

    def __init__(self, xyz: np.ndarray, inside: bool) -> None:
        self.xyz, self.inside = xyz, inside


class EmbreeLos:
    """LoS on a triangle mesh with Embree occlusion rays.

    Embree works in float32. The scene is shifted so that the centre of the mesh's bounding box is
    the origin: a 1.5 km city then has coordinates <= ~1.1 km, where float32 spacing is ~0.06 mm,
    well below ``EPS_M`` = 1 mm. Each segment is traced from ``eps_m`` off the point up to the
    UAV, so a building behind the UAV or beyond the point never blocks (unlike trimesh's
    ``intersects_any``, which tests whole rays).

    Segments are traced by a compiled loop over Embree's C API that releases the GIL
    (:mod:`twin.radio.embree_direct`); batches of at least ``SPLIT_MIN_RAYS`` are shared between
    ``threads`` threads. Segments that a sample proves to pass through a building's solid
    interior are never traced (:class:`twin.radio.solid_grid.SolidGrid`). Where the direct calls
    are unavailable (no libembree4 in the embreex wheel, no numba), embreex's own calls trace on
    one core, with the same answers.

    Args:
        mesh: trimesh.Trimesh of closed building prisms [m] (any object with ``vertices`` (v, 3)
            and ``faces`` (f, 3)). An empty mesh makes every segment visible.
        threads: threads for big batches (1 = this thread only); default: the CPUs.
        eps_m: how far from the point a segment's test starts [m].
        direct: trace through the direct kernel when it is available (False: embreex's calls).
        cull: skip the segments that the culling grid proves blocked (False: trace every one;
            the answers are the same).
    """

    def __init__(self, mesh: trimesh.Trimesh, threads: int | None = None, eps_m: float = EPS_M,
                 direct: bool = True, cull: bool = True) -> None:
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
        self._roof_m = float(vertices[:, 2].max()) if len(vertices) else -np.inf  # the highest vertex [m]
        self._vertices32 = (vertices - self.origin).astype(np.float32)
        self._faces32 = faces.astype(np.int32)
        if len(faces):
            from embreex import rtcore_scene
            from embreex.mesh_construction import TriangleMesh

            self._scene = rtcore_scene.EmbreeScene()
            TriangleMesh(scene=self._scene, vertices=self._vertices32, indices=self._faces32)
        self._grid = SolidGrid.build(self._scene, self._vertices32, self._faces32) if cull and self._scene else None
        self._tracer = EmbreexTracer(self._scene, self.origin, self.eps_m, self._grid)
        self._direct: DirectScene | None = None
        if direct and self._scene is not None:
            try:
                self._direct = DirectScene(self._vertices32, self._faces32)
            except OSError as exc:
                log.warning("LoS traces through embreex on one core (%s)", exc)
        g = self._grid
        self._grid_args = (
            (g.x0, g.y0, g.ig, int(g.nx), int(g.ny), g.zlo, g.top, np.array(CULL_SAMPLES, np.float64))
            if g is not None else (0.0, 0.0, 1.0, 0, 0, 0.0, np.zeros(1, np.float32), np.zeros(0, np.float64))
        )
        self._busy = threading.Lock()  # the fallback tracer's buffers serve one call at a time
        self._pool: ThreadPoolExecutor | None = None
        self._poses: OrderedDict[bytes, _Pose] = OrderedDict()
        self.traced = 0
        """Segments handed to the tracer so far."""
        self.culled = 0
        """... of which proven blocked by a sample, never traced."""

    @property
    def embreex_scene(self) -> Any:
        """The embreex scene of the mesh in the scene frame (world minus ``origin``, float32);
        None for an empty mesh."""
        return self._scene

    @property
    def kernel(self) -> str:
        """Which tracer answers: "direct" (compiled loop over Embree's C API) or "embreex"."""
        return "direct" if self._direct is not None else "embreex"

    # ------------------------------------------------------------------ public
    def visible(self, points: np.ndarray, uav: np.ndarray) -> np.ndarray:
        """(n,) bool: True where the segment from ``points`` (n, 3) [m] to ``uav`` (3,) is clear."""
        p = np.asarray(points, dtype=np.float64)
        n = len(p) if p.ndim == 2 else 0
        if n == 0 or p.shape[1] != 3 or self._direct is None:
            return self._visible_checked(p, uav)
        pose = self._pose(uav)
        # lean path for small batches (one user's samples): two reductions validate the input
        if not (math.isfinite(p.sum()) and p[:, 2].min() >= 0.0):
            return self._visible_checked(p, uav)
        if pose.inside:
            return np.zeros(n, dtype=bool)
        return self._clear(p, pose.xyz)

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
        p, q = check_segments(points, uavs)
        if self._scene is None or len(p) == 0:
            return np.ones(len(p), dtype=bool)
        out = self._clear(p, q)
        if q[:, 2].min() > self._roof_m:  # above every roof: no UAV is inside a building
            return out
        # runs of rows with the same UAV (callers list each UAV's segments together)
        starts = np.flatnonzero(np.r_[True, np.any(q[1:] != q[:-1], axis=1)])
        ends = np.r_[starts[1:], len(q)]
        inside: dict[bytes, bool] = {}
        for a, b in zip(starts.tolist(), ends.tolist()):
            key = q[a].tobytes()
            flag = inside.get(key)
            if flag is None:
                flag = inside[key] = self.uav_inside(q[a])
            if flag:
                out[a:b] = False
        return out

    def visible_segments_unchecked(self, points: np.ndarray, uavs: np.ndarray) -> np.ndarray:
        """:meth:`visible_segments` without the input checks and the UAV-inside test, for callers
        that guarantee both (finite (n, 3) float64 rows, z >= 0, every UAV outside buildings: the
        planning world keeps UAVs above the roofs). Bad input here is undefined, not an error."""
        if self._scene is None or len(points) == 0:
            return np.ones(len(points), dtype=bool)
        return self._clear(points, uavs)

    def uav_inside(self, uav: np.ndarray) -> bool:
        """Whether ``uav`` (3,) [m] is inside a building (closed prism): the first face straight
        above it faces up. Cached per pose."""
        return self._pose(uav).inside

    def _pose(self, uav: npt.ArrayLike) -> _Pose:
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
            pose = _Pose(c, inside)
            self._poses[key] = pose
            if len(self._poses) > 256:
                self._poses.popitem(last=False)
        return pose

    def _visible_checked(self, points: np.ndarray, uav: npt.ArrayLike) -> np.ndarray:
        p = check_points(points)
        pose = self._pose(uav)
        if self._scene is None or len(p) == 0:
            return np.ones(len(p), dtype=bool)
        if pose.inside:
            return np.zeros(len(p), dtype=bool)
        return self._clear(p, pose.xyz)

    def close(self) -> None:
        """Stop the engine's threads (safe to call twice); the engine still answers afterwards."""
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def __enter__(self) -> EmbreeLos:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ internals
    def _clear(self, points: np.ndarray, targets: np.ndarray) -> np.ndarray:
        """(n,) clear flags for segments points (n, 3) -> targets (n, 3) or (3,)."""
        out = np.empty(len(points), dtype=bool)
        if self._direct is not None:
            self._trace_direct(points, targets.reshape(-1, 3), out)
        else:
            self._trace_fallback(points, np.broadcast_to(targets, points.shape), out)
        return out

    def _trace_fallback(self, points: np.ndarray, targets: np.ndarray, out: np.ndarray) -> None:
        # a concurrent call (another thread) traces with its own buffers
        if not self._busy.acquire(blocking=False):
            culled = EmbreexTracer(self._scene, self.origin, self.eps_m, self._grid).trace(points, targets, out)
        else:
            try:
                culled = self._tracer.trace(points, targets, out)
            finally:
                self._busy.release()
        self.culled += culled
        self.traced += len(points)

    def _trace_direct(self, points: np.ndarray, targets: np.ndarray, out: np.ndarray) -> None:
        """Trace with the compiled kernel (``targets`` (n, 3), or (1, 3) for one UAV): in this
        thread, or shared with the pool's threads piece by piece (each thread takes the next
        ``SPLIT_CHUNK`` rays until none are left)."""
        direct = self._direct
        assert direct is not None
        kernel, fn, scene = direct.kernel, direct.occluded1, direct.scene
        origin, eps, grid = self.origin, self.eps_m, self._grid_args
        n = len(points)
        if self.threads == 1 or n < SPLIT_MIN_RAYS:
            self.culled += kernel(fn, scene, points, targets, origin, eps, *grid, out)
            self.traced += n
            return
        if self._pool is None:
            self._pool = ThreadPoolExecutor(self.threads - 1, thread_name_prefix="twin-los")
        chunk = max(SPLIT_CHUNK, -(-n // (64 * self.threads)))
        counter = itertools.count()  # next() is atomic under the GIL

        one = len(targets) == 1

        def work() -> int:
            culled = 0
            while (a := next(counter) * chunk) < n:
                b = min(a + chunk, n)
                culled += kernel(fn, scene, points[a:b], targets if one else targets[a:b], origin, eps, *grid,
                                 out[a:b])
            return culled

        futures = [self._pool.submit(work) for _ in range(self.threads - 1)]
        culled = work()
        for f in futures:
            culled += f.result()
        self.culled += culled
        self.traced += n


