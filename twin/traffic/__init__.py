"""Traffic: SUMO demand, the libsumo adapter and the TrajectoryStore."""

from twin.traffic.store import Snapshot, TrajectoryStore

__all__ = ["Snapshot", "TrajectoryStore"]
