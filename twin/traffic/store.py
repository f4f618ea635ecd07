"""TrajectoryStore: every user's position and velocity over its stay, stored per user.

Layout (store format 2). The samples are kept step by step: ``xy`` (N, 2), ``velocity`` (N, 2)
and ``heading`` (N,) hold the N user-samples present, step 0's first, then step 1's, each step's
users in ascending column order; ``step_offsets`` (T + 1,) and ``step_users`` (N,) say which step
and user each sample is (CSR). So ``at(t)`` is a contiguous slice. Each user ``u`` also owns one
segment of ``last_step[u] - first_step[u] + 1`` entries from ``seg_start[u]`` in ``user_pos``
(M,), the sample index at each step of its stay (-1 in the rare gaps where it is absent inside
it), so that a user's history is found without searching. Memory is proportional to the
user-samples present (N values, N + M indices, M - N the gaps), not to steps x users; the
bundle's ``traffic.npz`` is stored uncompressed and its per-sample arrays are memory-mapped on
load, so pages are read from disk only when a query touches them.

The dense (T, U) views of earlier versions remain as read-only views: ``store.xy[k, users]``,
``store.velocity[steps, users]``, ``store.present[k]`` index like the (T, U, 2) / (T, U) arrays
they replace (NaN / False where a user is absent) and gather only what is asked for.
"""

from __future__ import annotations

import os
import struct
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from twin.errors import TwinError
from twin.traffic.kernels import gather_outer, gather_samples, velocity_window

KINDS = ("pedestrian", "vehicle")
CLASSES = ("urllc", "embb")  # user_class codes 0, 1; -1 = not served
NONE, URLLC, EMBB = -1, 0, 1
STORE_FORMAT = 2  # part of the bundle's cache key: a new layout never reads an old bundle
_PER_USER = ("ids", "kind", "user_class", "first_step", "last_step", "seg_start")
_SAMPLES = ("xy", "velocity", "heading")
_INDEX = ("step_offsets", "step_users", "user_pos")
_MAPPED = (*_SAMPLES, "step_users", "user_pos")  # memory-mapped on load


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


class StepUserView:
    """A read-only (T, U, ...) view of one per-user sample array, indexed like the dense array.

    ``view[k, users]``, ``view[a:b, users]``, ``view[steps, users]`` (broadcast), ``view[k]`` and
    ``view[mask]`` with a (T, U) bool mask follow numpy's indexing rules; absent samples read as
    ``fill``. ``np.asarray(view)`` builds the whole dense array (T x U: small scenarios only).
    """

    def __init__(self, store: TrajectoryStore, data: np.ndarray | None, fill: Any):
        self._store, self._data, self._fill = store, data, fill  # data None: presence (bool)
        self.shape = (store.n_steps, store.n_users, *(() if data is None else data.shape[1:]))
        self.dtype = np.dtype(bool) if data is None else data.dtype
        self.ndim = len(self.shape)

    def __len__(self) -> int:
        return self.shape[0]

    def __getitem__(self, key: Any) -> np.ndarray:
        if isinstance(key, StepUserView):
            key = np.asarray(key)
        if isinstance(key, np.ndarray) and key.dtype == bool and key.ndim == 2:
            if key.shape != self.shape[:2]:
                raise IndexError(f"boolean index of shape {key.shape} does not match {self.shape[:2]}")
            return self._store._gather(self._data, self._fill, *np.nonzero(key))
        key = key if isinstance(key, tuple) else (key,)
        a, b = (key + (slice(None),))[:2] if len(key) < 2 else key[:2]
        rows = self._store._step_rows(a, b) if self._data is not None else None
        if rows is not None:  # view[k, users_at_step(k)]: the step's own contiguous samples
            out = np.array(self._data[rows])
        else:
            out = self._store._gather_key(self._data, self._fill, a, b)
        return out[(slice(None),) * (out.ndim - self.ndim + 2) + key[2:]] if len(key) > 2 else out

    def __array__(self, dtype: Any = None, copy: Any = None) -> np.ndarray:
        out = self[:, :]
        return out if dtype is None else out.astype(dtype)


class TrajectoryStore:
    """Trajectories of ``U`` users over ``T`` steps, one segment per user (see the module doc).

    ``times`` (T,) [s]; ``ids`` (U,) str; ``kind`` (U,) int8; ``user_class`` (U,) int8;
    ``first_step``, ``last_step`` (U,) int64 (-1 for a user never present); views ``xy`` and
    ``velocity`` (T, U, 2) float32 [m], [m/s], ``heading`` (T, U) float32 [rad, 0 = +x,
    counter-clockwise], ``present`` (T, U) bool; ``present_count`` (T,) int64.
    """

    def __init__(self, times: np.ndarray, ids: np.ndarray, kind: np.ndarray, user_class: np.ndarray, *,
                 first_step: np.ndarray, last_step: np.ndarray, seg_start: np.ndarray,
                 xy: np.ndarray, velocity: np.ndarray, heading: np.ndarray,
                 step_offsets: np.ndarray, step_users: np.ndarray, user_pos: np.ndarray):
        self.times = np.asarray(times, dtype=np.float64)
        self.ids = np.asarray(ids, dtype=str)
        self.kind = np.asarray(kind, dtype=np.int8)
        self.user_class = np.asarray(user_class, dtype=np.int8)
        self.first_step = np.asarray(first_step, dtype=np.int64)
        self.last_step = np.asarray(last_step, dtype=np.int64)
        self.seg_start = np.asarray(seg_start, dtype=np.int64)
        self._xy, self._velocity, self._heading = xy, velocity, heading
        self.step_offsets = np.asarray(step_offsets, dtype=np.int64)
        self.step_users, self.user_pos = step_users, user_pos
        self._check()
        T = len(self.times)
        self.dt = float(self.times[1] - self.times[0]) if T > 1 else 1.0
        self.xy = StepUserView(self, self._xy, np.nan)
        self.velocity = StepUserView(self, self._velocity, np.nan)
        self.heading = StepUserView(self, self._heading, np.nan)
        self.present = StepUserView(self, None, False)

    def _check(self) -> None:
        T, U, M, N = len(self.times), len(self.ids), len(self.user_pos), len(self.step_users)
        ok = (all(len(getattr(self, a)) == U for a in _PER_USER)
              and self._xy.shape == (N, 2) and self._velocity.shape == (N, 2) and self._heading.shape == (N,)
              and self.step_offsets.shape == (T + 1,) and self.user_pos.ndim == 1
              and self._xy.dtype == self._velocity.dtype == self._heading.dtype == np.float32
              and self.step_users.dtype == self.user_pos.dtype == np.int64)
        if ok and T:
            off = self.step_offsets
            span = np.where(self.first_step >= 0, self.last_step - self.first_step + 1, 0)
            ok = (off[0] == 0 and off[-1] == N and bool((np.diff(off) >= 0).all())
                  and bool((span >= 0).all()) and bool((self.last_step < T).all())
                  and bool(((self.seg_start >= 0) & (self.seg_start + span <= M)).all()))
            if ok and N:  # the index itself is checked lazily where it is read (it may be mapped)
                ok = bool(0 <= self.step_users[0] < U and -1 <= self.user_pos[-1] < N)
        if not ok:
            raise ValueError("trajectory arrays disagree in shape or range")

    # ------------------------------------------------------------------ making
    @classmethod
    def from_samples(cls, times: np.ndarray, ids: np.ndarray, kind: np.ndarray, user_class: np.ndarray,
                     step: np.ndarray, user: np.ndarray, xy: np.ndarray, velocity: np.ndarray,
                     heading: np.ndarray) -> TrajectoryStore:
        """A store from N samples: ``step``, ``user`` (N,) int (each pair once), values (N, 2), (N, 2), (N,)."""
        T, U = len(times), len(ids)
        step, user = np.asarray(step, np.int64), np.asarray(user, np.int64)
        first = np.full(U, T, np.int64)
        last = np.full(U, -1, np.int64)
        np.minimum.at(first, user, step)
        np.maximum.at(last, user, step)
        seen = last >= 0
        first[~seen] = -1
        span = np.where(seen, last - first + 1, 0)
        seg_start = np.concatenate([[0], np.cumsum(span)[:-1]]).astype(np.int64)
        M = int(span.sum())
        order = np.lexsort((user, step))  # step-major, ascending columns within a step
        user_pos = np.full(M, -1, np.int64)
        user_pos[seg_start[user[order]] + step[order] - first[user[order]]] = np.arange(len(order))
        offsets = np.searchsorted(step[order], np.arange(T + 1)).astype(np.int64)
        vals = [np.ascontiguousarray(np.asarray(v, np.float32)[order]) for v in (xy, velocity, heading)]
        return cls(times, ids, kind, user_class, first_step=first, last_step=last, seg_start=seg_start,
                   xy=vals[0], velocity=vals[1], heading=vals[2], step_offsets=offsets,
                   step_users=np.ascontiguousarray(user[order]), user_pos=user_pos)

    @classmethod
    def from_dense(cls, times: np.ndarray, ids: np.ndarray, kind: np.ndarray, user_class: np.ndarray,
                   xy: np.ndarray, velocity: np.ndarray, heading: np.ndarray) -> TrajectoryStore:
        """A store from dense (T, U, ...) arrays, NaN where a user is absent (the format-1 layout)."""
        xy = np.asarray(xy, np.float32)
        step, user = np.nonzero(~np.isnan(xy[..., 0]))
        return cls.from_samples(times, ids, kind, user_class, step, user, xy[step, user],
                                np.asarray(velocity, np.float32)[step, user], np.asarray(heading, np.float32)[step, user])

    def with_classes(self, user_class: np.ndarray) -> TrajectoryStore:
        """The same trajectories with another ``user_class`` (U,)."""
        return TrajectoryStore(self.times, self.ids, self.kind, user_class, **self._layout())

    def _layout(self) -> dict[str, np.ndarray]:
        return {"first_step": self.first_step, "last_step": self.last_step, "seg_start": self.seg_start,
                "xy": self._xy, "velocity": self._velocity, "heading": self._heading,
                "step_offsets": self.step_offsets, "step_users": self.step_users, "user_pos": self.user_pos}

    # ------------------------------------------------------------------ queries
    @property
    def n_steps(self) -> int:
        return len(self.times)

    @property
    def n_users(self) -> int:
        return len(self.ids)

    @property
    def n_samples(self) -> int:
        """User-samples present (N)."""
        return len(self.step_users)

    @property
    def nbytes(self) -> int:
        """Bytes of every array the store holds (mapped or not)."""
        arrays = [self.times, *(getattr(self, a) for a in _PER_USER), *self._layout().values()]
        return int(sum(a.nbytes for a in arrays))

    @property
    def duration_s(self) -> float:
        return float(self.times[-1] - self.times[0]) if len(self.times) else 0.0

    @property
    def present_count(self) -> np.ndarray:
        """(T,) int64 users present at each step."""
        return np.diff(self.step_offsets)

    def step_index(self, t: float) -> int:
        """The step at time t [s] (nearest sample); TwinError outside the recorded span."""
        k = int(round((t - self.times[0]) / self.dt))
        if not 0 <= k < self.n_steps:
            raise TwinError(f"time {t} s is outside the recorded traffic "
                            f"[{self.times[0]:.0f}, {self.times[-1]:.0f}] s; pick a time inside it")
        return k

    def users_at_step(self, k: int) -> np.ndarray:
        """(n,) int64 columns of the users present at step k, ascending."""
        return self.step_users[self.step_offsets[k]:self.step_offsets[k + 1]]

    def snapshot(self, k: int) -> Snapshot:
        a, b = self.step_offsets[k], self.step_offsets[k + 1]
        idx = self.step_users[a:b]
        return Snapshot(k, float(self.times[k]), idx, self.ids[idx], np.array(self._xy[a:b]),
                        np.array(self._velocity[a:b]), self.kind[idx], self.user_class[idx])

    def at(self, t: float) -> Snapshot:
        """The users present at time t [s]."""
        return self.snapshot(self.step_index(t))

    def velocity_history(self, users: np.ndarray, step: int, H: int) -> tuple[np.ndarray, np.ndarray]:
        """The last H velocity samples up to and including ``step``.

        Returns ``(n, H, 2)`` float32 (oldest first; zeros where the user was not yet present) and
        ``(n,)`` int64 counts of real samples.
        """
        users = np.ascontiguousarray(users, dtype=np.int64)
        hist = np.zeros((len(users), H, 2), dtype=np.float32)
        counts = np.zeros(len(users), dtype=np.int64)
        if len(users):
            velocity_window(self._velocity, self.first_step, self.last_step, self.seg_start, self.user_pos,
                            users, int(step), int(H), hist, counts)
        return hist, counts

    def _step_rows(self, k: Any, users: Any) -> slice | None:
        """The sample rows of step k when ``users`` is ``users_at_step(k)`` itself (that very memory), else None."""
        if not (isinstance(k, (int, np.integer)) and isinstance(users, np.ndarray) and users.dtype == np.int64
                and users.ndim == 1 and users.strides == (8,) and len(users) and -self.n_steps <= k < self.n_steps):
            return None
        k = int(k) % self.n_steps
        i, rem = divmod(users.ctypes.data - self.step_users.ctypes.data, 8)
        a, b = self.step_offsets[k], self.step_offsets[k + 1]
        return slice(a, b) if rem == 0 and i == a and len(users) == b - a else None

    def _gather_key(self, data: np.ndarray, fill: Any, a: Any, b: Any) -> np.ndarray:
        """Index (a, b) on the (T, U) axes with numpy's rules for ints, slices and int/bool arrays."""
        T, U = self.n_steps, self.n_users

        def norm(x: Any, n: int) -> np.ndarray:
            if isinstance(x, slice):
                return np.arange(*x.indices(n))
            if isinstance(x, (int, np.integer)):
                i = int(x) + n if x < 0 else int(x)
                if not 0 <= i < n:
                    raise IndexError(f"index {int(x)} is out of bounds for an axis of {n}")
                return np.array(i, np.int64)
            x = np.asarray(x)
            if x.dtype == bool:
                if x.shape != (n,):
                    raise IndexError(f"boolean index of length {x.shape} on an axis of {n}")
                return np.flatnonzero(x)
            if x.dtype.kind not in "iu":
                raise IndexError("only integers, slices and integer or boolean arrays are valid indices")
            x = x.astype(np.int64, copy=False)
            if x.size:
                if x.min() < 0:
                    x = np.where(x < 0, x + n, x)
                if x.min() < 0 or x.max() >= n:
                    raise IndexError(f"index out of bounds for an axis of {n}")
            return x

        s, u = norm(a, T), norm(b, U)
        if isinstance(a, slice):
            s = s.reshape(s.shape + (1,) * u.ndim)
        elif isinstance(b, slice) and s.ndim:
            s = s.reshape(s.shape + (1,))
        return self._gather(data, fill, s, u)

    def _gather(self, data: np.ndarray | None, fill: Any, s: np.ndarray, u: np.ndarray) -> np.ndarray:
        s, u = np.asarray(s, np.int64), np.asarray(u, np.int64)
        outer = s.ndim == 2 and s.shape[1] == 1 and u.ndim == 1  # view[a:b, users]: every pair
        if outer:
            shape = (len(s), len(u))
        elif s.ndim and u.ndim and s.shape != u.shape:
            shape = np.broadcast_shapes(s.shape, u.shape)
            s, u = np.broadcast_to(s, shape), np.broadcast_to(u, shape)
        else:
            shape = s.shape if s.ndim else u.shape
        src = np.zeros((len(self._xy), 0), np.float32) if data is None else data.reshape(len(data), -1)
        K = int(np.prod(shape))
        out = np.full((K, src.shape[1]), fill, src.dtype)
        ok = np.zeros(K, dtype=bool)
        if K:
            kernel = gather_outer if outer else gather_samples
            kernel(src, self.first_step, self.last_step, self.seg_start, self.user_pos,
                   np.ascontiguousarray(s).reshape(-1), np.ascontiguousarray(u).reshape(-1), out, ok)
        if data is None:  # the presence view
            return ok.reshape(shape)
        return out.reshape(shape + data.shape[1:])

    def count_by_class(self) -> dict[str, int]:
        return {c: int((self.user_class == i).sum()) for i, c in enumerate(CLASSES)}

    def count_by_kind(self) -> dict[str, int]:
        return {k: int((self.kind == i).sum()) for i, k in enumerate(KINDS)}

    def present_by_class(self) -> np.ndarray:
        """(T, 2) int: URLLC and eMBB users present at each step."""
        T = self.n_steps
        step = np.repeat(np.arange(T), self.present_count)
        cls = self.user_class[self.step_users]
        served = cls >= 0
        out = np.bincount(step[served] * 2 + cls[served], minlength=2 * T).reshape(T, 2)
        return out.astype(np.int64)

    def to_dense(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(xy, velocity, heading) as dense (T, U, ...) arrays, NaN where absent (small stores only)."""
        return np.asarray(self.xy), np.asarray(self.velocity), np.asarray(self.heading)

    # ------------------------------------------------------------------ disk
    def save(self, path: Path) -> None:
        """Write an uncompressed .npz atomically (a temporary file renamed into place)."""
        tmp = path.with_name(path.name + ".tmp.npz")
        arrays = {"store_format": np.array([STORE_FORMAT], np.int64), "times": self.times,
                  **{a: getattr(self, a) for a in _PER_USER}, **self._layout()}
        np.savez(tmp, **{k: np.ascontiguousarray(v) for k, v in arrays.items()})
        os.replace(tmp, path)

    @classmethod
    def load(cls, path: Path, hint: str = "NAME") -> TrajectoryStore:
        """Read a store written by :meth:`save`; the sample arrays are memory-mapped (read-only)."""
        try:
            arrays = _read_npz(Path(path))
            if "store_format" not in arrays:
                raise TwinError(f"{path}: trajectories in the older dense layout; rebuild with "
                                f"'twin build {hint} --force'")
            if int(np.asarray(arrays["store_format"])[0]) != STORE_FORMAT:
                raise TwinError(f"{path}: trajectories in store format {int(arrays['store_format'][0])}, this "
                                f"twin reads {STORE_FORMAT}; rebuild with 'twin build {hint} --force'")
            return cls(arrays["times"], *(arrays[a] for a in ("ids", "kind", "user_class")),
                       **{a: arrays[a] for a in ("first_step", "last_step", "seg_start", *_SAMPLES, *_INDEX)})
        except (OSError, KeyError, ValueError, IndexError, EOFError, struct.error, zipfile.BadZipFile,
                zlib.error) as e:
            detail = (str(e).splitlines() or [type(e).__name__])[0][:120] or type(e).__name__
            raise TwinError(f"{path}: unreadable trajectories ({detail}); rebuild with "
                            f"'twin build {hint} --force'") from None

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, TrajectoryStore):
            return NotImplemented
        mine, theirs = self._layout(), other._layout()
        return (np.array_equal(self.times, other.times) and np.array_equal(self.ids, other.ids)
                and np.array_equal(self.kind, other.kind) and np.array_equal(self.user_class, other.user_class)
                and all(np.array_equal(mine[k], theirs[k], equal_nan=k in _SAMPLES) for k in mine))

    __hash__ = None  # type: ignore[assignment]


def _read_npz(path: Path) -> dict[str, np.ndarray]:
    """The members of an uncompressed .npz; the large ones memory-mapped in place, read-only."""
    out: dict[str, np.ndarray] = {}
    with open(path, "rb") as f, zipfile.ZipFile(f) as z:
        if "store_format.npy" not in z.namelist():
            return out  # an older layout: the caller says so without reading it
        for info in z.infolist():
            name = info.filename.removesuffix(".npy")
            if info.compress_type != zipfile.ZIP_STORED or name not in _MAPPED:
                with z.open(info) as m:
                    out[name] = np.lib.format.read_array(m, allow_pickle=False)
                continue
            f.seek(info.header_offset)
            head = f.read(30)
            if head[:4] != b"PK\x03\x04":
                raise ValueError(f"member {name} has no local header")
            n, e = struct.unpack("<HH", head[26:30])
            f.seek(info.header_offset + 30 + n + e)
            version = np.lib.format.read_magic(f)
            if version not in ((1, 0), (2, 0)):
                raise ValueError(f"member {name} has npy format {version}")
            read_header = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                           else np.lib.format.read_array_header_2_0)
            shape, fortran, dtype = read_header(f)
            if fortran or dtype.hasobject:
                raise ValueError(f"member {name} is not a plain C-ordered array")
            offset = f.tell()
            size = int(np.prod(shape)) * dtype.itemsize
            if offset + size > info.header_offset + 30 + n + e + info.file_size:
                raise ValueError(f"member {name} is shorter than its header says")
            out[name] = (np.asarray(np.memmap(path, dtype=dtype, mode="r", offset=offset, shape=shape))
                         if size else np.zeros(shape, dtype))
    return out
