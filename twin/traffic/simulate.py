"""Run the demand once through libsumo and keep every user's trajectory."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from twin.config import MAX_SAMPLES, DemandConfig, UsersConfig
from twin.errors import TwinError
from twin.traffic.store import TrajectoryStore
from twin.traffic.sumo import SumoRun, velocity
from twin.traffic.users import assign_classes


def record_traffic(net: Path, routes: list[Path], demand: DemandConfig, users: UsersConfig, seed: int,
                   *, additional: list[Path] | None = None, log_file: Path | None = None,
                   progress: Callable[[float], None] | None = None) -> tuple[TrajectoryStore, np.ndarray]:
    """Simulate warm-up plus duration; record the duration. Returns the store and the class shortfall."""
    times, keys, rows = record_samples(net, routes, demand, seed, additional=additional, log_file=log_file,
                                       progress=progress)
    return store_from_samples(times, keys, rows, users, demand.step_s, seed)


Rows = list[tuple[np.ndarray, np.ndarray]]  # per step: user columns (n,), (n, 4) x, y, speed, angle_deg


def record_samples(net: Path, routes: list[Path], demand: DemandConfig, seed: int, *,
                   additional: list[Path] | None = None, log_file: Path | None = None,
                   progress: Callable[[float], None] | None = None) -> tuple[list[float], list, Rows]:
    """The recorded steps' times [s], the users' (kind, SUMO id) keys by column, and each step's rows."""
    index: dict[tuple[int, str], int] = {}
    rows: Rows = []
    times: list[float] = []
    held = [0]  # samples recorded so far

    def on_step(t: float, domains: list) -> None:
        # an object between teleport ends has no position (SUMO's INVALID_DOUBLE_VALUE, -2^30): absent
        domains = [(kind, ids, vals) if (keep := np.abs(vals[:, 0]) < 1e9).all()
                   else (kind, [oid for oid, ok in zip(ids, keep) if ok], vals[keep]) for kind, ids, vals in domains]
        cols = [np.fromiter((index.setdefault((kind, oid), len(index)) for oid in ids), np.int64, len(ids))
                for kind, ids, _ in domains]
        rows.append((np.concatenate(cols), np.vstack([vals for _, _, vals in domains])))
        times.append(t)
        held[0] += len(rows[-1][0])
        if held[0] > MAX_SAMPLES:
            raise TwinError(f"the recording holds more than {MAX_SAMPLES} user samples (~80 B each) after "
                            f"{len(times)} steps; record a shorter demand.duration_s or raise the demand periods")

    begin = demand.begin_s
    end = begin + demand.warmup_s + demand.duration_s + demand.step_s  # one extra step: duration is the span
    with SumoRun(net, routes, step_s=demand.step_s, seed=seed, end_s=end, begin_s=begin,
                 additional=additional, log_file=log_file, pedestrian_model=demand.pedestrian_model) as sim:
        sim.run(begin + demand.warmup_s + demand.step_s / 2, on_step, progress)
    return times, list(index), rows


def store_from_samples(times: list[float], keys: list, rows: Rows, users: UsersConfig, step_s: float,
                       seed: int) -> tuple[TrajectoryStore, np.ndarray]:
    """The store (times from 0) and the class shortfall (T, 2) from :func:`record_samples`' output."""
    T, U = len(times), len(keys)
    if U == 0:
        raise TwinError("SUMO produced no users in the recorded window; raise the demand rates or duration")
    ids = np.array([oid for _, oid in keys], dtype=str)
    kind = np.array([kd for kd, _ in keys], dtype=np.int8)
    step = np.repeat(np.arange(T), [len(cols) for cols, _ in rows])
    user = np.concatenate([cols for cols, _ in rows])
    xy = np.concatenate([vals[:, :2] for _, vals in rows]).astype(np.float32)
    parts = [velocity(vals[:, 2], vals[:, 3]) for _, vals in rows]  # per step, as recorded
    vel = np.concatenate([np.stack([vx, vy], axis=1) for vx, vy, _ in parts]).astype(np.float32)
    heading = np.concatenate([h for _, _, h in parts]).astype(np.float32)
    t0 = times[0]
    store = TrajectoryStore.from_samples(np.asarray(times) - t0, ids, kind, np.full(U, -1, np.int8),
                                         step, user, xy, vel, heading)
    user_class, shortfall = assign_classes(store, users, step_s, np.random.default_rng(seed))
    return store.with_classes(user_class), shortfall
