"""SUMO demand from the seed: trips through eclipse-sumo's randomTrips.py (pedestrians optionally
routed in-process, :mod:`twin.traffic.walks`)."""

from __future__ import annotations

import os
from pathlib import Path

from twin.config import DemandConfig, resolve_path
from twin.errors import TwinError, shown
from twin.sumo_tools import run_tool

MAX_DEMAND_BYTES = 2 * 1024**3  # the route and additional files together, as on disk


def demand_files(cfg: DemandConfig, source_dir: str) -> tuple[list[Path], list[Path]]:
    """The route and additional files of a ``source = 'files'`` demand, checked to exist and to be
    regular files of at most MAX_DEMAND_BYTES together (SUMO reads them whole, in this process)."""
    out, total = [], 0
    for group in (cfg.files, cfg.additional):
        paths = [resolve_path(ref, source_dir) for ref in group]
        for ref, p in zip(group, paths):
            if not p.is_file():
                raise TwinError(f"demand file {shown(ref)} ({p}) does not exist or is not a file; fix the path in "
                                "the scenario's [demand]")
            total += p.stat().st_size
        out.append(paths)
    if total > MAX_DEMAND_BYTES:
        raise TwinError(f"demand.files and demand.additional hold {total / 1024**2:.0f} MiB, over the "
                        f"{MAX_DEMAND_BYTES // 1024**2} MiB a scenario's demand may have; cut the demand to the "
                        "city and the recorded window")
    return out[0], out[1]


def _threads() -> list[str]:
    """duarouter's routing threads: one per core (the same routes for any count: measured)."""
    n = os.cpu_count() or 1
    return ["--threads", str(n)] if n > 1 else []


def make_demand(net: Path, out_dir: Path, cfg: DemandConfig, seed: int) -> list[Path]:
    """Write the route files for the configured random demand; returns their paths (pedestrians first)."""
    end = cfg.begin_s + cfg.warmup_s + cfg.duration_s
    files = []
    if cfg.pedestrians:
        ped = out_dir / "pedestrians.rou.xml"
        if cfg.pedestrian_router == "twin":
            from twin.traffic.walks import write_walks

            write_walks(net, ped, begin_s=cfg.begin_s, end_s=end, period_s=cfg.pedestrian_period_s,
                        min_m=cfg.min_trip_m, seed=seed)
        else:
            ped_trips = out_dir / "pedestrians.trips.xml"
            run_tool("randomTrips.py", [
                "-n", str(net), "-o", str(ped_trips), "-r", str(ped), "--pedestrians", "-b", f"{cfg.begin_s}",
                "-e", f"{end}", "-p", f"{cfg.pedestrian_period_s}", "--min-distance", f"{cfg.min_trip_m}",
                "--seed", str(seed), "--prefix", "p", "--validate", *_threads(),
            ], python_tool=True, cwd=out_dir)
            ped_trips.unlink(missing_ok=True)
        files.append(ped)
    if cfg.vehicles:
        veh = out_dir / "vehicles.rou.xml"
        trips = out_dir / "vehicles.trips.xml"
        run_tool("randomTrips.py", [
            "-n", str(net), "-o", str(trips), "-r", str(veh), "-b", f"{cfg.begin_s}", "-e", f"{end}",
            "-p", f"{cfg.vehicle_period_s}", "--min-distance", f"{cfg.min_trip_m}",
            "--seed", str(seed + 1), "--prefix", "v", "--validate", "--fringe-factor", "5",
            "--trip-attributes", 'departLane="best" departSpeed="max"', *_threads(),
        ], python_tool=True, cwd=out_dir)
        trips.unlink(missing_ok=True)
        files.append(veh)
    return files
