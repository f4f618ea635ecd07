"""SUMO demand from the seed: pedestrian and vehicle trips through eclipse-sumo's randomTrips.py."""

from __future__ import annotations

from pathlib import Path

from twin.config import DemandConfig
from twin.traffic.tools import run_tool


def make_demand(net: Path, out_dir: Path, cfg: DemandConfig, seed: int) -> list[Path]:
    """Write the route files for the configured demand; returns their paths (pedestrians first)."""
    end = cfg.warmup_s + cfg.duration_s
    files = []
    if cfg.pedestrians:
        ped = out_dir / "pedestrians.rou.xml"
        ped_trips = out_dir / "pedestrians.trips.xml"
        run_tool("randomTrips.py", [
            "-n", str(net), "-o", str(ped_trips), "-r", str(ped), "--pedestrians", "-b", "0", "-e", f"{end}",
            "-p", f"{cfg.pedestrian_period_s}", "--min-distance", f"{cfg.min_trip_m}",
            "--seed", str(seed), "--prefix", "p", "--validate",
        ], python_tool=True, cwd=out_dir)
        ped_trips.unlink(missing_ok=True)
        files.append(ped)
    if cfg.vehicles:
        veh = out_dir / "vehicles.rou.xml"
        trips = out_dir / "vehicles.trips.xml"
        run_tool("randomTrips.py", [
            "-n", str(net), "-o", str(trips), "-r", str(veh), "-b", "0", "-e", f"{end}",
            "-p", f"{cfg.vehicle_period_s}", "--min-distance", f"{cfg.min_trip_m}",
            "--seed", str(seed + 1), "--prefix", "v", "--validate", "--fringe-factor", "5",
            "--trip-attributes", 'departLane="best" departSpeed="max"',
        ], python_tool=True, cwd=out_dir)
        trips.unlink(missing_ok=True)
        files.append(veh)
    return files
