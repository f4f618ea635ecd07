"""Compiled loops for the planning world's per-step geometry (numba, cached on disk).

A handful of UAVs per call: numpy's per-call overhead dominated these (a leg check was ~120 us
of numpy calls for ~5 x 100 raster lookups); the loops below do the same arithmetic in order,
so the answers are the same as the numpy forms they replace (tested against them).
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def _cell(v: float, v0: float, res: float, n: int) -> int:
    i = int((v - v0) // res)
    return 0 if i < 0 else (n - 1 if i > n - 1 else i)


@njit(cache=True, nogil=True)
def roof_heights(h: np.ndarray, x0: float, y0: float, res: float, xy: np.ndarray) -> np.ndarray:
    """(n,) raster value under each point xy (n, 2), points outside clamped to the edge cells."""
    nx, ny = h.shape
    out = np.empty(xy.shape[0])
    for r in range(xy.shape[0]):
        out[r] = h[_cell(xy[r, 0], x0, res, nx), _cell(xy[r, 1], y0, res, ny)]
    return out


@njit(cache=True, nogil=True)
def legs_clear(h: np.ndarray, x0: float, y0: float, res: float, a: np.ndarray, b: np.ndarray, k: int) -> np.ndarray:
    """(m,) bool: at every one of ``k`` evenly spaced points from a[i] to b[i] ((m, 3) [m]), the
    point is above the raster value under it (the point a (1 - f) + b f, f = linspace(0, 1, k))."""
    nx, ny = h.shape
    m = a.shape[0]
    out = np.ones(m, dtype=np.bool_)
    step = 1.0 / (k - 1) if k > 1 else 0.0
    for i in range(m):
        for s in range(k):
            f = 1.0 if s == k - 1 and k > 1 else s * step  # as np.linspace: the end exact
            g = 1.0 - f
            x = a[i, 0] * g + b[i, 0] * f
            y = a[i, 1] * g + b[i, 1] * f
            z = a[i, 2] * g + b[i, 2] * f
            if not h[_cell(x, x0, res, nx), _cell(y, y0, res, ny)] < z:
                out[i] = False
                break
    return out
