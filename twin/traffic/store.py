"""TrajectoryStore: every user's position and velocity at every recorded step, as dense arrays."""

from __future__ import annotations

import os
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from twin.errors import TwinError

KINDS = ("pedestrian", "vehicle")
CLASSES = ("urllc", "embb")  # user_class codes 0, 1; -1 = not served
NONE, URLLC, EMBB = -1, 0, 1


@dataclass(frozen=True)
class Snapshot:
    """The users present at one step. All arrays share the first axis n."""

    step: int
    time_s: float
    index: np.ndarray  # (n,) int64 column of each user in the store
    ids: np.ndarray  # (n,) str SUMO ids
    xy: np.ndarray  # (n, 2) float32 [m]
    velocity: np.ndarray  # (n, 2) float32 [m/s]
    kind: np.ndarray  # (n,) int8: 0 pedestrian, 1 vehicle
    user_class: np.ndarray  # (n,) int8: -1 none, 0 urllc, 1 embb

    def __len__(self) -> int:
        return len(self.index)


class TrajectoryStore:
    """Dense (T, U) trajectories; NaN where a user is absent.

    ``times`` (T,) [s]; ``ids`` (U,) str; ``kind`` (U,) int8; ``user_class`` (U,) int8;
    ``present`` (T, U) bool; ``xy`` and ``velocity`` (T, U, 2) float32 [m], [m/s];
    ``heading`` (T, U) float32 [rad, 0 = +x, counter-clockwise].
    """

    def __init__(self, times: np.ndarray, ids: np.ndarray, kind: np.ndarray, user_class: np.ndarray,
                 xy: np.ndarray, velocity: np.ndarray, heading: np.ndarray):
        self.times = np.asarray(times, dtype=np.float64)
        self.ids = np.asarray(ids, dtype=str)
        self.kind = np.asarray(kind, dtype=np.int8)
        self.user_class = np.asarray(user_class, dtype=np.int8)
        self.xy = np.asarray(xy, dtype=np.float32)
        self.velocity = np.asarray(velocity, dtype=np.float32)
        self.heading = np.asarray(heading, dtype=np.float32)
        self.present = ~np.isnan(self.xy[..., 0])
        T, U = self.present.shape
        if self.times.shape != (T,) or self.ids.shape != (U,) or self.kind.shape != (U,):
            raise TwinError("trajectory arrays disagree in shape; rebuild the scenario with 'twin build --force'")
        self.dt = float(self.times[1] - self.times[0]) if T > 1 else 1.0
        # per-step index lists (CSR), so that at(t) is two slices and a gather
        steps, users = np.nonzero(self.present)
        self._users_by_step = users.astype(np.int64)
        self._offsets = np.searchsorted(steps, np.arange(T + 1)).astype(np.int64)
        # each user's first and last present step
        anyp = self.present.any(axis=0)
        self.first_step = np.where(anyp, self.present.argmax(axis=0), -1)
        self.last_step = np.where(anyp, T - 1 - self.present[::-1].argmax(axis=0), -1)

    # ------------------------------------------------------------------ queries
    @property
    def n_steps(self) -> int:
        return len(self.times)

    @property
    def n_users(self) -> int:
        return len(self.ids)

    @property
    def duration_s(self) -> float:
        return float(self.times[-1] - self.times[0]) if len(self.times) else 0.0

    def step_index(self, t: float) -> int:
        """The step at time t [s] (nearest sample); TwinError outside the recorded span."""
        k = int(round((t - self.times[0]) / self.dt))
        if not 0 <= k < self.n_steps:
            raise TwinError(f"time {t} s is outside the recorded traffic "
                            f"[{self.times[0]:.0f}, {self.times[-1]:.0f}] s; pick a time inside it")
        return k

    def users_at_step(self, k: int) -> np.ndarray:
        """(n,) int64 columns of the users present at step k."""
        return self._users_by_step[self._offsets[k]:self._offsets[k + 1]]

    def snapshot(self, k: int) -> Snapshot:
        idx = self.users_at_step(k)
        return Snapshot(k, float(self.times[k]), idx, self.ids[idx], self.xy[k, idx], self.velocity[k, idx],
                        self.kind[idx], self.user_class[idx])

    def at(self, t: float) -> Snapshot:
        """The users present at time t [s]."""
        return self.snapshot(self.step_index(t))

    def velocity_history(self, users: np.ndarray, step: int, H: int) -> tuple[np.ndarray, np.ndarray]:
        """The last H velocity samples up to and including ``step``.

        Returns ``(n, H, 2)`` float32 (oldest first; zeros where the user was not yet present) and
        ``(n,)`` int64 counts of real samples.
        """
        users = np.asarray(users, dtype=np.int64)
        lo = max(0, step - H + 1)
        hist = np.zeros((H, len(users), 2), dtype=np.float32)
        win = hist[H - (step + 1 - lo):]
        win[...] = self.velocity[lo:step + 1, users]  # (h, n, 2)
        win[np.isnan(win)] = 0.0  # absent samples (np.nan_to_num, without its overhead)
        counts = self.present[lo:step + 1, users].sum(axis=0)
        return np.ascontiguousarray(hist.transpose(1, 0, 2)), counts.astype(np.int64)

    def count_by_class(self) -> dict[str, int]:
        return {c: int((self.user_class == i).sum()) for i, c in enumerate(CLASSES)}

    def count_by_kind(self) -> dict[str, int]:
        return {k: int((self.kind == i).sum()) for i, k in enumerate(KINDS)}

    def present_by_class(self) -> np.ndarray:
        """(T, 2) int: URLLC and eMBB users present at each step."""
        cls = self.user_class[None, :]
        return np.stack([(self.present & (cls == URLLC)).sum(1), (self.present & (cls == EMBB)).sum(1)], axis=1)

    # ------------------------------------------------------------------ disk
    def save(self, path: Path) -> None:
        """Write an .npz atomically (a temporary file renamed into place)."""
        tmp = path.with_name(path.name + ".tmp.npz")
        np.savez_compressed(tmp, times=self.times, ids=self.ids, kind=self.kind, user_class=self.user_class,
                            xy=self.xy, velocity=self.velocity, heading=self.heading)
        os.replace(tmp, path)

    @classmethod
    def load(cls, path: Path, hint: str = "NAME") -> TrajectoryStore:
        try:
            with np.load(path, allow_pickle=False) as d:
                return cls(d["times"], d["ids"], d["kind"], d["user_class"], d["xy"], d["velocity"], d["heading"])
        except (OSError, KeyError, ValueError, IndexError, EOFError, zipfile.BadZipFile, zlib.error) as e:
            detail = (str(e).splitlines() or [type(e).__name__])[0][:120] or type(e).__name__
            raise TwinError(f"{path}: unreadable trajectories ({detail}); rebuild with "
                            f"'twin build {hint} --force'") from None

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, TrajectoryStore):
            return NotImplemented
        return (np.array_equal(self.times, other.times) and np.array_equal(self.ids, other.ids)
                and np.array_equal(self.kind, other.kind) and np.array_equal(self.user_class, other.user_class)
                and np.array_equal(self.xy, other.xy, equal_nan=True)
                and np.array_equal(self.velocity, other.velocity, equal_nan=True))

    __hash__ = None  # type: ignore[assignment]
