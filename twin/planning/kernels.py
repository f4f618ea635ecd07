"""Compiled loops for the planning world's per-step geometry (numba, cached on disk).

A handful of UAVs per call: numpy's per-call overhead dominated these (a leg check was ~120 us
of numpy calls for ~5 x 100 raster lookups); the loops below do the same arithmetic in order,
so the answers are the same as the numpy forms they replace (tested against them).
"""

from __future__ import annotations

import math

import numpy as np

from twin.jit import compiled


@compiled
def _cell(v: float, v0: float, res: float, n: int) -> int:
    i = int((v - v0) // res)
    return 0 if i < 0 else (n - 1 if i > n - 1 else i)


@compiled
def roof_heights(h: np.ndarray, x0: float, y0: float, res: float, xy: np.ndarray) -> np.ndarray:
    """(n,) raster value under each point xy (n, 2), points outside clamped to the edge cells."""
    nx, ny = h.shape
    out = np.empty(xy.shape[0])
    for r in range(xy.shape[0]):
        out[r] = h[_cell(xy[r, 0], x0, res, nx), _cell(xy[r, 1], y0, res, ny)]
    return out


TILE = 16
"""Raster cells per side of a tile of :func:`tile_max`'s coarse raster (32 m at the default 2 m)."""
CHUNK = 32
"""Samples of a leg that :func:`legs_clear` bounds at once by the tiles under them."""


@compiled
def tile_max(h: np.ndarray) -> np.ndarray:
    """The coarse raster of ``h``: the largest value in each ``TILE`` x ``TILE`` block of cells."""
    nx, ny = h.shape
    out = np.zeros(((nx + TILE - 1) // TILE, (ny + TILE - 1) // TILE))
    for i in range(nx):
        for j in range(ny):
            v = h[i, j]
            if v > out[i // TILE, j // TILE]:
                out[i // TILE, j // TILE] = v
    return out


@compiled
def _tiles_over(top: np.ndarray, nx: int, ny: int, ia: int, ib: int, ja: int, jb: int) -> float:
    """The largest of ``top`` over the tiles under the box of cells [ia, ib] x [ja, jb] (either
    order), the box one cell wider on each side: a bound that no rounding of a point between the
    box's corners can leave."""
    t = 0.0
    for ti in range(max(min(ia, ib) - 1, 0) // TILE, min(max(ia, ib) + 1, nx - 1) // TILE + 1):
        for tj in range(max(min(ja, jb) - 1, 0) // TILE, min(max(ja, jb) + 1, ny - 1) // TILE + 1):
            if top[ti, tj] > t:
                t = top[ti, tj]
    return t


@compiled
def _frac(s: int, k: int, step: float) -> float:
    """Sample s's place in [0, 1] of k evenly spaced samples, as np.linspace: the end exact."""
    return 1.0 if s == k - 1 and k > 1 else s * step


@compiled
def _run_top(top: np.ndarray, nx: int, ny: int, x0: float, y0: float, res: float, ax: float, ay: float, bx: float,
             by: float, f0: float, f1: float) -> float:
    """:func:`_tiles_over` for the run of samples from fraction f0 to f1 of the leg (ax, ay) -> (bx, by)."""
    return _tiles_over(top, nx, ny, _cell(ax * (1.0 - f0) + bx * f0, x0, res, nx),
                       _cell(ax * (1.0 - f1) + bx * f1, x0, res, nx), _cell(ay * (1.0 - f0) + by * f0, y0, res, ny),
                       _cell(ay * (1.0 - f1) + by * f1, y0, res, ny))


@compiled
def legs_clear(h: np.ndarray, top: np.ndarray, x0: float, y0: float, res: float, a: np.ndarray, b: np.ndarray,
               k: int) -> np.ndarray:
    """(m,) bool: at every one of ``k`` evenly spaced points from a[i] to b[i] ((m, 3) [m]), the
    point is above the raster value under it (the point a (1 - f) + b f, f = linspace(0, 1, k)).

    ``top`` is :func:`tile_max` of ``h``. The samples go in runs of ``CHUNK``; a run whose lower
    end is above every tile under the box of its cells (one cell wider on each side, so that no
    rounding of a sample can leave it) passes without a lookup per sample. The answer is the
    sample-by-sample one: a run is skipped only where each of its samples would pass."""
    nx, ny = h.shape
    m = a.shape[0]
    out = np.ones(m, dtype=np.bool_)
    step = 1.0 / (k - 1) if k > 1 else 0.0
    for i in range(m):
        s0 = 0
        while s0 < k and out[i]:
            s1 = min(s0 + CHUNK, k)  # the run s0 .. s1 - 1
            f0, f1 = _frac(s0, k, step), _frac(s1 - 1, k, step)
            za = a[i, 2] * (1.0 - f0) + b[i, 2] * f0
            zb = a[i, 2] * (1.0 - f1) + b[i, 2] * f1
            if _run_top(top, nx, ny, x0, y0, res, a[i, 0], a[i, 1], b[i, 0], b[i, 1], f0, f1) + 1e-6 < min(za, zb):
                s0 = s1
                continue
            for s in range(s0, s1):
                f = _frac(s, k, step)
                g = 1.0 - f
                x = a[i, 0] * g + b[i, 0] * f
                y = a[i, 1] * g + b[i, 1] * f
                z = a[i, 2] * g + b[i, 2] * f
                if not h[_cell(x, x0, res, nx), _cell(y, y0, res, ny)] < z:
                    out[i] = False
                    break
            s0 = s1
    return out


@compiled
def _push_up(h: np.ndarray, x0: float, y0: float, res: float, x: float, y: float, z: float, clearance: float) -> float:
    """z raised to at least roof + clearance where (x, y) is over a building."""
    nx, ny = h.shape
    roof = h[_cell(x, x0, res, nx), _cell(y, y0, res, ny)]
    return max(z, roof + clearance) if roof > 0 else z


@compiled
def path_roof(h: np.ndarray, top: np.ndarray, x0: float, y0: float, res: float, ax: float, ay: float, bx: float,
              by: float) -> float:
    """The highest raster value under the horizontal segment (ax, ay) -> (bx, by), sampled once per
    cell (k = ceil(length / res) + 1 evenly spaced points, both ends included). ``top`` is
    :func:`tile_max` of ``h``: a run of ``CHUNK`` samples whose tiles are no higher than the
    highest value found so far is skipped (it cannot raise it)."""
    nx, ny = h.shape
    k = int(math.ceil(math.sqrt((bx - ax) ** 2 + (by - ay) ** 2) / res)) + 1
    step = 1.0 / (k - 1) if k > 1 else 0.0
    best = 0.0
    for s0 in range(0, k, CHUNK):
        s1 = min(s0 + CHUNK, k)
        if _run_top(top, nx, ny, x0, y0, res, ax, ay, bx, by, _frac(s0, k, step), _frac(s1 - 1, k, step)) <= best:
            continue
        for s in range(s0, s1):
            f = _frac(s, k, step)
            v = h[_cell(ax * (1.0 - f) + bx * f, x0, res, nx), _cell(ay * (1.0 - f) + by * f, y0, res, ny)]
            if v > best:
                best = v
    return best


@compiled
def fly(pos: np.ndarray, actions: np.ndarray, reach: float, lo: np.ndarray, hi: np.ndarray, clearance: float,
        h: np.ndarray, top: np.ndarray, x0: float, y0: float,
        res: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One decision step of every UAV (``UavWorld.move``'s rules).

    Returns (new poses (m, 3), refused (m,) bool, detoured (m,) bool, path length flown (m,) [m]).

    actions (m, 3): NaN -> 0, clipped to [-1, 1], times ``reach``, the vector shortened to
    ``reach``; the target clipped to the box [lo, hi] and pushed up over roofs. A straight leg
    that stays above the roofs (sampled at k points, k from the longest moved leg) is flown as
    it is. Otherwise the UAV flies what is safe, "climb (or descend), then move": it changes
    altitude at its x, y to the cruise height z_c = max(target z, highest roof under the
    horizontal leg + clearance), then flies horizontally towards the target with what is left of
    ``reach`` (detoured). Only when z_c is above hi[2] (a roof too tall on the way) is the
    horizontal move refused: the UAV then only changes altitude (clipped, pushed up) at its x, y.
    ``top`` is :func:`tile_max` of the roof raster ``h``."""
    m = pos.shape[0]
    target = np.empty((m, 3))
    refused = np.zeros(m, dtype=np.bool_)
    detour = np.zeros(m, dtype=np.bool_)
    flown = np.zeros(m)
    moved = np.zeros(m, dtype=np.bool_)
    longest = 0.0
    for i in range(m):
        d = np.empty(3)
        for c in range(3):
            v = actions[i, c]
            v = 0.0 if v != v else (-1.0 if v < -1.0 else (1.0 if v > 1.0 else v))
            d[c] = v * reach
        norm = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
        f = min(1.0, reach / max(norm, 1e-12))
        for c in range(3):
            t = pos[i, c] + d[c] * f
            target[i, c] = min(max(t, lo[c]), hi[c])
        target[i, 2] = _push_up(h, x0, y0, res, target[i, 0], target[i, 1], target[i, 2], clearance)
        if target[i, 2] > hi[2]:
            detour[i] = True
        elif target[i, 0] != pos[i, 0] or target[i, 1] != pos[i, 1]:
            moved[i] = True
            longest = max(longest, math.sqrt((target[i, 0] - pos[i, 0]) ** 2 + (target[i, 1] - pos[i, 1]) ** 2))
    if moved.any():
        k = int(math.ceil(longest / res)) + 1
        clear = legs_clear(h, top, x0, y0, res, pos[moved], target[moved], k)
        j = 0
        for i in range(m):
            if moved[i]:
                if not clear[j]:
                    detour[i] = True
                j += 1
    for i in range(m):
        if not detour[i]:
            flown[i] = math.sqrt((target[i, 0] - pos[i, 0]) ** 2 + (target[i, 1] - pos[i, 1]) ** 2
                                 + (target[i, 2] - pos[i, 2]) ** 2)
            continue
        tx, ty = target[i, 0], target[i, 1]
        zc = max(min(target[i, 2], hi[2]), path_roof(h, top, x0, y0, res, pos[i, 0], pos[i, 1], tx, ty) + clearance)
        zc = max(zc, lo[2])
        if zc > hi[2]:  # refused: altitude only, where it is
            refused[i] = True
            detour[i] = False
            z = min(max(target[i, 2], lo[2]), hi[2])
            target[i, 0], target[i, 1] = pos[i, 0], pos[i, 1]
            target[i, 2] = _push_up(h, x0, y0, res, pos[i, 0], pos[i, 1], z, clearance)
            flown[i] = abs(target[i, 2] - pos[i, 2])
            continue
        vertical = abs(zc - pos[i, 2])
        left = max(0.0, reach - vertical)
        dx, dy = tx - pos[i, 0], ty - pos[i, 1]
        dist = math.sqrt(dx * dx + dy * dy)
        go = min(dist, left)
        g = go / dist if dist > 0 else 0.0
        target[i, 0] = pos[i, 0] + dx * g
        target[i, 1] = pos[i, 1] + dy * g
        target[i, 2] = zc
        flown[i] = vertical + go
    return target, refused, detour, flown


@compiled
def pairs_in_range(poses: np.ndarray, points: np.ndarray, r2: float) -> tuple[np.ndarray, np.ndarray]:
    """(pose index, point index) int64 arrays of every pair of ``poses`` (c, 3) and ``points``
    (n, 3) [m] at most sqrt(r2) apart (float64 differences, pose-major order)."""
    c, n = poses.shape[0], points.shape[0]
    count = 0
    for i in range(c):
        x, y, z = poses[i, 0], poses[i, 1], poses[i, 2]
        for j in range(n):
            dx, dy, dz = points[j, 0] - x, points[j, 1] - y, points[j, 2] - z
            if dx * dx + dy * dy + dz * dz <= r2:
                count += 1
    ci = np.empty(count, dtype=np.int64)
    pj = np.empty(count, dtype=np.int64)
    k = 0
    for i in range(c):
        x, y, z = poses[i, 0], poses[i, 1], poses[i, 2]
        for j in range(n):
            dx, dy, dz = points[j, 0] - x, points[j, 1] - y, points[j, 2] - z
            if dx * dx + dy * dy + dz * dz <= r2:
                ci[k] = i
                pj[k] = j
                k += 1
    return ci, pj
