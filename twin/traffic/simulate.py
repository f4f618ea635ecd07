"""Run the demand once through libsumo and keep every user's trajectory."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from twin.config import DemandConfig, UsersConfig
from twin.errors import TwinError
from twin.traffic.store import TrajectoryStore
from twin.traffic.sumo import SumoRun, velocity
from twin.traffic.users import assign_classes


def record_traffic(net: Path, routes: list[Path], demand: DemandConfig, users: UsersConfig, seed: int,
                   *, additional: list[Path] | None = None, log_file: Path | None = None,
                   progress: Callable[[float], None] | None = None) -> tuple[TrajectoryStore, np.ndarray]:
    """Simulate warm-up plus duration; record the duration. Returns the store and the class shortfall."""
    index: dict[tuple[int, str], int] = {}
    rows: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # per step: columns, (n, 4) values
    times: list[float] = []

    def on_step(t: float, domains: list) -> None:
        cols = [np.fromiter((index.setdefault((kind, oid), len(index)) for oid in ids), np.int64, len(ids))
                for kind, ids, _ in domains]
        rows.append((np.concatenate(cols), np.vstack([vals for _, _, vals in domains])))
        times.append(t)

    begin = demand.begin_s
    end = begin + demand.warmup_s + demand.duration_s + demand.step_s  # one extra step: duration is the span
    with SumoRun(net, routes, step_s=demand.step_s, seed=seed, end_s=end, begin_s=begin,
                 additional=additional, log_file=log_file) as sim:
        sim.run(begin + demand.warmup_s + demand.step_s / 2, on_step, progress)
    T, U = len(times), len(index)
    if U == 0:
        raise TwinError("SUMO produced no users in the recorded window; raise the demand rates or duration")
    xy = np.full((T, U, 2), np.nan, dtype=np.float32)
    vel = np.full((T, U, 2), np.nan, dtype=np.float32)
    heading = np.full((T, U), np.nan, dtype=np.float32)
    for k, (cols, vals) in enumerate(rows):
        vx, vy, h = velocity(vals[:, 2], vals[:, 3])
        xy[k, cols] = vals[:, :2]
        vel[k, cols, 0], vel[k, cols, 1] = vx, vy
        heading[k, cols] = h
    keys = list(index)
    ids = np.array([oid for _, oid in keys], dtype=str)
    kind = np.array([kd for kd, _ in keys], dtype=np.int8)
    present = ~np.isnan(xy[..., 0])
    user_class, shortfall = assign_classes(present, kind, users, demand.step_s, np.random.default_rng(seed))
    t0 = times[0]
    return TrajectoryStore(np.asarray(times) - t0, ids, kind, user_class, xy, vel, heading), shortfall
