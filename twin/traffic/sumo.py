"""The one module that owns libsumo. Nothing happens at import; one simulation at a time.

libsumo holds a single simulation per process. Whether one is running is asked of libsumo itself
(``simulation.isLoaded()``), so twin keeps no flag of its own that could disagree with it.
"""

from __future__ import annotations

import contextlib
import io
import logging
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np

from twin.errors import TwinError
from twin.sumo_tools import sumo_home

log = logging.getLogger(__name__)

PEDESTRIAN, VEHICLE = 0, 1


def import_libsumo():  # noqa: ANN201 - the libsumo module
    """Import libsumo, keeping its pyarrow-version notice (printed to stdout) out of our output."""
    buf = io.StringIO()
    try:
        with contextlib.redirect_stdout(buf):
            import libsumo
    except ImportError:
        raise TwinError("libsumo is not installed; run 'pip install libsumo'") from None
    if buf.getvalue().strip():
        log.debug("libsumo: %s", buf.getvalue().strip())
    return libsumo


class SumoRun:
    """A libsumo simulation used as a context manager; ``close()`` is safe twice.

    Positions, speeds and angles of all persons and vehicles are read each step through two
    context subscriptions (one call per domain per step), not one getter per object. Starting a
    second run while one is loaded in the process (libsumo holds one) is a TwinError.
    """

    def __init__(self, net: Path, routes: list[Path], *, step_s: float, seed: int, end_s: float,
                 begin_s: float = 0.0, additional: list[Path] | None = None, log_file: Path | None = None,
                 pedestrian_model: str = "striping"):
        self.net, self.routes, self.step_s, self.seed, self.end_s = net, routes, step_s, seed, end_s
        self.pedestrian_model = pedestrian_model
        self.begin_s, self.additional = begin_s, additional or []
        self.log_file = log_file
        self._ls = None

    def __enter__(self) -> SumoRun:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def start(self) -> None:
        if self._ls is not None:
            return  # started already
        sumo_home()  # a clear error when SUMO is missing
        libsumo = import_libsumo()
        if libsumo.simulation.isLoaded():
            raise TwinError("a SUMO simulation is already running in this process; close it first")
        cmd = ["sumo", "-n", str(self.net), "--step-length", f"{self.step_s}", "--seed", str(self.seed),
               "--begin", f"{self.begin_s}", "--end", f"{self.end_s}", "--no-step-log", "true", "--no-warnings", "true",
               "--duration-log.disable", "true", "--time-to-teleport", "120", "--collision.action", "none",
               "--pedestrian.model", self.pedestrian_model]
        if self.routes:
            cmd += ["-r", ",".join(str(r) for r in self.routes)]
        if self.additional:
            cmd += ["--additional-files", ",".join(str(a) for a in self.additional)]
        if self.log_file:  # warnings (jams, teleports) still reach the log with --no-warnings
            cmd += ["--log", str(self.log_file), "--error-log", str(self.log_file)]
        try:
            libsumo.start(cmd)
        except Exception as e:  # noqa: BLE001 - libsumo raises its own error types
            raise TwinError(f"SUMO could not start: {str(e).strip().splitlines()[0][:300]}; "
                            "check the network and route files") from None
        self._ls = libsumo
        tc = libsumo.constants
        self._vars = [tc.VAR_POSITION, tc.VAR_SPEED, tc.VAR_ANGLE]

    def close(self) -> None:
        if self._ls is not None:
            try:
                self._ls.close()
            finally:
                self._ls = None

    def step(self) -> tuple[float, list[tuple[int, list[str], np.ndarray]]]:
        """Advance one step; returns (time [s], [(kind, ids, (n, 4) x, y, speed, angle_deg)]).

        Each object is subscribed once when it departs; one call per domain then reads them all.
        """
        ls = self._ls
        ls.simulationStep()
        for pid in ls.simulation.getDepartedPersonIDList():
            ls.person.subscribe(pid, self._vars)
        for vid in ls.simulation.getDepartedIDList():
            ls.vehicle.subscribe(vid, self._vars)
        pos, spd, ang = self._vars
        out = []
        for kind, res in ((PEDESTRIAN, ls.person.getAllSubscriptionResults()),
                          (VEHICLE, ls.vehicle.getAllSubscriptionResults())):
            vals = np.array([(*v[pos], v[spd], v[ang]) for v in res.values()], dtype=np.float64).reshape(-1, 4)
            out.append((kind, list(res), vals))
        return ls.simulation.getTime(), out

    def run(self, record_from_s: float, on_step: Callable[[float, list], None],
            progress: Callable[[float], None] | None = None) -> None:
        """Step to end_s; call on_step(t, objects) for every step at or after record_from_s."""
        n = int(round((self.end_s - self.begin_s) / self.step_s))
        for _ in range(n):
            t, objs = self.step()
            if t >= record_from_s - 1e-9:
                on_step(t, objs)
            if progress:
                progress(t)


def velocity(speed: np.ndarray, angle_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """SUMO speed and angle (degrees, clockwise from north) -> vx, vy [m/s], heading [rad, CCW from +x]."""
    heading = np.deg2rad(90.0 - angle_deg)
    heading = (heading + math.pi) % (2 * math.pi) - math.pi
    return speed * np.cos(heading), speed * np.sin(heading), heading
