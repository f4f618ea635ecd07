"""The planning world: UAV poses and flight dynamics over a replayed traffic window.

Knows nothing of rewards, spaces or learning (PettingZoo MPE's ``World``).

Time: decision step k of an episode is traffic sample ``start + k * stride`` with
``stride = Delta t / store dt`` (10 for the paper's 10 s interval over 1 s SUMO samples). An
episode of T steps reads samples ``start .. start + (T + 1) * stride``: the last decision's service
interval lies inside the window too (the coverage gap walks it).

Windows: the first ``train_fraction`` of the recorded traffic holds every training window, the
rest every evaluation window; a window never straddles the split, so the two sets of traffic are
disjoint.

Flight (paper Sec. II-C): an action a in [-1, 1]^3 asks for dp = a * v_max * Delta t, scaled
down to |dp| <= v_max * Delta t; then x, y are clipped to the city bounds and z to
[h_min, h_max]. Buildings: a target pose above a roof is pushed up to roof + clearance; a leg
whose straight segment would pass below a roof (checked on the roof raster) is flown as
"climb (or descend), then move": the UAV first changes altitude where it is to clear every roof
under the horizontal leg, then moves horizontally with the rest of its reach (a detour). Only a
roof higher than h_max - clearance on the way keeps the UAV at its x, y (refused, ``blocked``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import shapely

from twin.coverage.cases import decision_stride
from twin.errors import TwinError
from twin.planning import PlanningConfig
from twin.planning.kernels import fly, roof_heights, tile_max

SPLITS = ("train", "eval", "fit", "val")
"""Window sets: train | eval (disjoint traffic); fit | val split the train part for hyperparameter
searches (MADDPG-BO trains its trials on fit windows and scores them on val windows)."""
VAL_FRACTION = 0.8
"""The val part is the last 20 % of the train part (at least one window)."""

HEIGHTMAP_RES_M = 2.0
"""Cell size of the roof-height raster used for the push-up [m]."""


class Heightmap:
    """Roof height [m] under any (x, y): the tallest footprint covering a raster cell (0 = open).

    Footprints are grown by 1.5 cells before rasterising (a cell whose centre lies within 1.5
    cells of a building counts as covered): conservative, and it makes a leg sampled once per
    cell safe (the leg passes within half a cell of a sample, whose cell centre lies within
    0.71 cells of it).
    """

    def __init__(self, footprints: list[Any], heights: np.ndarray, bounds: tuple[float, float, float, float],
                 res_m: float = HEIGHTMAP_RES_M) -> None:
        self.x0, self.y0, x1, y1 = (float(b) for b in bounds)
        self.res = float(res_m)
        self.nx = max(1, int(np.ceil((x1 - self.x0) / self.res)))
        self.ny = max(1, int(np.ceil((y1 - self.y0) / self.res)))
        self.h = np.zeros((self.nx, self.ny))
        for poly, height in zip(footprints, np.asarray(heights, dtype=np.float64)):
            grown = poly.buffer(1.5 * self.res)
            bx0, by0, bx1, by1 = grown.bounds
            i0, i1 = self._ix(bx0), self._ix(bx1)
            j0, j1 = self._iy(by0), self._iy(by1)
            xs = self.x0 + (np.arange(i0, i1 + 1) + 0.5) * self.res
            ys = self.y0 + (np.arange(j0, j1 + 1) + 0.5) * self.res
            gx, gy = np.meshgrid(xs, ys, indexing="ij")
            inside = shapely.contains_xy(grown, gx, gy)
            block = self.h[i0:i1 + 1, j0:j1 + 1]
            np.maximum(block, np.where(inside, height, 0.0), out=block)
        self.top = tile_max(self.h)
        """The tallest roof of each tile of cells (:func:`twin.planning.kernels.tile_max`): what a leg
        check bounds its runs of samples by."""

    def _ix(self, x: float) -> int:
        return int(np.clip((x - self.x0) // self.res, 0, self.nx - 1))

    def _iy(self, y: float) -> int:
        return int(np.clip((y - self.y0) // self.res, 0, self.ny - 1))

    def roof(self, xy: np.ndarray) -> np.ndarray:
        """(n,) roof height [m] under the points ``xy`` (n, 2) [m] (0 outside buildings)."""
        xy = np.ascontiguousarray(xy, dtype=np.float64).reshape(-1, 2)
        return roof_heights(self.h, self.x0, self.y0, self.res, xy)


@dataclass(frozen=True)
class Users:
    """The served users present at one traffic sample (n of them)."""

    index: np.ndarray  # (n,) int64 column in the TrajectoryStore
    xyz: np.ndarray  # (n, 3) float64 [m], z = user antenna height
    velocity: np.ndarray  # (n, 2) float64 [m/s]
    urllc: np.ndarray  # (n,) bool: URLLC (else eMBB)


@dataclass(frozen=True)
class Move:
    """What one decision's flight did."""

    dp: np.ndarray  # (m, 3) float64 [m] displacement actually flown
    blocked: np.ndarray  # (m,) bool: the horizontal leg was refused (a roof above h_max on the way)
    detoured: np.ndarray  # (m,) bool: flown as "climb (or descend), then move" around the roofs
    flown_m: np.ndarray  # (m,) float64 [m] length of the path flown (vertical + horizontal on a detour)
    commanded_m: np.ndarray  # (m,) float64 [m] length of the leg the action asked for (speed-bounded)


class UavWorld:
    """UAV poses and a traffic replay window of a scenario.

    Args:
        scenario: a loaded :class:`twin.scenario.Scenario`.
        config: the planning config (episode length, split, clearance).
        split: "train" or "eval": which part of the recorded traffic the windows come from ("fit" and
            "val" divide the train part, :data:`SPLITS`).
    """

    def __init__(self, scenario: Any, config: PlanningConfig, split: str = "train") -> None:
        if split not in SPLITS:
            raise TwinError(f"unknown split {split!r}; use one of {', '.join(SPLITS)}")
        self.config = config
        self.split = split
        u = scenario.config.uavs
        self.n_uavs = int(u.count)
        self.h_min, self.h_max = float(u.altitude_min_m), float(u.altitude_max_m)
        self.v_max = float(u.max_speed_mps)
        self.dt_s = float(u.decision_interval_s)
        self.user_height = float(scenario.config.radio.user_height_m)
        self.traffic = scenario.traffic
        city = scenario.city
        self.bounds = tuple(float(b) for b in city.bounds)
        self.size = np.array([self.bounds[2] - self.bounds[0], self.bounds[3] - self.bounds[1]])
        self._lo = np.array([self.bounds[0], self.bounds[1], self.h_min])  # flight box [m]
        self._hi = np.array([self.bounds[2], self.bounds[3], self.h_max])
        self.heightmap = Heightmap(city.footprints, city.heights, self.bounds)
        self.los = scenario.los
        self.stride = decision_stride(self.dt_s, self.traffic.dt)
        self.served = self.traffic.user_class >= 0
        self.window_lo, self.window_hi = self._window_range()
        self.start = self.window_lo
        self.k = 0
        self.pos = np.zeros((self.n_uavs, 3))

    # ------------------------------------------------------------------ windows
    def _window_range(self) -> tuple[int, int]:
        """First and last allowed start sample of a window of this split."""
        T = self.traffic.n_steps
        need = (self.config.episode_steps + 1) * self.stride
        split = int(np.floor(self.config.train_fraction * (T - 1)))
        val = min(int(np.floor(VAL_FRACTION * split)), split - need)  # start of the validation part
        lo, hi = {"train": (0, split - need), "eval": (split, T - 1 - need),
                  "fit": (0, val - need), "val": (val, split - need)}[self.split]
        if hi < lo:
            span = {"train": split, "eval": T - 1 - split, "fit": val, "val": split - val}[self.split] * self.traffic.dt
            raise TwinError(
                f"an episode of {self.config.episode_steps} decision steps needs {need * self.traffic.dt:.0f} s of "
                f"traffic but the {self.split} part has {span:.0f} s; lower planning.episode_steps or record "
                "longer traffic (demand.duration_s)")
        return lo, hi

    def eval_starts(self, n: int) -> np.ndarray:
        """(n,) window starts spread evenly over this split (deterministic evaluation windows)."""
        return np.linspace(self.window_lo, self.window_hi, max(1, n)).round().astype(np.int64)[:n]

    # ------------------------------------------------------------------ episode
    def reset(self, rng: np.random.Generator, start: int | None = None) -> None:
        """A new window (random start from ``rng`` unless given) and random initial poses."""
        if start is None:
            start = int(rng.integers(self.window_lo, self.window_hi + 1))
        if not self.window_lo <= start <= self.window_hi:
            raise TwinError(f"window start {start} is outside the {self.split} windows "
                            f"[{self.window_lo}, {self.window_hi}]; pick one inside")
        self.start, self.k = int(start), 0
        lo = np.array(self.bounds[:2])
        pos = np.zeros((self.n_uavs, 3))
        todo = np.ones(self.n_uavs, dtype=bool)
        for _ in range(1000):  # redraw poses above roofs taller than h_max - clearance
            k = int(todo.sum())
            xy = lo + rng.random((k, 2)) * self.size
            z = self.h_min + rng.random(k) * (self.h_max - self.h_min)
            pos[todo] = self._push_up(np.column_stack([xy, z]))
            todo = pos[:, 2] > self.h_max
            if not todo.any():
                break
        else:
            raise TwinError("no free airspace between h_min and h_max over this city; raise uavs.altitude_max_m")
        self.pos = pos

    @property
    def sample(self) -> int:
        """The traffic sample (store step) of the current decision step."""
        return self.start + self.k * self.stride

    @property
    def time_fraction(self) -> float:
        return self.k / self.config.episode_steps

    def move(self, actions: np.ndarray) -> Move:
        """Fly every UAV one decision step; ``actions`` (m, 3) in [-1, 1]. Advances the clock."""
        a = np.ascontiguousarray(actions, dtype=np.float64).reshape(self.n_uavs, 3)  # fly: NaN -> 0, clipped
        hm = self.heightmap
        old = self.pos
        target, blocked, detoured, flown = fly(old, a, self.v_max * self.dt_s, self._lo, self._hi,
                                               float(self.config.building_clearance_m), hm.h, hm.top, hm.x0, hm.y0,
                                               hm.res)
        self.pos = target
        self.k += 1
        reach = self.v_max * self.dt_s
        asked = np.minimum(np.linalg.norm(np.clip(np.nan_to_num(a), -1.0, 1.0), axis=1) * reach, reach)
        return Move(dp=target - old, blocked=blocked, detoured=detoured, flown_m=flown, commanded_m=asked)

    def _push_up(self, pos: np.ndarray) -> np.ndarray:
        """Raise poses to at least roof + clearance (may exceed h_max over a very tall building)."""
        out = pos.copy()
        roof = self.heightmap.roof(out[:, :2])
        floor = roof + self.config.building_clearance_m
        over = roof > 0
        out[:, 2] = np.where(over, np.maximum(out[:, 2], floor), out[:, 2])
        return out

    # ------------------------------------------------------------------ users
    def users(self, sample: int | None = None) -> Users:
        """The served users present at traffic ``sample`` (default: the current decision step)."""
        s = self.sample if sample is None else int(sample)
        idx = self.traffic.users_at_step(s)
        idx = idx[self.served[idx]]
        xy = self.traffic.xy[s, idx].astype(np.float64)
        xyz = np.empty((len(idx), 3))
        xyz[:, :2] = xy
        xyz[:, 2] = self.user_height
        return Users(index=idx, xyz=xyz, velocity=self.traffic.velocity[s, idx].astype(np.float64),
                     urllc=self.traffic.user_class[idx] == 0)

    def path(self, users: np.ndarray, substeps: int, sample: int | None = None) -> np.ndarray:
        """True positions of ``users`` over the decision interval after ``sample``.

        Returns (stride * substeps + 1, n, 2) float64 [m]: the SUMO samples ``sample ..
        sample + stride`` with ``substeps`` linearly interpolated points per sample gap; NaN where
        the user is absent at either end of a gap.
        """
        s = self.sample if sample is None else int(sample)
        hi = min(s + self.stride, self.traffic.n_steps - 1)
        pts = self.traffic.xy[s:hi + 1, users].astype(np.float64)  # (S, n, 2)
        if len(pts) == 1:
            return pts
        f = (np.arange(substeps) / substeps)[None, :, None, None]
        seg = pts[:-1, None] * (1.0 - f) + pts[1:, None] * f  # (S-1, sub, n, 2)
        return np.concatenate([seg.reshape(-1, *pts.shape[1:]), pts[-1:]], axis=0)
