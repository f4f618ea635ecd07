"""Picking URLLC and eMBB users from the SUMO population; a user keeps its class for life."""

from __future__ import annotations

import logging

import numpy as np

from twin.config import UsersConfig
from twin.traffic.store import EMBB, KINDS, NONE, URLLC, TrajectoryStore

log = logging.getLogger(__name__)


def assign_classes(store: TrajectoryStore, cfg: UsersConfig, dt_s: float,
                   rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Fill cfg.urllc and cfg.embb slots at every step; a user keeps its class over its whole stay.

    Walking through the steps in order, whenever fewer users of a class are present than the
    config asks for, users are drawn from those present that have no class yet and are of an
    eligible kind: the newest arrivals first (ties in random order from ``rng``), preferring users
    who stay at least ``min_presence_s`` more. A user is taken only if adding it keeps the class
    at or under its target over the user's whole stay, past and future, so the count never
    overshoots. URLLC slots are filled first. When the demand has too few candidates the slots
    stay empty: the shortfall is returned per step.

    Returns ``user_class`` (U,) int8 and ``shortfall`` (T, 2) int (URLLC, eMBB missing per step).
    """
    T, U, kind = store.n_steps, store.n_users, store.kind
    user_class = np.full(U, NONE, dtype=np.int8)
    first, last = store.first_step, store.last_step
    min_steps = int(np.ceil(cfg.min_presence_s / dt_s))
    eligible = {URLLC: np.isin(kind, [KINDS.index(k) for k in cfg.urllc_kinds]),
                EMBB: np.isin(kind, [KINDS.index(k) for k in cfg.embb_kinds])}
    want = {URLLC: cfg.urllc, EMBB: cfg.embb}
    counts = np.zeros((2, T), dtype=np.int64)
    tiebreak = rng.permutation(U)
    for k in range(T):
        here = store.users_at_step(k)  # ascending columns
        for c in (URLLC, EMBB):
            need = want[c] - counts[c, k]
            if need <= 0:
                continue
            cand = here[(user_class[here] == NONE) & eligible[c][here]]
            if not len(cand):
                continue
            stays = (last[cand] - k) >= min_steps
            order = np.lexsort((tiebreak[cand], -first[cand], ~stays))  # stayers, newest, random
            for u in cand[order]:
                a, b = first[u], last[u] + 1
                if counts[c, a:b].max() < want[c]:
                    user_class[u] = c
                    counts[c, a:b] += 1
                    need -= 1
                    if need == 0:
                        break
    shortfall = np.stack([want[URLLC] - counts[URLLC], want[EMBB] - counts[EMBB]], axis=1)
    if shortfall.any():
        worst = shortfall.max(0)
        log.info("demand too thin: up to %d URLLC and %d eMBB slots empty at some steps "
                    "(raise the demand rates or lower users.urllc / users.embb)", worst[0], worst[1])
    return user_class, shortfall
