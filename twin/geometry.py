"""Small geometry shared across the layers: weighted k-means (Lloyd) in the plane."""

from __future__ import annotations

import numpy as np

URLLC_WEIGHT = 2.0
"""A URLLC user's weight in the demand clusters (an eMBB user's is 1): the k-means planner's and
the env's ``observe_cluster`` / ``cluster`` action's."""


def kmeans_pp(points: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """(k, 2) k-means++ seeds among ``points`` (n, 2) [m], n >= 1: the first uniformly, each next
    one with probability proportional to its squared distance to the seeds so far."""
    n = len(points)
    cen = np.empty((k, 2))
    cen[0] = points[rng.integers(n)]
    d2 = ((points - cen[0]) ** 2).sum(1)
    for j in range(1, k):
        p = d2 / d2.sum() if d2.sum() > 0 else np.full(n, 1.0 / n)
        cen[j] = points[rng.choice(n, p=p)]
        d2 = np.minimum(d2, ((points - cen[j]) ** 2).sum(1))
    return cen


def kmeans(points: np.ndarray, weights: np.ndarray | None, init: np.ndarray, iters: int = 10,
           early_stop: bool = True) -> np.ndarray:
    """Weighted Lloyd iterations from ``init`` (k, 2); returns (k, 2) centroids [m].

    Cluster i starts at init[i] (no matching needed, no randomness); each point (n, 2) carries a
    weight (None: 1 each); an empty cluster keeps its previous centroid. Runs ``iters``
    iterations; with ``early_stop``, stops (keeping the current centroids) at the first one that
    would move none of them beyond ``np.allclose``.
    """
    c = np.asarray(init, dtype=np.float64).copy()
    if len(points) == 0:
        return c
    w = np.ones(len(points)) if weights is None else weights
    for _ in range(iters):
        d = ((points[:, None, :] - c[None, :, :]) ** 2).sum(-1)
        label = d.argmin(1)
        wsum = np.bincount(label, weights=w, minlength=len(c))
        sx = np.bincount(label, weights=w * points[:, 0], minlength=len(c))
        sy = np.bincount(label, weights=w * points[:, 1], minlength=len(c))
        ok = wsum > 0
        new = c.copy()
        new[ok] = np.column_stack([sx[ok], sy[ok]]) / wsum[ok, None]
        if early_stop and np.allclose(new, c):
            break
        c = new
    return c
