"""Verification cases: which users are checked at a decision step, against which UAV.

There is no planner yet, so UAV positions come from the scenario alone: at each decision step
the ``uavs.count`` UAVs hover over a k-means clustering of all users present (k-means++ start
from a Generator seeded by (scenario seed, step), 10 Lloyd iterations) at the middle of the
altitude band, (h_min + h_max) / 2, raised 5 m above any building they would sit in (clipped to
h_max). Each URLLC user is checked against its nearest UAV (horizontal distance), or against
every UAV (``all_uavs``). Runs with different sampling seeds therefore check the same cases.

The fleet leaves almost every URLLC user in a street canyon fully shadowed (exact P_f = 1 for ~95%
of the (user, UAV) pairs of the default scenario), so ``uavs="near"`` gives each user, in
addition, ``NEAR_PER_USER`` UAVs of its own, as a planner serving it would place them: at a
horizontal distance uniform in [0, 150] m in a uniform direction and an altitude uniform in
[h_min, h_max], from a Generator seeded by (scenario seed, step, user column). The benchmark
stratifies the union of both kinds of case by exact P_f.

Decision steps are the store steps k * stride, stride = round(Delta t / dt), k = 0, 1, ...
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import shapely

from twin.coverage.region import Discs, mobility_radius
from twin.errors import TwinError
from twin.geometry import kmeans, kmeans_pp
from twin.traffic.store import URLLC


@dataclass(frozen=True)
class Cases:
    """m (user, UAV) cases at one decision step.

    step: store step index; users: (m,) store columns; ids (m,) str; kind (m,) int8;
    centers (m, 2) [m]; radii (m,) [m]; uavs (m, 3) [m] the UAV checked; uav_index (m,) which
    of the step's fleet UAVs (-1 - j: the user's j-th own UAV, ``uavs="near"``); fleet (u, 3) all UAVs of the step; user_height [m].
    """

    step: int
    users: np.ndarray
    ids: np.ndarray
    kind: np.ndarray
    centers: np.ndarray
    radii: np.ndarray
    uavs: np.ndarray
    uav_index: np.ndarray
    fleet: np.ndarray
    user_height: float

    def __len__(self) -> int:
        return len(self.users)

    def discs(self) -> Discs:
        return Discs(self.centers, self.radii)


def decision_stride(interval_s: float, sample_dt_s: float) -> int:
    """Traffic samples per decision interval: round(Delta t / dt), at least 1 (every consumer of
    the decision grid, the planning env included, takes it from here)."""
    return max(1, int(round(float(interval_s) / float(sample_dt_s))))


def stride(scn: Any) -> int:
    """Store steps per decision interval of a scenario."""
    return decision_stride(scn.config.uavs.decision_interval_s, scn.traffic.dt)


def decision_steps(scn: Any) -> np.ndarray:
    """(k,) the store steps that are decision steps."""
    return np.arange(0, scn.traffic.n_steps, stride(scn))


def store_step(scn: Any, decision_step: int) -> int:
    """The store step of decision step k; TwinError outside the recorded traffic."""
    k = int(decision_step)
    steps = decision_steps(scn)
    if not 0 <= k < len(steps):
        raise TwinError(f"--step {decision_step} is outside the traffic's decision steps 0..{len(steps) - 1}; "
                        "pick one inside")
    return int(steps[k])


def place_uavs(scn: Any, step: int) -> np.ndarray:
    """(count, 3) UAV positions [m] for store step ``step`` (see the module docstring)."""
    cfg = scn.config
    xy = scn.traffic.snapshot(step).xy.astype(np.float64)
    k = cfg.uavs.count
    rng = np.random.default_rng([cfg.seed, 7, step])
    xmin, ymin, xmax, ymax = scn.city.bounds
    if len(xy) == 0:
        cen = rng.uniform([xmin, ymin], [xmax, ymax], size=(k, 2))
    else:
        cen = kmeans(xy, None, kmeans_pp(xy, k, rng), early_stop=False)
    z = 0.5 * (cfg.uavs.altitude_min_m + cfg.uavs.altitude_max_m)
    out = np.column_stack([cen, np.full(k, z)])
    fp = np.asarray(scn.city.footprints, dtype=object)
    if len(fp):
        hit = shapely.contains_xy(fp[None, :], cen[:, 0:1], cen[:, 1:2])  # (k, buildings)
        tall = np.where(hit, np.asarray(scn.city.heights)[None, :], 0.0).max(1)
        out[:, 2] = np.minimum(np.maximum(z, tall + 5.0), max(cfg.uavs.altitude_max_m, tall.max() + 5.0))
    return out


NEAR_PER_USER = 3
NEAR_MAX_M = 150.0


def near_uavs(scn: Any, step: int, users: np.ndarray, centers: np.ndarray) -> np.ndarray:
    """(m, NEAR_PER_USER, 3) UAVs near each user (see the module docstring)."""
    u = scn.config.uavs
    out = np.empty((len(users), NEAR_PER_USER, 3))
    for i, col in enumerate(users):
        g = np.random.default_rng([scn.config.seed, 8, step, int(col)])
        d = NEAR_MAX_M * g.random(NEAR_PER_USER)
        a = 2 * np.pi * g.random(NEAR_PER_USER)
        out[i, :, 0] = centers[i, 0] + d * np.cos(a)
        out[i, :, 1] = centers[i, 1] + d * np.sin(a)
        out[i, :, 2] = g.uniform(u.altitude_min_m, u.altitude_max_m, NEAR_PER_USER)
    return out


def step_cases(scn: Any, step: int, *, users: int | None = None, all_uavs: bool = False,
               uavs: str = "fleet", classes: tuple[int, ...] = (URLLC,)) -> Cases:
    """The cases of store step ``step``: its URLLC users (the first ``users`` in store order)
    against the nearest fleet UAV (every fleet UAV with ``all_uavs``); ``uavs="near"`` checks
    each against its own nearby UAVs instead, ``"both"`` adds those to the fleet cases."""
    if uavs not in ("fleet", "near", "both"):
        raise TwinError(f"--uavs {uavs!r} is not allowed; use fleet, near or both")
    tr, cov = scn.traffic, scn.config.coverage
    snap = tr.snapshot(step)
    sel = np.flatnonzero(np.isin(snap.user_class, classes))
    if users is not None:
        if users <= 0:
            raise TwinError(f"--users {users} is not allowed; give a positive number of users")
        sel = sel[:users]
    cols = snap.index[sel]
    hist, _ = tr.velocity_history(cols, step, cov.history)
    radii = mobility_radius(np.linalg.norm(hist, axis=-1), scn.config.uavs.decision_interval_s, cov.min_radius_m)
    fleet = place_uavs(scn, step)
    centers = snap.xy[sel].astype(np.float64)
    if all_uavs:
        m, u = len(cols), len(fleet)
        rep = np.repeat(np.arange(m), u)
        idx = np.tile(np.arange(u), m)
    else:
        rep = np.arange(len(cols))
        idx = ((centers[:, None, :] - fleet[None, :, :2]) ** 2).sum(-1).argmin(1) if len(cols) else np.zeros(0, int)
    rows, pos, which = rep, fleet[idx], idx.astype(np.int64)
    if uavs != "fleet":
        near = near_uavs(scn, step, cols, centers)
        nrep = np.repeat(np.arange(len(cols)), NEAR_PER_USER)
        nwhich = -1 - np.tile(np.arange(NEAR_PER_USER), len(cols))  # -1, -2, ...: the user's own UAVs
        if uavs == "near":
            rows, pos, which = nrep, near.reshape(-1, 3), nwhich
        else:
            rows, pos = np.concatenate([rows, nrep]), np.concatenate([pos, near.reshape(-1, 3)])
            which = np.concatenate([which, nwhich])
    return Cases(step, cols[rows], snap.ids[sel][rows], snap.kind[sel][rows], centers[rows], radii[rows],
                 pos, which, fleet, scn.config.radio.user_height_m)
