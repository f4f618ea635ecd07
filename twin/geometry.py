"""Small geometry shared across the layers: weighted k-means (Lloyd) in the plane."""

from __future__ import annotations

import numpy as np

from twin.jit import compiled

URLLC_WEIGHT = 2.0
"""A URLLC user's weight in the demand clusters (an eMBB user's is 1): the k-means planner's and
the env's cluster block's (:func:`twin.planning.observations.cluster`)."""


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
    w = np.ones(len(points)) if weights is None else np.asarray(weights, dtype=np.float64)
    return _lloyd(np.ascontiguousarray(points, dtype=np.float64), np.ascontiguousarray(w), c, int(iters),
                  bool(early_stop))


@compiled
def _lloyd(points: np.ndarray, w: np.ndarray, c: np.ndarray, iters: int, early_stop: bool) -> np.ndarray:
    """``kmeans``'s iterations as one compiled loop (the same sums in the same order)."""
    n, k = points.shape[0], c.shape[0]
    label = np.empty(n, dtype=np.int64)
    for _ in range(iters):
        for i in range(n):
            best, arg = np.inf, 0
            for j in range(k):
                dx, dy = points[i, 0] - c[j, 0], points[i, 1] - c[j, 1]
                d = dx * dx + dy * dy
                if d < best:
                    best, arg = d, j
            label[i] = arg
        wsum = np.zeros(k)
        sx = np.zeros(k)
        sy = np.zeros(k)
        for i in range(n):
            j = label[i]
            wsum[j] += w[i]
            sx[j] += w[i] * points[i, 0]
            sy[j] += w[i] * points[i, 1]
        new = c.copy()
        for j in range(k):
            if wsum[j] > 0:
                new[j, 0], new[j, 1] = sx[j] / wsum[j], sy[j] / wsum[j]
        if early_stop:
            close = True
            for j in range(k):
                for a in range(2):
                    if abs(new[j, a] - c[j, a]) > 1e-8 + 1e-5 * abs(c[j, a]):
                        close = False
            if close:
                break
        c = new
    return c


def nearest_k(d2: np.ndarray, k: int) -> np.ndarray:
    """(m, k) column indices of the k smallest entries of each row of ``d2`` (m, n), ascending,
    ties in column order: ``np.argsort(d2, axis=1, kind="stable")[:, :k]``, found by a partition
    (linear in n) and a sort of the k (and any tied with the k-th) only."""
    n = d2.shape[1]
    if k >= n:
        return np.argsort(d2, axis=1, kind="stable")
    part = np.argpartition(d2, k - 1, axis=1)[:, :k]
    cut = d2[np.arange(len(d2))[:, None], part].max(1)
    out = np.empty((len(d2), k), dtype=np.int64)
    for i, (row, c) in enumerate(zip(d2, cut)):
        cand = np.flatnonzero(row <= c)
        out[i] = cand[np.argsort(row[cand], kind="stable")][:k]
    return out
