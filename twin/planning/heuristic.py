"""A non-learning baseline: every UAV flies towards the centroid of "its" users (k-means).

At each decision step, Lloyd's k-means (k = number of UAVs) runs on the served users' positions,
seeded with the UAVs' own x, y so that cluster i stays UAV i's (no matching needed, and no
randomness); URLLC users count ``urllc_weight`` times. Each UAV then flies straight at full
speed (at most) towards its centroid, at a fixed altitude ``h_min + altitude_fraction (h_max -
h_min)``. It reads the true user positions from the world (privileged information the learners
only see as density grids): a strong, simple reference, not a deployable policy.
"""

from __future__ import annotations

from typing import Any

import numpy as np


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


class KMeansPlanner:
    """The centroid planner on an env (``UavCoverageEnv``); same ``act`` signature as the learners."""

    name = "kmeans"

    def __init__(self, env: Any, altitude_fraction: float = 0.6, urllc_weight: float = 2.0) -> None:
        self.env = env
        self.altitude_fraction = float(altitude_fraction)
        self.urllc_weight = float(urllc_weight)

    def act(self, obs: np.ndarray, state: np.ndarray, *, noise: float = 0.0,
            rng: np.random.Generator | None = None) -> np.ndarray:
        """(m, 3) actions towards the centroids (``obs``, ``state``, ``noise`` are unused)."""
        w = self.env.world
        users = w.users()
        weights = np.where(users.urllc, self.urllc_weight, 1.0)
        c = kmeans(users.xyz[:, :2], weights, w.pos[:, :2])
        z = w.h_min + self.altitude_fraction * (w.h_max - w.h_min)
        target = np.column_stack([c, np.full(len(c), z)])
        return np.clip((target - w.pos) / (w.v_max * w.dt_s), -1.0, 1.0)

    def update(self, batch: Any) -> dict[str, float]:
        return {}

    def state_dict(self) -> dict[str, Any]:
        return {}

    def load_state_dict(self, d: dict[str, Any]) -> None:
        return None
