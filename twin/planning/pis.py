"""The LSTM-MDN q_pred for the env's PIS coverage check (paper Algorithms 1 and 2).

``planning.pis_estimator`` picks the engine:

- ``"auto"`` (default; ``twin verify`` follows the same rule): ``"mdn"`` when
  ``<bundle>/predictor.pt`` loads for the scenario (same bundle, H = ``coverage.history``,
  K = ``coverage.components``, Delta t), else ``"builtin"`` with one notice line;
- ``"mdn"``: the trained predictor, a TwinError when there is none;
- ``"builtin"`` / ``"coverage"``: the constant-velocity Gaussian (env.CoverageCheck).

The env records the engine that ran as ``env.pis_estimator`` (and ``info["pis_mdn"]`` = 1.0 when
it is the MDN, in every step's info).

:class:`MdnTracker` keeps one :class:`twin.coverage.predictor.StreamingPredictor` state per URLLC
user of the episode: at each decision step the users present are advanced once (all in one
batched call, with their velocity samples up to the step); a user not advanced at the previous
decision step (new in the window, or every user at reset) is warmed from its whole history
(``StreamingPredictor.warm``, as in training, where each sequence starts at the user's first
decision step); users that left are dropped. No randomness: rollouts stay deterministic for a seed.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np

from twin.errors import TwinError

ENGINES = ("auto", "mdn", "builtin", "coverage")
CHECKPOINT_NAME = "predictor.pt"
WARM_STEPS: int | None = 12
"""Replay at most this many decision steps (120 s at Delta t = 10 s) of a user's unseen history at
reset (None: all of it, as StreamingPredictor.warm); docs/PLANNING.md has the measured deviation."""
log = logging.getLogger(__name__)


def checkpoint_file(scenario: Any) -> Path:
    """``<bundle>/predictor.pt`` (what ``twin train-predictor`` writes)."""
    return Path(scenario.folder) / CHECKPOINT_NAME


def resolve_estimator(scenario: Any, choice: str, mode: str) -> tuple[str, Any]:
    """(engine that runs, Predictor or None) for ``planning.pis_estimator = choice``.

    In ``snapshot`` mode nothing is estimated: ("none", None), no checkpoint is read.
    """
    if choice not in ENGINES:
        raise TwinError(f"planning.pis_estimator = {choice!r}: use one of {', '.join(ENGINES)}")
    if mode == "snapshot":
        return "none", None
    if choice in ("builtin", "coverage"):
        return choice, None
    name = scenario.config.name
    path = checkpoint_file(scenario)
    if choice == "mdn" and not path.is_file():
        raise TwinError(f"no trained predictor for scenario {name}; run 'twin train-predictor {name}' first")
    try:
        from twin.coverage.predictor import auto_predictor, load_predictor
    except ModuleNotFoundError:
        if choice == "mdn":
            raise TwinError("planning.pis_estimator = 'mdn' needs twin.coverage (torch); use 'builtin'") from None
        log.warning("pis_estimator auto: twin.coverage (torch) is not installed: q_pred is constant velocity")
        return "builtin", None
    if choice == "mdn":
        return "mdn", load_predictor(path, scenario=scenario, hint=name)
    pred, notice = auto_predictor(path, scenario, name)  # the rule twin verify follows
    if pred is None:
        log.warning("pis_estimator auto: %s", notice)
        return "builtin", None
    return "mdn", pred


class MdnTracker:
    """Streaming LSTM-MDN state for the URLLC users of an episode (module doc).

    Args:
        predictor: the loaded :class:`twin.coverage.predictor.Predictor`.
        store: the scenario's TrajectoryStore.
        stride: store steps per decision step.
    """

    def __init__(self, predictor: Any, store: Any, stride: int) -> None:
        from twin.coverage.predictor import StreamingPredictor

        self.predictor, self.store, self.stride = predictor, store, int(stride)
        self.stream = StreamingPredictor(predictor, store.n_users, stride)
        self.tracked = np.zeros(0, np.int64)
        self._present = np.zeros(store.n_users, dtype=bool)  # scratch, all False between calls

    def reset(self) -> None:
        """Forget every user (a new window)."""
        self.stream.last[self.tracked] = -(10**9)
        self.tracked = np.zeros(0, np.int64)

    def advance(self, step: int, users: np.ndarray) -> tuple[Any, np.ndarray]:
        """(MixtureParams, speeds) for ``users`` (store columns) at store step ``step``: the
        predicted displacement mixtures over Delta t (world frame) and the (m, H) speeds [m/s] of
        the velocity samples fed in (short histories padded with the first sample, which leaves
        their maximum, the mobility radius, unchanged). Each user's state moves on once."""
        from twin.coverage.predictor import VEL_SCALE, MixtureParams, features

        users = np.asarray(users, np.int64)
        st, s = self.stream, self.stride
        flag = self._present
        flag[users] = True
        st.last[self.tracked[~flag[self.tracked]]] = -(10**9)  # drop users that left
        flag[users] = False
        self.tracked = users
        if len(users) == 0:
            k, hh = self.predictor.components, self.predictor.history
            return MixtureParams(np.zeros((0, k)), np.zeros((0, k, 2)), np.zeros((0, k, 2))), np.zeros((0, hh))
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
        return params, speeds

    def _replay(self, step: int, users: np.ndarray) -> None:
        """Advance ``users`` through their decision steps before ``step`` (from each one's first
        decision step, at most ``WARM_STEPS`` of them), one batched call per decision step."""
        s = self.stride
        first = self.store.first_step[users]
        start = step - s * ((step - first) // s)  # each user's first decision step (<= step - s here)
        if WARM_STEPS is not None:
            start = np.maximum(start, step - s * WARM_STEPS)
        for k in range(int(start.min()), step, s):
            self.stream.advance(self.store, k, users[start <= k], head=False)  # the state only


__all__ = ["ENGINES", "MdnTracker", "checkpoint_file", "resolve_estimator"]
