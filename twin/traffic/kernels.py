"""Compiled gathers over the store's per-user segments (checked bit for bit against the dense
layout in tests/traffic/test_store.py)."""

from __future__ import annotations

import numpy as np

from twin.jit import compiled


@compiled
def sample_of(first: np.ndarray, last: np.ndarray, seg_start: np.ndarray, user_pos: np.ndarray, u: int,
              s: int) -> int:
    """Row of user ``u``'s sample at step ``s`` in the sample arrays, -1 where it is absent then."""
    f = first[u]
    if f < 0 or s < f or s > last[u]:
        return -1
    return user_pos[seg_start[u] + s - f]


@compiled
def gather_samples(data: np.ndarray, first: np.ndarray, last: np.ndarray, seg_start: np.ndarray,
                   user_pos: np.ndarray, steps: np.ndarray, users: np.ndarray, out: np.ndarray,
                   ok: np.ndarray) -> None:
    """out[i] = data[sample of users[i] at steps[i]] and ok[i] = True where that user is present.

    data (N, C); first, last, seg_start (U,) int64; user_pos (M,) int64; steps, users (K,) or (1,)
    int64 (a length-1 array stands for all K); out (K, C) prefilled with the absent value; ok (K,)
    bool prefilled False.
    """
    C = data.shape[1]
    ds, du = int(len(steps) > 1), int(len(users) > 1)
    for i in range(len(out)):
        p = sample_of(first, last, seg_start, user_pos, users[i * du], steps[i * ds])
        if p < 0:
            continue
        for c in range(C):
            out[i, c] = data[p, c]
        ok[i] = True


@compiled
def velocity_window(vel: np.ndarray, first: np.ndarray, last: np.ndarray, seg_start: np.ndarray,
                    user_pos: np.ndarray, users: np.ndarray, step: int, H: int, hist: np.ndarray,
                    counts: np.ndarray) -> None:
    """hist[i, H - 1 - (step - s)] = velocity of users[i] at s for s in (step - H, step]; counts[i] samples.

    vel (N, 2) float32; hist (n, H, 2) float32 prefilled 0; counts (n,) int64.
    """
    for i in range(len(users)):
        u = users[i]
        f = first[u]
        if f < 0:
            continue
        c = 0
        for s in range(max(step - H + 1, f, 0), min(step, last[u]) + 1):
            p = user_pos[seg_start[u] + s - f]
            if p >= 0:
                j = H - 1 - (step - s)
                hist[i, j, 0] = vel[p, 0]
                hist[i, j, 1] = vel[p, 1]
                c += 1
        counts[i] = c


@compiled
def gather_outer(data: np.ndarray, first: np.ndarray, last: np.ndarray, seg_start: np.ndarray,
                 user_pos: np.ndarray, steps: np.ndarray, users: np.ndarray, out: np.ndarray,
                 ok: np.ndarray) -> None:
    """:func:`gather_samples` on every (step, user) pair: out and ok (S * n, ...) in step-major order."""
    C, n = data.shape[1], len(users)
    for r in range(len(steps)):  # step-major: one step's samples are one contiguous block
        s = steps[r]
        for j in range(n):
            p = sample_of(first, last, seg_start, user_pos, users[j], s)
            if p < 0:
                continue
            i = r * n + j
            for c in range(C):
                out[i, c] = data[p, c]
            ok[i] = True
