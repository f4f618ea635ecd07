"""Line of sight between ground points and UAVs: the contract every engine keeps.

A query asks whether the straight segment from a point (a user, a coverage sample) to a UAV is
clear of buildings. Every engine (:class:`twin.radio.embree.EmbreeLos`: triangle mesh, float32
Embree occlusion rays, threaded; :class:`twin.radio.shadows.ShadowLos`: exact, prism buildings,
ground shadows as polygons; :func:`twin.radio.engines.make_los` picks one by name) answers the
same questions, the methods of :class:`LosEngine`:

- ``visible(points (n, 3) [m], uav (3,) [m]) -> (n,) bool``, True where the segment is clear;
- ``visible_pairs(points (n, 3), uavs (m, 3)) -> (n, m) bool``, every point to every UAV;
- ``visible_segments(points (n, 3), uavs (n, 3)) -> (n,) bool``, row i to its own UAV;
- ``visible_segments_unchecked``: the same for input the caller guarantees (finite, z >= 0,
  every UAV outside buildings), without the checks;
- ``uav_inside(uav (3,)) -> bool``; ``close()`` (safe twice; the engine still answers after),
  and the engine is a context manager.

Stated answers for awkward input (the same in every engine, tested in tests/radio/test_los.py
once per engine):

- NaN or inf anywhere, a wrong shape, or any point / UAV below ground (z < 0): ``TwinError``.
- A point inside a building: not visible (the segment leaves the building through a wall/roof).
- A UAV inside a building (closed prism, roof included): nothing is visible from it.
- A zero-length segment (point == UAV, UAV outside buildings): visible.
- An empty city: everything is visible.
- Segments passing within ``EPS_M`` of a building surface may go either way (float32 rounding).

This module holds the contract and the input checks only; it imports no engine.
"""

from __future__ import annotations

import math
from typing import Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt

from twin.errors import TwinError

EPS_M = 1e-3
"""A segment is tested up to EPS_M [m] from the point: a point on a wall is clear."""


@runtime_checkable
class LosEngine(Protocol):
    """What every LoS engine offers (the answers stated in the module docstring)."""

    def visible(self, points: np.ndarray, uav: np.ndarray) -> np.ndarray:
        """(n,) bool: True where the segment from ``points[i]`` (n, 3) [m] to ``uav`` (3,) is clear."""
        ...

    def visible_pairs(self, points: np.ndarray, uavs: np.ndarray) -> np.ndarray:
        """(n, m) bool: True where the segment from ``points[i]`` (n, 3) to ``uavs[j]`` (m, 3) is clear."""
        ...

    def visible_segments(self, points: np.ndarray, uavs: np.ndarray) -> np.ndarray:
        """(n,) bool: True where the segment from ``points[i]`` to ``uavs[i]`` (both (n, 3) [m]) is clear."""
        ...

    def visible_segments_unchecked(self, points: np.ndarray, uavs: np.ndarray) -> np.ndarray:
        """:meth:`visible_segments` for input the caller guarantees: finite (n, 3) float64 rows,
        z >= 0, every UAV outside buildings. Bad input here is undefined, not an error."""
        ...

    def uav_inside(self, uav: np.ndarray) -> bool:
        """Whether ``uav`` (3,) [m] is inside a building (closed prism, roof included)."""
        ...

    def close(self) -> None:
        """Release what the engine holds (threads); safe twice, and the engine still answers."""
        ...

    def __enter__(self) -> LosEngine: ...

    def __exit__(self, *exc: object) -> None: ...


def check_points(points: npt.ArrayLike, what: str = "points") -> np.ndarray:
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


def check_uav(uav: npt.ArrayLike) -> np.ndarray:
    """``uav`` as a (3,) float64 position [m]; TwinError for a bad shape, NaN/inf or z < 0."""
    a = np.asarray(uav, dtype=np.float64)
    if a.shape != (3,):
        raise TwinError(f"a UAV position must have shape (3,) [m], got {a.shape}; pass x, y, z")
    if not (math.isfinite(a[0]) and math.isfinite(a[1]) and math.isfinite(a[2])):
        raise TwinError(f"UAV position {a.tolist()} is not finite; check the planner's actions")
    if a[2] < 0.0:
        raise TwinError(f"UAV at z = {a[2]:.6g} m is below ground; clamp altitudes to [h_min, h_max]")
    return a


def check_segments(points: npt.ArrayLike, uavs: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """``points`` and ``uavs`` as matching (n, 3) float64 arrays [m], row i to row i; TwinError
    for a bad shape, NaN/inf, z < 0, or rows that do not match."""
    p = check_points(points)
    q = check_points(uavs, "UAV positions")
    if p.shape != q.shape:
        raise TwinError(f"points {p.shape} and uavs {q.shape} must match row for row; pass one UAV row per point")
    return p, q
