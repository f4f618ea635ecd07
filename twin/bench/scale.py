"""`twin bench scale [SIZES] [--json] [--quick]`: what a city costs as it grows.

Each size is a generated grid city (187.5 m blocks, 2 x 2 lots, so about 250 buildings per 230
users) with random demand sized so that about 1.5 x the served users are present after a
300 s warm-up, SUMO's nonInteracting pedestrians routed in-process (docs/TRAFFIC.md), and a fleet of
5 (U / 230)^0.61 UAVs: 230 users / 5 UAVs / 256 buildings (small), 2 300 / 20 / 2 500 (medium),
10 000 / 50 / 10 816 (large). Per size: the build from nothing, the bundle on disk, the store's
resident memory after a pass over every step, and the planning env (PIS coverage, random
actions): step time, PIS rays and LoS time per step, and the step time per (user x UAV) pair.
``per_pair_cost_ratio`` is the largest size's cost per pair over the smallest's: 1 where the
step is linear in pairs.

SIZES: a comma list of small, medium, large or served-user counts (default: all three;
``--quick``: small only). A size whose estimated peak memory exceeds what the machine has
available is refused before anything is built.
"""

from __future__ import annotations

import math
import tempfile
import time
from typing import Any

import numpy as np

from twin.bench.timing import rss_mb
from twin.config import ScenarioConfig, from_dict
from twin.errors import TwinError

NEEDS_SCENARIO = False  # takes the size list, not a scenario
DEFAULT_SCENARIO = None  # every size
SIZES = {"small": 230, "medium": 2300, "large": 10000}
BLOCK_M = 187.5
WARMUP_S, DURATION_S = 300.0, 90.0
QUICK_WARMUP_S, QUICK_DURATION_S = 120.0, 60.0  # --quick: the smallest traffic an episode of the env fits in
EPISODE_STEPS = 3


def size_config(users: int, quick: bool = False) -> ScenarioConfig:
    """The generated scenario for ``users`` served users (``quick``: shorter warm-up and recording)."""
    warmup, duration = (QUICK_WARMUP_S, QUICK_DURATION_S) if quick else (WARMUP_S, DURATION_S)
    blocks = max(3, round(math.sqrt(users * 250 / 230 / 4)))
    side = blocks * BLOCK_M
    present = 1.5 * users
    trip_ped_s = 0.52 * side / 1.3  # mean straight-line trip in a square over walking speed
    trip_veh_s = 0.52 * side / 9.0
    ped_period = min(trip_ped_s, warmup) / (0.75 * present)
    veh_period = min(trip_veh_s, warmup) / (0.25 * present)
    urllc = max(1, round(users * 30 / 230))
    return from_dict({
        "name": f"scale-{users}", "seed": 7,
        "network": {"source": "grid", "width_m": side, "height_m": side, "blocks_x": blocks, "blocks_y": blocks,
                    "lanes": 2},
        "buildings": {"setback_m": 6.0, "lots_x": 2, "lots_y": 2, "lot_gap_m": 10.0, "height_min_m": 20.0,
                      "height_max_m": 80.0},
        "demand": {"warmup_s": warmup, "duration_s": duration, "step_s": 1.0,
                   "pedestrian_period_s": round(ped_period, 4), "vehicle_period_s": round(veh_period, 4),
                   "min_trip_m": 400.0, "pedestrian_model": "nonInteracting", "pedestrian_router": "twin"},
        "users": {"urllc": urllc, "embb": users - urllc},
        "uavs": {"count": max(2, round(5 * (users / 230) ** 0.61))},
    }, origin=f"scale-{users}")


def estimate_peak_mb(users: int, quick: bool = False) -> float:
    """Peak resident memory of building and loading the size for ``users`` served users [MB]:
    SUMO's persons and vehicles (~0.1 MB each alive), the recorded samples (~80 B each while
    recording and storing), the city (~20 kB per building lot, mesh and shapes), and the
    interpreter with its libraries."""
    present = 1.5 * users
    steps = (QUICK_DURATION_S if quick else DURATION_S) + 1
    lots = users * 250 / 230
    return 600.0 + 0.1 * present + 80e-6 * present * steps + 0.02 * lots


def available_mb() -> float:
    """MemAvailable [MB] (Linux); inf where unknown."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    return float("inf")


def parse_sizes(spec: str | None, quick: bool) -> list[int]:
    if not spec:
        return [SIZES["small"]] if quick else list(SIZES.values())
    out = []
    for part in spec.split(","):
        part = part.strip()
        if part in SIZES:
            out.append(SIZES[part])
        elif part.isdigit() and 10 <= int(part) <= 10**8:
            out.append(int(part))
        else:
            raise TwinError(f"bench scale: size {part!r} is neither {', '.join(SIZES)} nor a count of served "
                            "users from 10; give e.g. 'small,medium' or '230,2300'")
    return out


class _TimedLos:
    """The scenario's LoS engine, timing every call that the env makes on it (the same rays)."""

    def __init__(self, los: Any) -> None:
        self._los, self.seconds = los, 0.0

    def __getattr__(self, name: str) -> Any:
        attr = getattr(self._los, name)
        if not callable(attr):
            return attr

        def timed(*args: Any, **kwargs: Any) -> Any:
            t0 = time.perf_counter()
            try:
                return attr(*args, **kwargs)
            finally:
                self.seconds += time.perf_counter() - t0

        return timed


def _measure_env(scn: Any, steps: int, seed: int) -> dict[str, float]:
    from twin.planning import planning_config
    from twin.planning.env import UavCoverageEnv

    timed = _TimedLos(scn.los)
    scn.__dict__["los"] = timed  # the cached engine, wrapped: the env traces through it
    env = UavCoverageEnv(scn, planning_config(episode_steps=EPISODE_STEPS), coverage="pis")
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    env.step({a: np.zeros(3, np.float32) for a in env.agents})  # first call compiles what it needs
    wall = users = rays = 0.0
    timed.seconds = 0.0
    for _ in range(steps):
        if not env.agents:
            env.reset(seed=int(rng.integers(1 << 31)))
        acts = {a: rng.uniform(-1.0, 1.0, 3).astype(np.float32) for a in env.agents}
        t0 = time.perf_counter()
        _, _, _, _, infos = env.step(acts)
        wall += time.perf_counter() - t0
        users += len(env.service.users.index)
        rays += infos[env.possible_agents[0]]["rays"]
    m = len(env.possible_agents)
    return {"uavs": m, "users_per_step": users / steps, "env_step_ms": wall / steps * 1e3,
            "pis_rays_per_step": rays / steps, "los_ms_per_step": timed.seconds / steps * 1e3,
            "cost_per_pair_us": wall / steps / max(users / steps * m, 1.0) * 1e6}


def measure_size(users: int, *, cache: str | None, quick: bool, seed: int) -> dict[str, Any]:
    """One row of the table (builds the size's bundle into ``cache``)."""
    from twin.scenario import Scenario, build_bundle

    cfg = size_config(users, quick)
    t0 = time.perf_counter()
    folder, _ = build_bundle(cfg, cache=cache, force=True)
    build_s = time.perf_counter() - t0
    bundle_mb = sum(p.stat().st_size for p in folder.iterdir() if p.is_file()) / 1e6
    scn = Scenario(cfg, folder)
    rss0 = rss_mb()
    tr = scn.traffic
    for k in range(tr.n_steps):  # touch every step's samples: what a pass over the traffic keeps resident
        tr.snapshot(k)
    store_rss = rss_mb() - rss0
    return {"users": users, "buildings": len(scn.city.footprints), "present_mean": float(tr.present_count.mean()),
            "build_s": build_s, "bundle_mb": bundle_mb, "store_mb": tr.nbytes / 1e6, "store_rss_mb": store_rss,
            **_measure_env(scn, 3 if quick else 9, seed)}


def run(sizes: str | None = None, *, quick: bool = False, seed: int = 0, cache: str | None = None,
        **_: Any) -> dict[str, Any]:
    """The table: one row per size, smallest first."""
    users = sorted(parse_sizes(sizes, quick))
    avail = available_mb()
    for u in users:
        need = estimate_peak_mb(u, quick)
        if need > 0.8 * avail:
            raise TwinError(f"bench scale: {u} users need about {need / 1024:.1f} GB, this machine has "
                            f"{avail / 1024:.1f} GB available; pick a smaller size")
        size_config(u, quick)  # a size the generated grid cannot reach fails here, before any build
    rows = []
    with tempfile.TemporaryDirectory(prefix="twin-scale-") as tmp:
        for u in users:
            rows.append(measure_size(u, cache=cache or tmp, quick=quick, seed=seed))
    costs = [r["cost_per_pair_us"] for r in rows]
    return {"rows": rows, "per_pair_cost_ratio": costs[-1] / costs[0]}
