"""Placement on candidate poses: the reachable grid, coverage matrices, greedy placement and the exact ceiling.

One decision of every planner that places UAVs on the twin (the LoS oracle, the predictive
planner, the ceiling that bounds them all) is the same problem: each UAV i picks one pose from
the set :class:`CandidateGrid` reaches from where it is (the flight rule simulated: clipped to
the flight box, pushed over roofs, detours), and a point p (a user, or one draw of a user's
position) counts as covered when some chosen pose is within radio range of it and sees it over
the buildings (a real ray). Covering weighted points is a weighted coverage function:
monotone and submodular in the chosen poses, so

- :func:`greedy` (the best (UAV, pose) pair among the UAVs not yet placed, again and again: the
  greedy algorithm on a partition matroid) reaches at least 1/2 of the optimum over the grid
  (Fisher, Nemhauser & Wolsey 1978),
- :func:`improve` moves one UAV at a time to its best pose against the others' (best responses,
  the 1-swap local search of the same matroid) until none gains: it never lowers the covered
  weight and ends where no single UAV can raise it (a pure Nash equilibrium of the coverage game,
  whose potential is the covered weight), and
- :func:`best_cover` solves the same problem exactly as an integer program (scipy's HiGHS
  ``milp``): max sum_j y_j subject to y_j <= sum_{(i, c) covers j} x_ic, sum_c x_ic = 1 for every
  UAV i, x binary, 0 <= y_j <= 1. Its optimum (or HiGHS's dual bound when a time limit stops it)
  is an upper bound on any placement of the candidate set.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from twin.planning.kernels import fly, pairs_in_range

RINGS = (0.0, 0.25, 0.5, 0.75, 1.0)
"""Candidate targets: horizontal offsets as fractions of one step's reach (``BEARINGS`` per ring > 0)."""
BEARINGS = 12
ALTITUDES = (0.25, 0.5, 0.75, 1.0)
"""Candidate altitudes: fractions of [h_min, h_max]."""
MILP_TIME_LIMIT_S = 10.0
"""HiGHS stops after this long and reports its dual bound (still an upper bound)."""


def segments_clear(los: Any, points: np.ndarray, uavs: np.ndarray) -> np.ndarray:
    """(n,) bool: segment points[i] (n, 3) -> uavs[i] (n, 3) [m] is clear of buildings.

    The world keeps every UAV above roofs and every user on the ground, so the engine's unchecked
    segment call applies (``visible_segments_unchecked``; every engine of :mod:`twin.radio` has it).
    """
    if len(points) == 0:
        return np.ones(0, dtype=bool)
    return los.visible_segments_unchecked(np.ascontiguousarray(points, dtype=np.float64),
                                          np.ascontiguousarray(uavs, dtype=np.float64))


class CandidateGrid:
    """The poses a UAV can reach in one decision step: targets on ``RINGS`` x ``BEARINGS`` offsets
    (fractions of v_max Delta t) x ``ALTITUDES``, each flown by the world's flight rule.

    Args:
        world: the env's :class:`twin.planning.world.UavWorld`.
        rings, bearings, altitudes: the grid (fractions of the reach and of [h_min, h_max]).
    """

    def __init__(self, world: Any, rings: tuple[float, ...] = RINGS, bearings: int = BEARINGS,
                 altitudes: tuple[float, ...] = ALTITUDES) -> None:
        self.world = world
        reach = world.v_max * world.dt_s
        offs = [(0.0, 0.0)]
        for r in rings[1:]:
            for b in range(bearings):
                a = 2.0 * np.pi * (b + 0.5 * (len(offs) % 2)) / bearings
                offs.append((r * reach * np.cos(a), r * reach * np.sin(a)))
        self.offsets = np.asarray(offs)
        self.altitudes = world.h_min + np.asarray(altitudes) * (world.h_max - world.h_min)

    def __len__(self) -> int:
        return len(self.offsets) * len(self.altitudes)

    def poses(self, pos: np.ndarray) -> np.ndarray:
        """(c, 3) poses the flight rule reaches from ``pos`` (3,) [m] for every candidate target."""
        w = self.world
        hm = w.heightmap
        n_off, n_alt = len(self.offsets), len(self.altitudes)
        target = np.empty((n_off * n_alt, 3))
        target[:, :2] = np.repeat(pos[None, :2] + self.offsets, n_alt, axis=0)
        target[:, 2] = np.tile(self.altitudes, n_off)
        reach = w.v_max * w.dt_s
        act = np.clip((target - pos) / reach, -1.0, 1.0)
        start = np.repeat(np.asarray(pos, dtype=np.float64)[None, :], len(act), axis=0)
        return fly(start, act, reach, w._lo, w._hi, float(w.config.building_clearance_m), hm.h, hm.top, hm.x0,
                   hm.y0, hm.res)[0]


@dataclass(frozen=True)
class Cover:
    """Which of n points each of c poses covers, as the list of covered (pose, point) pairs."""

    poses: int
    points: int
    pose: np.ndarray  # (k,) int64
    point: np.ndarray  # (k,) int64

    def dense(self) -> np.ndarray:
        """(c, n) bool."""
        out = np.zeros((self.poses, self.points), dtype=bool)
        out[self.pose, self.point] = True
        return out

    def gains(self, weight: np.ndarray) -> np.ndarray:
        """(c,) the weight each pose covers."""
        return np.bincount(self.pose, weights=weight[self.point], minlength=self.poses)


def cover(los: Any, points: np.ndarray, poses: np.ndarray, range_m: float) -> Cover:
    """The points (n, 3) [m] each pose (c, 3) [m] covers: within ``range_m`` (float64 distance, as
    the env's association tests it) and the segment clear of buildings; every ray of the call goes
    to the LoS engine at once, pairs out of range cast none."""
    points = np.ascontiguousarray(points, dtype=np.float64)
    poses = np.ascontiguousarray(poses, dtype=np.float64)
    ci, pj = pairs_in_range(poses, points, float(range_m) ** 2)
    if len(ci):
        ok = segments_clear(los, points[pj], poses[ci])
        ci, pj = ci[ok], pj[ok]
    return Cover(len(poses), len(points), ci, pj)


@dataclass(frozen=True)
class Placement:
    """A greedy placement: ``choice`` (m,) the pose index of each UAV, ``value`` the covered weight,
    ``order`` (m,) the UAVs in the order they were placed, ``gains`` (m,) their marginal gains and
    ``bound``: greedy's own upper bound on the optimum over the grid (value + the sum over UAVs of
    their best marginal gain against the final placement; Leskovec et al. 2007's online bound)."""

    choice: np.ndarray
    value: float
    order: np.ndarray
    gains: np.ndarray
    bound: float


def greedy(covers: list[Cover], weight: np.ndarray, legs: list[np.ndarray] | None = None) -> Placement:
    """Greedy placement over a partition matroid (module doc).

    ``covers[i]``: which points each pose of UAV i covers; ``weight`` (n,) >= 0; ``legs[i]``
    (c_i,): ties between equal gains go to the shorter leg (then the lower pose index, then the
    lower UAV). Gains are kept per pose and lowered by the points each choice newly covers."""
    m = len(covers)
    weight = np.asarray(weight, dtype=np.float64)
    gains = [cv.gains(weight) for cv in covers]
    covered = np.zeros(len(weight), dtype=bool)
    choice = np.full(m, -1, dtype=np.int64)
    order, taken = [], []
    for _ in range(m):
        best: tuple[float, float, int, int] | None = None
        for i in range(m):
            if choice[i] >= 0 or covers[i].poses == 0:
                continue
            g = gains[i]
            leg = legs[i] if legs is not None else np.zeros(len(g))
            c = int(np.lexsort((np.arange(len(g)), leg, -g))[0])
            key = (float(g[c]), -float(leg[c]), -i, c)
            if best is None or key[:3] > best[:3]:
                best = key
        if best is None:
            break
        g, _, neg_i, c = best
        i = -neg_i
        choice[i] = c
        cv = covers[i]
        mine = cv.point[cv.pose == c]
        new = np.zeros(len(weight), dtype=bool)
        new[mine] = True
        new &= ~covered
        covered |= new
        order.append(i)
        taken.append(g)
        if new.any():
            w_new = np.where(new, weight, 0.0)
            for j in range(m):
                if choice[j] < 0 and covers[j].poses:
                    gains[j] = gains[j] - covers[j].gains(w_new)
    value = float(weight[covered].sum())
    open_w = np.where(covered, 0.0, weight)
    slack = sum(float(cv.gains(open_w).max(initial=0.0)) for cv in covers if cv.poses)
    return Placement(choice, value, np.asarray(order, dtype=np.int64), np.asarray(taken), value + slack)


def improve(covers: list[Cover], weight: np.ndarray, choice: np.ndarray, legs: list[np.ndarray] | None = None,
            bonus: list[np.ndarray] | None = None, rounds: int = 20) -> np.ndarray:
    """Best responses from the placement ``choice`` (m,) (module doc): in turn, each UAV i takes
    the pose with the most weight no other UAV's pose covers, plus ``bonus[i]`` (c_i,) (a score
    of the pose alone), when that beats its own pose's; ties go to the shorter leg (``legs``),
    then the lower pose index. Stops when a round moves no UAV or after ``rounds`` rounds.
    Each move raises sum(covered weight) + sum_i bonus[i][choice_i], an exact potential, so
    the moves never cycle. Returns the new choice (m,); -1 entries (UAVs without poses) stay."""
    m = len(covers)
    weight = np.asarray(weight, dtype=np.float64)
    choice = np.asarray(choice, dtype=np.int64).copy()
    n = len(weight)
    hits = np.zeros((m, n), dtype=np.int64)  # hits[i, j]: whether UAV i's chosen pose covers point j

    def take(i: int) -> None:
        hits[i] = 0
        if choice[i] >= 0:
            cv = covers[i]
            hits[i, cv.point[cv.pose == choice[i]]] = 1

    for i in range(m):
        take(i)
    count = hits.sum(0)
    for _ in range(rounds):
        moved = False
        for i in range(m):
            cv = covers[i]
            if cv.poses == 0:
                continue
            free = np.where(count - hits[i] > 0, 0.0, weight)
            g = cv.gains(free)
            if bonus is not None:
                g = g + bonus[i]
            leg = legs[i] if legs is not None else np.zeros(len(g))
            best = int(np.lexsort((np.arange(len(g)), leg, -g))[0])
            if choice[i] < 0 or g[best] > g[choice[i]] + 1e-12 * max(1.0, abs(g[best])):
                count -= hits[i]
                choice[i] = best
                take(i)
                count += hits[i]
                moved = True
        if not moved:
            break
    return choice


@dataclass(frozen=True)
class Ceiling:
    """The best placement of one step over a candidate set: ``coverable`` points that some pose of
    some UAV covers, ``bound`` an upper bound on the points any one-pose-per-UAV placement covers
    (the integer program's optimum, or HiGHS's dual bound: ``exact`` says which)."""

    coverable: int
    bound: float
    exact: bool


@dataclass(frozen=True)
class Exact:
    """The integer program's answer: ``choice`` (m,) pose per UAV (-1: any; None when HiGHS found no
    placement in time), ``value`` its covered weight, ``bound`` an upper bound on any placement's
    (the optimum, or HiGHS's dual bound when ``optimal`` is False)."""

    choice: np.ndarray | None
    value: float
    bound: float
    optimal: bool


def exact(covers: list[Cover], weight: np.ndarray | None = None, time_limit_s: float = MILP_TIME_LIMIT_S) -> Exact:
    """The best one-pose-per-UAV placement by weighted coverage, as an integer program (module doc)."""
    from scipy.optimize import Bounds, LinearConstraint, milp
    from scipy.sparse import csr_matrix, hstack

    m = len(covers)
    n_pts = covers[0].points if m else 0
    weight = np.ones(n_pts) if weight is None else np.asarray(weight, dtype=np.float64)
    used = np.zeros(n_pts, dtype=bool)
    for cv in covers:
        used[cv.point] = True
    used &= weight > 0
    cols = np.flatnonzero(used)
    choice = np.full(m, -1, dtype=np.int64)
    if len(cols) == 0:
        return Exact(choice, 0.0, 0.0, True)
    at = np.full(n_pts, -1, dtype=np.int64)
    at[cols] = np.arange(len(cols))
    blocks, firsts = [], []
    for cv in covers:
        if cv.poses == 0:
            blocks.append(np.zeros((0, len(cols)), dtype=bool))
            firsts.append(np.zeros(0, dtype=np.int64))
            continue
        d = np.zeros((cv.poses, len(cols)), dtype=bool)
        keep = at[cv.point] >= 0
        d[cv.pose[keep], at[cv.point[keep]]] = True
        rows, first = np.unique(d, axis=0, return_index=True)  # poses covering the same points are one choice
        blocks.append(rows)
        firsts.append(first)
    sizes = [len(x) for x in blocks]
    nx, n = sum(sizes), len(cols)
    w = weight[cols]
    A = csr_matrix(np.concatenate(blocks, axis=0).T.astype(np.float64))  # (n, nx)
    cons = [LinearConstraint(hstack([-A, csr_matrix(np.eye(n))]).tocsr(), -np.inf, 0.0)]  # y_j <= sum x
    one = np.zeros((m, nx))
    start = np.cumsum([0, *sizes])
    for i in range(m):
        one[i, start[i]:start[i + 1]] = 1.0
    live = [i for i in range(m) if sizes[i]]
    cons.append(LinearConstraint(hstack([csr_matrix(one[live]), csr_matrix((len(live), n))]).tocsr(), 1.0, 1.0))
    res = milp(np.concatenate([np.zeros(nx), -w]), constraints=cons,
               integrality=np.concatenate([np.ones(nx), np.zeros(n)]), bounds=Bounds(0.0, 1.0),
               options={"time_limit": float(time_limit_s)})
    if res.x is not None:
        x = res.x[:nx]
        for i in live:
            choice[i] = firsts[i][int(np.argmax(x[start[i]:start[i + 1]]))]
        covered = np.zeros(n, dtype=bool)
        for i in live:
            covered |= blocks[i][int(np.argmax(x[start[i]:start[i + 1]]))]
        value = float(w[covered].sum())
    else:
        choice, value = None, 0.0
    if res.status == 0:
        return Exact(choice, value, max(value, -float(res.fun)), True)
    dual = getattr(res, "mip_dual_bound", None)
    bound = float(w.sum()) if dual is None or not np.isfinite(dual) else min(float(w.sum()), -float(dual))
    return Exact(choice, value, max(bound, value), False)


def best_cover(covers: list[Cover], time_limit_s: float = MILP_TIME_LIMIT_S) -> Ceiling:
    """The ceiling of unit-weight points: how many some pose covers, and the most any one-pose-per-UAV
    placement covers (:func:`exact`'s bound, rounded down: counts are whole)."""
    anyc = np.zeros(covers[0].points if covers else 0, dtype=bool)
    for cv in covers:
        anyc[cv.point] = True
    n = int(anyc.sum())
    if n == 0:
        return Ceiling(0, 0.0, True)
    e = exact(covers, None, time_limit_s)
    return Ceiling(n, float(min(n, np.floor(e.bound + 1e-6))), e.optimal)


__all__ = ["ALTITUDES", "BEARINGS", "RINGS", "CandidateGrid", "Ceiling", "Cover", "Placement", "Exact", "best_cover", "cover", "exact",
           "greedy", "improve", "segments_clear"]
