"""The dense (T, U) trajectory layout of store format 1, kept as the reference the per-user
segments are checked against bit for bit: the building from SUMO's rows, the class assignment
and the queries exactly as they were."""

from __future__ import annotations

import numpy as np

from twin.config import UsersConfig
from twin.traffic.store import EMBB, KINDS, NONE, URLLC
from twin.traffic.sumo import velocity


def dense_from_rows(T: int, U: int, rows: list) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    xy = np.full((T, U, 2), np.nan, dtype=np.float32)
    vel = np.full((T, U, 2), np.nan, dtype=np.float32)
    heading = np.full((T, U), np.nan, dtype=np.float32)
    for k, (cols, vals) in enumerate(rows):
        vx, vy, h = velocity(vals[:, 2], vals[:, 3])
        xy[k, cols] = vals[:, :2]
        vel[k, cols, 0], vel[k, cols, 1] = vx, vy
        heading[k, cols] = h
    return xy, vel, heading


def assign_classes_dense(present: np.ndarray, kind: np.ndarray, cfg: UsersConfig, dt_s: float,
                         rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    T, U = present.shape
    user_class = np.full(U, NONE, dtype=np.int8)
    anyp = present.any(0)
    first = np.where(anyp, present.argmax(0), T)
    last = np.where(anyp, T - 1 - present[::-1].argmax(0), -1)
    min_steps = int(np.ceil(cfg.min_presence_s / dt_s))
    eligible = {URLLC: np.isin(kind, [KINDS.index(k) for k in cfg.urllc_kinds]),
                EMBB: np.isin(kind, [KINDS.index(k) for k in cfg.embb_kinds])}
    want = {URLLC: cfg.urllc, EMBB: cfg.embb}
    counts = np.zeros((2, T), dtype=np.int64)
    tiebreak = rng.permutation(U)
    for k in range(T):
        p = present[k]
        for c in (URLLC, EMBB):
            need = want[c] - counts[c, k]
            if need <= 0:
                continue
            cand = np.flatnonzero(p & (user_class == NONE) & eligible[c])
            if not len(cand):
                continue
            stays = (last[cand] - k) >= min_steps
            order = np.lexsort((tiebreak[cand], -first[cand], ~stays))
            for u in cand[order]:
                a, b = first[u], last[u] + 1
                if counts[c, a:b].max() < want[c]:
                    user_class[u] = c
                    counts[c, a:b] += 1
                    need -= 1
                    if need == 0:
                        break
    shortfall = np.stack([want[URLLC] - counts[URLLC], want[EMBB] - counts[EMBB]], axis=1)
    return user_class, shortfall


class DenseStore:
    """The format-1 queries over dense arrays."""

    def __init__(self, times, ids, kind, user_class, xy, velocity, heading):
        self.times, self.ids, self.kind, self.user_class = times, ids, kind, user_class
        self.xy, self.velocity, self.heading = xy, velocity, heading
        self.present = ~np.isnan(self.xy[..., 0])
        T, _ = self.present.shape
        steps, users = np.nonzero(self.present)
        self._users_by_step = users.astype(np.int64)
        self._offsets = np.searchsorted(steps, np.arange(T + 1)).astype(np.int64)
        anyp = self.present.any(axis=0)
        self.first_step = np.where(anyp, self.present.argmax(axis=0), -1)
        self.last_step = np.where(anyp, T - 1 - self.present[::-1].argmax(axis=0), -1)

    def users_at_step(self, k: int) -> np.ndarray:
        return self._users_by_step[self._offsets[k]:self._offsets[k + 1]]

    def snapshot(self, k: int) -> tuple:
        idx = self.users_at_step(k)
        return (idx, self.ids[idx], self.xy[k, idx], self.velocity[k, idx], self.kind[idx], self.user_class[idx])

    def velocity_history(self, users: np.ndarray, step: int, H: int) -> tuple[np.ndarray, np.ndarray]:
        users = np.asarray(users, dtype=np.int64)
        lo = max(0, step - H + 1)
        hist = np.zeros((H, len(users), 2), dtype=np.float32)
        win = hist[H - (step + 1 - lo):]
        win[...] = self.velocity[lo:step + 1, users]
        win[np.isnan(win)] = 0.0
        counts = self.present[lo:step + 1, users].sum(axis=0)
        return np.ascontiguousarray(hist.transpose(1, 0, 2)), counts.astype(np.int64)

    def present_by_class(self) -> np.ndarray:
        cls = self.user_class[None, :]
        return np.stack([(self.present & (cls == URLLC)).sum(1), (self.present & (cls == EMBB)).sum(1)], axis=1)
