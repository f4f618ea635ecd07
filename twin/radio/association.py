"""User-UAV association, per-UAV load and per-user rate.

Rule: each user joins the UAV with the highest SNR among those within range (ties: the lowest
UAV index); a user with no UAV in range (or whose best SNR is below ``min_snr_db``) is unserved
(``uav = -1``, rate 0). Each UAV shares its bandwidth B equally among the users it serves
(OFDMA, orthogonal resource blocks, no interference), so a served user's rate is
``(B / load) log2(1 + SNR)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from twin.errors import TwinError


@dataclass(frozen=True)
class Association:
    """The result of :func:`associate` for n users and m UAVs.

    Attributes:
        uav: (n,) int, the serving UAV's index, -1 = unserved.
        rate_bps: (n,) float64 [bit/s], 0 for unserved users.
        load: (m,) int, users served by each UAV.
        snr_db: (n,) float64 [dB], SNR of the serving link (-inf for unserved users).
    """

    uav: np.ndarray
    rate_bps: np.ndarray
    load: np.ndarray
    snr_db: np.ndarray


def associate(snr_db: np.ndarray, in_range: np.ndarray, bandwidth_hz: float,
              min_snr_db: float = -np.inf) -> Association:
    """Associate users to UAVs by best in-range SNR.

    Args:
        snr_db: (n, m) SNR [dB] of user i from UAV j (``Channel.snr_db``).
        in_range: (n, m) bool, UAV j within range of user i (``Channel.in_range``).
        bandwidth_hz: each UAV's bandwidth [Hz], shared equally among its users.
        min_snr_db: links below this SNR [dB] are not eligible.
    """
    snr = np.asarray(snr_db, dtype=np.float64)
    ok = np.asarray(in_range, dtype=bool)
    if snr.ndim != 2 or ok.shape != snr.shape:
        raise TwinError(f"snr_db {snr.shape} and in_range {ok.shape} must both be (users, UAVs); pass them so")
    if np.isnan(snr).any():
        raise TwinError("snr_db contains NaN; check user and UAV positions")
    if not bandwidth_hz > 0:
        raise TwinError(f"bandwidth_hz = {bandwidth_hz} must be > 0; give a positive bandwidth")
    n, m = snr.shape
    eligible = ok & (snr >= min_snr_db)
    masked = np.where(eligible, snr, -np.inf)
    served = eligible.any(axis=1) if m else np.zeros(n, dtype=bool)
    uav = np.where(served, masked.argmax(axis=1) if m else 0, -1).astype(np.int64)
    load = np.bincount(uav[served], minlength=m).astype(np.int64)
    best = np.where(served, masked[np.arange(n), np.maximum(uav, 0)] if m else -np.inf, -np.inf)
    rate = np.zeros(n)
    if served.any():
        s = best[served]
        rate[served] = bandwidth_hz / load[uav[served]] * np.log2(1.0 + np.power(10.0, s / 10.0))
    return Association(uav=uav, rate_bps=rate, load=load, snr_db=best)
