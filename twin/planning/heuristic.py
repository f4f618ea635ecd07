"""Weighted k-means (Lloyd) for the centroid baseline (``twin.planning.baselines.KMeansPlanner``).

Lloyd's iterations run from the UAVs' own x, y so that cluster i stays UAV i's (no matching
needed, and no randomness); each point carries a weight (URLLC users count more).
"""

from __future__ import annotations

import numpy as np

URLLC_WEIGHT = 2.0
"""A URLLC user's weight in the demand clusters (an eMBB user's is 1)."""


def kmeans(points: np.ndarray, weights: np.ndarray, init: np.ndarray, iters: int = 10) -> np.ndarray:
    """Weighted Lloyd iterations from ``init`` (k, 2); returns (k, 2) centroids (an empty cluster
    keeps its previous centroid)."""
    c = np.asarray(init, dtype=np.float64).copy()
    if len(points) == 0:
        return c
    for _ in range(iters):
        d = ((points[:, None, :] - c[None, :, :]) ** 2).sum(-1)
        label = d.argmin(1)
        wsum = np.bincount(label, weights=weights, minlength=len(c))
        sx = np.bincount(label, weights=weights * points[:, 0], minlength=len(c))
        sy = np.bincount(label, weights=weights * points[:, 1], minlength=len(c))
        ok = wsum > 0
        new = c.copy()
        new[ok] = np.column_stack([sx[ok], sy[ok]]) / wsum[ok, None]
        if np.allclose(new, c):
            break
        c = new
    return c
