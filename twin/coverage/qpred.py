"""The q_pred sources: where the coverage check's predictions of the users' end positions come from.

Every source answers ``advance(step, users) -> Prediction``: a
:class:`twin.coverage.proposals.GaussianMixture` of end positions over Delta t and the radius of
each user's mobility disc C. :class:`ConstantVelocity` needs no model; :class:`MdnTable` holds
the LSTM-MDN's predictions, computed once per decision phase by :class:`MdnTracker`.

One rule for every caller (``planning.pis_estimator``, :func:`q_pred_source`): ``"auto"`` uses
the LSTM-MDN when ``<bundle>/predictor.pt`` loads for the scenario, else constant velocity with
one notice line; ``"mdn"`` requires the checkpoint; ``"builtin"`` is constant velocity with the
fixed allocation (round(alpha N) draws from q_pred, the rest from U(C)); ``"coverage"`` is
constant velocity with a component drawn per sample, as ``twin verify`` draws.
"""

from __future__ import annotations

import hashlib
import logging
import os
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from twin.coverage.proposals import GaussianMixture, constant_velocity
from twin.coverage.region import mobility_radius
from twin.errors import TwinError

ENGINES = ("auto", "mdn", "builtin", "coverage")
"""``planning.pis_estimator`` values (module doc)."""
TABLE_BYTES = 512 * 2**20
"""The most memory an :class:`MdnTable` keeps; beyond it, the phase used longest ago is dropped
(and computed again when asked for)."""
log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Prediction:
    """q_pred for m users: ``mixture`` (m rows, end positions over Delta t, world frame [m]) and
    ``radius`` (m,) [m], the radius of each user's mobility disc C."""

    mixture: GaussianMixture
    radius: np.ndarray

    def __len__(self) -> int:
        return len(self.radius)

    def take(self, index: Any) -> Prediction:
        i = np.asarray(index, dtype=np.int64)
        return Prediction(self.mixture.take(i), self.radius[i])


class ConstantVelocity:
    """q_pred without a trained model: one Gaussian at u + v Delta t / 2 with standard deviation
    r / 3 (:func:`twin.coverage.proposals.constant_velocity`), r = max(|v| Delta t,
    ``min_radius_m``) from the user's velocity at the step, which is also C's radius.

    Args:
        store: the scenario's TrajectoryStore.
        interval_s: Delta t [s].
        min_radius_m: C's radius floor [m].
    """

    name = "constant-velocity"

    def __init__(self, store: Any, interval_s: float, min_radius_m: float) -> None:
        self.store, self.interval_s, self.min_radius_m = store, float(interval_s), float(min_radius_m)

    def reset(self) -> None:
        """No state."""

    def advance(self, step: int, users: np.ndarray) -> Prediction:
        """The prediction for ``users`` (store columns) at store step ``step``."""
        xy = self.store.xy[step, users].astype(np.float64)
        v = self.store.velocity[step, users].astype(np.float64)
        r = np.maximum(np.sqrt((v * v).sum(1)) * self.interval_s, self.min_radius_m)
        return Prediction(constant_velocity(xy, v, self.interval_s, self.min_radius_m), r)


class MdnTracker:
    """The LSTM-MDN's streaming state for the URLLC users of an episode.

    At each decision step the users present are advanced once (one batched call); a user not
    advanced at the previous decision step (new in the window, or every user after ``reset``)
    is first replayed over all its earlier decision steps (as ``StreamingPredictor.warm``; as in training,
    each sequence starts at the user's first decision step); users that left are dropped. No
    randomness. C's radius is :func:`twin.coverage.region.mobility_radius` of the speeds fed in.

    Args:
        predictor: the loaded :class:`twin.coverage.predictor.Predictor`.
        store: the scenario's TrajectoryStore.
        stride: store steps per decision step.
        interval_s, min_radius_m: Delta t [s] and C's radius floor [m].
    """

    name = "lstm-mdn"

    def __init__(self, predictor: Any, store: Any, stride: int, interval_s: float, min_radius_m: float) -> None:
        from twin.coverage.predictor import StreamingPredictor

        self.predictor, self.store, self.stride = predictor, store, int(stride)
        self.interval_s, self.min_radius_m = float(interval_s), float(min_radius_m)
        self.stream = StreamingPredictor(predictor, store.n_users, stride)
        self.tracked = np.zeros(0, np.int64)
        self._present = np.zeros(store.n_users, dtype=bool)  # scratch, all False between calls

    def reset(self) -> None:
        """Forget every user (a new window)."""
        self.stream.last[self.tracked] = -(10**9)
        self.tracked = np.zeros(0, np.int64)

    def advance(self, step: int, users: np.ndarray) -> Prediction:
        """The prediction for ``users`` (store columns) at store step ``step``; each user's state
        moves on once. Short histories are padded with the first sample (their maximum speed,
        C's radius, is unchanged)."""
        from twin.coverage.predictor import VEL_SCALE, features

        users = np.asarray(users, np.int64)
        st, s = self.stream, self.stride
        flag = self._present
        flag[users] = True
        st.last[self.tracked[~flag[self.tracked]]] = -(10**9)  # drop users that left
        flag[users] = False
        self.tracked = users
        if len(users) == 0:
            k = self.predictor.components
            return Prediction(GaussianMixture(np.zeros((0, k)), np.zeros((0, k, 2)), np.ones((0, k, 2))), np.zeros(0))
        # users carried on from the last decision step, or whose first decision step is this one,
        # continue (or start from zero) in the single batched call below; users with unseen
        # history (every user at reset, a user back after a gap) are replayed up to step - stride
        cont = (st.last[users] == step - s) | (self.store.first_step[users] > step - s)
        if not cont.all():
            self._replay(step, users[~cont])
        x, _ = features(self.store, users, step, self.predictor.history)
        h, c = st.h[:, users], st.c[:, users]
        fresh = st.last[users] != step - s
        h[:, fresh] = 0.0
        c[:, fresh] = 0.0
        params, h, c = self.predictor.step_numpy(x, h, c)
        st.h[:, users], st.c[:, users], st.last[users] = h, c, step
        xy = x.reshape(len(users), -1, 2)
        speeds = np.sqrt((xy * xy).sum(-1), dtype=np.float64) * VEL_SCALE
        centers = self.store.xy[step, users].astype(np.float64)
        return Prediction(params.proposal(centers), mobility_radius(speeds, self.interval_s, self.min_radius_m))

    def _replay(self, step: int, users: np.ndarray) -> None:
        """Advance ``users`` through their decision steps before ``step`` (from each one's first
        decision step), one batched call per decision step."""
        s = self.stride
        first = self.store.first_step[users]
        start = step - s * ((step - first) // s)  # each user's first decision step (<= step - s here)
        for k in range(int(start.min()), step, s):
            self.stream.advance(self.store, k, users[start <= k], head=False)  # the state only


class MdnTable:
    """The LSTM-MDN's q_pred of every URLLC user at every store step, computed once per decision
    phase and looked up after.

    The traffic is replayed and does not depend on the UAVs, so neither does q_pred: the
    prediction for user u at step t is the LSTM run over u's decision steps (t, t - stride, ...)
    from its first one, the same in every episode that reaches (u, t). A phase (the store steps
    t = phase (mod stride)) is computed on first use by one :class:`MdnTracker` that streams
    through the whole store, so a window sees the users' whole history,
    and an env step looks its predictions up instead of running the LSTM (docs/PLANNING.md).
    At most ``max_bytes`` are kept (least recently used phases dropped first).

    With ``cache`` (a file path) the phases are read from it when it holds them, and once every
    phase has been computed the file is written (a temporary name renamed into place): the next
    process on the same bundle, predictor and stride starts with the table. A damaged file is
    computed again and replaced; a folder that cannot be written costs the write only.

    Args: as :class:`MdnTracker`; the users asked for at a step are the URLLC users present
    there (``store.users_at_step``, class 0), in the store's order, or any subset of them.
    """

    name = "lstm-mdn"
    FIELDS = ("offsets", "users", "weights", "means", "sigmas", "radius")

    def __init__(self, predictor: Any, store: Any, stride: int, interval_s: float, min_radius_m: float,
                 max_bytes: int = TABLE_BYTES, cache: Any = None) -> None:
        self.predictor, self.store, self.stride = predictor, store, int(stride)
        self.interval_s, self.min_radius_m = float(interval_s), float(min_radius_m)
        self.max_bytes = int(max_bytes)
        self.cache = None if cache is None else Path(cache)
        self._phases: dict[int, dict[str, np.ndarray]] = {}  # in use order
        self._file: Any = None  # the open cache file (np.load), when it has every phase
        self.built = 0
        """Phases computed so far (again after a drop); phases read from the cache do not count."""

    def reset(self) -> None:
        """Nothing to forget: the table holds every window."""

    def build(self) -> None:
        """Every phase now (as many as fit in ``max_bytes``), e.g. before timing steps."""
        for phase in range(self.n_phases):
            self._phase(phase)

    @property
    def n_phases(self) -> int:
        return min(self.stride, self.store.n_steps)

    def urllc_at(self, step: int) -> np.ndarray:
        """The URLLC users present at store step ``step`` (store columns, the store's order)."""
        idx = self.store.users_at_step(int(step))
        return idx[self.store.user_class[idx] == 0]

    def _compute(self, phase: int) -> dict[str, np.ndarray]:
        tracker = MdnTracker(self.predictor, self.store, self.stride, self.interval_s, self.min_radius_m)
        parts: dict[str, list[np.ndarray]] = {k: [] for k in self.FIELDS[1:]}
        for t in range(phase, self.store.n_steps, self.stride):
            users = self.urllc_at(t)
            p = tracker.advance(t, users)
            for k, v in zip(self.FIELDS[1:], (users, p.mixture.weights, p.mixture.means, p.mixture.sigmas,
                                                 p.radius)):
                parts[k].append(v)
        out = {k: np.concatenate(v) for k, v in parts.items()}
        out["offsets"] = np.concatenate([[0], np.cumsum([len(u) for u in parts["users"]])]).astype(np.int64)
        self.built += 1
        return out

    def _read(self, phase: int) -> dict[str, np.ndarray] | None:
        """The phase from the cache file, or None (no file, or a damaged one: logged)."""
        if self.cache is None or not self.cache.is_file():
            return None
        try:
            if self._file is None:
                self._file = np.load(self.cache, allow_pickle=False)
            d = {k: self._file[f"p{phase}_{k}"] for k in self.FIELDS}
            self._check(phase, d)
            return d
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, zlib.error) as e:
            log.warning("%s: damaged q_pred table (%s); computing it again", self.cache, str(e)[:80])
            self._file = None
            self.cache.unlink(missing_ok=True)
            return None

    def _check(self, phase: int, d: dict[str, np.ndarray]) -> None:
        """ValueError unless ``d`` is a phase of this store: one offsets row per step of the phase,
        rising from 0 to the number of rows that every other field has."""
        off, n = d["offsets"], len(d["users"])
        steps = len(range(phase, self.store.n_steps, self.stride))
        if (off.ndim != 1 or len(off) != steps + 1 or off[0] != 0 or off[-1] != n or (np.diff(off) < 0).any()
                or any(len(d[k]) != n for k in self.FIELDS[1:])
                or (n and (d["users"].min() < 0 or d["users"].max() >= self.store.n_users))):
            raise ValueError(f"phase {phase} does not fit this traffic")

    def _write(self) -> None:
        """Every phase into the cache file, atomically, once all are in memory and none came from it."""
        if self.cache is None or self.cache.is_file() or len(self._phases) < self.n_phases:
            return
        tmp = self.cache.with_name(f"{self.cache.name}.{os.getpid()}.tmp")
        try:
            with open(tmp, "wb") as f:
                np.savez(f, **{f"p{ph}_{k}": v for ph, d in self._phases.items() for k, v in d.items()})
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, self.cache)
        except OSError as e:
            log.info("q_pred table not cached at %s: %s", self.cache, e)
            tmp.unlink(missing_ok=True)

    def _phase(self, phase: int) -> dict[str, np.ndarray]:
        d = self._phases.pop(phase, None)  # popped and put back: the dict's order is the use order
        fresh = False
        if d is None:
            d = self._read(phase)
            fresh = d is None
            if fresh:
                d = self._compute(phase)
            for v in d.values():  # a caller writing into a mixture would change every later episode
                v.flags.writeable = False
            size = sum(v.nbytes for v in d.values())
            while self._phases and sum(v.nbytes for x in self._phases.values() for v in x.values()) + size \
                    > self.max_bytes:
                self._phases.pop(next(iter(self._phases)))
        self._phases[phase] = d
        if fresh:
            self._write()
        return d

    def advance(self, step: int, users: np.ndarray) -> Prediction:
        """The prediction for ``users`` (store columns) at store step ``step``."""
        step = int(step)
        d = self._phase(step % self.stride)
        k = step // self.stride
        lo, hi = int(d["offsets"][k]), int(d["offsets"][k + 1])
        have = d["users"][lo:hi]
        users = np.asarray(users, np.int64)
        if len(users) == len(have) and np.array_equal(users, have):
            pos: Any = slice(lo, hi)
        else:
            at = np.minimum(np.searchsorted(have, users), max(len(have) - 1, 0))
            if len(users) and (len(have) == 0 or not np.array_equal(have[at], users)):
                raise TwinError(f"q_pred at step {step}: users {users[~np.isin(users, have)][:3].tolist()} are not "
                                "URLLC users present there; ask for users the traffic store has at that step")
            pos = lo + at
        return Prediction(GaussianMixture(d["weights"][pos], d["means"][pos], d["sigmas"][pos]), d["radius"][pos])


def q_pred_source(scenario: Any, choice: str, stride: int) -> tuple[str, ConstantVelocity | MdnTable]:
    """(engine that runs, q_pred source) for ``planning.pis_estimator = choice`` (module doc)."""
    from twin.coverage.predictor import auto_predictor, checkpoint_file, load_predictor

    if choice not in ENGINES:
        raise TwinError(f"planning.pis_estimator = {choice!r} is not an estimator; use one of {', '.join(ENGINES)}")
    cfg = scenario.config
    dt, r_min = float(cfg.uavs.decision_interval_s), float(cfg.coverage.min_radius_m)
    cv = ConstantVelocity(scenario.traffic, dt, r_min)
    if choice in ("builtin", "coverage"):
        return choice, cv
    name = cfg.name
    path = checkpoint_file(scenario)
    if choice == "mdn":
        if not path.is_file():
            raise TwinError(f"no trained predictor for scenario {name}; run 'twin train-predictor {name}' first")
        pred = load_predictor(path, scenario=scenario, hint=name)
    else:
        pred, notice = auto_predictor(path, scenario, name)
        if pred is None:
            log.warning("pis_estimator auto: %s", notice)
            return "builtin", cv
    return "mdn", MdnTable(pred, scenario.traffic, stride, dt, r_min, cache=table_file(path, stride, dt, r_min))


TABLE_FORMAT = 1
"""Bumped when what an :class:`MdnTable` holds or how it is computed changes (old files are then
not read)."""


def table_file(checkpoint: Path, stride: int, interval_s: float, min_radius_m: float) -> Path:
    """Where the q_pred table of ``checkpoint`` (a bundle's predictor.pt) at this stride, Delta t
    and radius floor is cached: beside it, named by a digest of all of them."""
    h = hashlib.sha256(Path(checkpoint).read_bytes())
    h.update(repr((TABLE_FORMAT, int(stride), float(interval_s), float(min_radius_m))).encode())
    return Path(checkpoint).with_name(f"q-pred-table-{h.hexdigest()[:16]}.npz")


__all__ = ["ENGINES", "TABLE_BYTES", "TABLE_FORMAT", "ConstantVelocity", "MdnTable", "MdnTracker", "Prediction",
           "q_pred_source", "table_file"]
