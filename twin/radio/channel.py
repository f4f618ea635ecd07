"""The 73 GHz air-to-ground channel (paper Sec. II, Simulation Parameters table).

Per link (user j, UAV i), with d the 3D distance [m]:

- path loss ``PL(d) = alpha + 10 beta log10(d)`` [dB], (alpha, beta) for LoS or NLoS;
- log-normal shadowing: ``PL += N(0, sigma^2)`` [dB], sigma for LoS or NLoS;
- received power ``P = P_tx + G_tx + G_rx - PL`` [dBm];
- small-scale power gain ``|g|^2`` with mean 1: Rician with factor K under LoS, Rayleigh
  (exponential) under NLoS;
- noise ``N = N0 + 10 log10(B) + NF`` [dBm] over the UAV's whole bandwidth B;
- ``SNR = P |g|^2 / N``; rate ``B_user log2(1 + SNR)``.

Randomness is explicit: ``snr_db(..., rng=None)`` draws nothing (the mean channel); with a
``numpy.random.Generator`` it draws shadowing and fading where the config switches them on.
Distances below ``MIN_DISTANCE_M`` are clamped to it (the log-distance model's 1 m reference).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from twin.errors import TwinError
from twin.jit import compiled

MIN_DISTANCE_M = 1.0
"""Distances are clamped to at least this [m] (the path-loss model's reference distance)."""

_FIELDS = ("carrier_ghz", "tx_power_dbm", "tx_gain_dbi", "rx_gain_dbi", "bandwidth_mhz",
           "noise_figure_db", "noise_psd_dbm_hz", "los_alpha_db", "los_beta", "los_sigma_db",
           "nlos_alpha_db", "nlos_beta", "nlos_sigma_db", "rician_k", "range_m", "user_height_m",
           "shadowing", "fading")


def pairwise_distance(users_xyz: np.ndarray, uavs_xyz: np.ndarray) -> np.ndarray:
    """(n, m) 3D distances [m] between users (n, 3) and UAVs (m, 3)."""
    diff = np.asarray(users_xyz, dtype=np.float64)[:, None, :] - np.asarray(uavs_xyz, dtype=np.float64)[None, :, :]
    return np.sqrt(np.einsum("nmk,nmk->nm", diff, diff))


LINK_DRAWS = 1 << 16
LINK_SEED = 20251223
"""The draws and seed of :meth:`Channel.los_link_probability`'s table of shadowing plus fading."""


class Channel:
    """The channel for one radio config (``twin.config.RadioConfig`` or any object with its fields)."""

    def __init__(self, radio: Any) -> None:
        missing = [f for f in _FIELDS if not hasattr(radio, f)]
        if missing:
            raise TwinError(f"radio config lacks {', '.join(missing)}; use twin.config.RadioConfig")
        self.radio = radio
        if not radio.bandwidth_mhz > 0:
            raise TwinError(f"radio.bandwidth_mhz = {radio.bandwidth_mhz} must be > 0; set a positive bandwidth")
        self.bandwidth_hz = float(radio.bandwidth_mhz) * 1e6
        self.noise_dbm = float(radio.noise_psd_dbm_hz + 10.0 * math.log10(self.bandwidth_hz) + radio.noise_figure_db)
        self.eirp_dbm = float(radio.tx_power_dbm + radio.tx_gain_dbi + radio.rx_gain_dbi)
        self._x_sorted: np.ndarray | None = None

    def path_loss_db(self, d: Any, los: Any) -> np.ndarray:
        """Mean path loss [dB] at distance ``d`` [m] (any shape), LoS where ``los`` (broadcast)."""
        r = self.radio
        d = np.maximum(np.asarray(d, dtype=np.float64), MIN_DISTANCE_M)
        los = np.asarray(los, dtype=bool)
        alpha = np.where(los, r.los_alpha_db, r.nlos_alpha_db)
        beta = np.where(los, r.los_beta, r.nlos_beta)
        return alpha + 10.0 * beta * np.log10(d)

    def in_range(self, users_xyz: np.ndarray, uavs_xyz: np.ndarray) -> np.ndarray:
        """(n, m) bool: 3D distance <= ``range_m``."""
        return pairwise_distance(users_xyz, uavs_xyz) <= self.radio.range_m

    def snr_db(self, users_xyz: np.ndarray, uavs_xyz: np.ndarray, los: np.ndarray,
               rng: np.random.Generator | None = None) -> np.ndarray:
        """(n, m) SNR [dB] of every user (n, 3) [m] from every UAV (m, 3) [m].

        ``los`` is (n, m) bool (from ``LosEngine.visible_pairs``). With ``rng`` shadowing and
        fading are drawn (where the config enables them); without, the mean channel. A deep fade
        gives a very low but finite SNR (|g|^2 is floored at 1e-30).
        """
        users = np.asarray(users_xyz, dtype=np.float64).reshape(-1, 3)
        uavs = np.asarray(uavs_xyz, dtype=np.float64).reshape(-1, 3)
        if not (np.isfinite(users).all() and np.isfinite(uavs).all()):
            raise TwinError("user or UAV positions contain NaN/inf; drop absent users before computing SNR")
        los = np.asarray(los, dtype=bool)
        if los.shape != (len(users), len(uavs)):
            raise TwinError(f"los has shape {los.shape}, expected {(len(users), len(uavs))}; "
                            "pass visible_pairs(users, uavs)")
        r = self.radio
        shape = los.shape
        # the draws, in this order: shadowing N(0, 1) (n, m), then fading's x and y (n, m) each
        shadow = rng.standard_normal(shape) if rng is not None and r.shadowing else None
        fade = (rng.standard_normal(shape), rng.standard_normal(shape)) if rng is not None and r.fading else None
        return _snr_db(users, uavs, los, shadow, fade, r, self.eirp_dbm - self.noise_dbm)

    def rate_bps(self, snr_db: Any, load: Any = 1) -> np.ndarray:
        """Rate [bit/s] ``(B / load) log2(1 + SNR)``: the UAV's bandwidth B shared equally among
        the ``load`` users it serves (OFDMA). ``load`` broadcasts against ``snr_db``."""
        load = np.maximum(np.asarray(load, dtype=np.float64), 1.0)
        return self.bandwidth_hz / load * np.log2(1.0 + np.power(10.0, np.asarray(snr_db, dtype=np.float64) / 10.0))

    def snr_max_db(self, h_min_m: float) -> float:
        """SNR [dB] of a user straight below a UAV at the lowest altitude ``h_min_m`` [m]: LoS,
        d = h_min - user height, no shadowing or fading (the reward's throughput normaliser)."""
        d = max(float(h_min_m) - float(self.radio.user_height_m), MIN_DISTANCE_M)
        return float(self.eirp_dbm - self.path_loss_db(d, True) - self.noise_dbm)

    def los_range_m(self, snr_min_db: float) -> float:
        """The largest distance [m] at which the mean LoS channel still meets ``snr_min_db``, capped at
        ``range_m`` (SNR(d) = EIRP - noise - PL_LoS(d) falls with d)."""
        r = self.radio
        budget = self.eirp_dbm - self.noise_dbm - float(snr_min_db)
        d = 10.0 ** ((budget - r.los_alpha_db) / (10.0 * r.los_beta))
        return float(min(r.range_m, max(d, 0.0)))

    def los_link_probability(self, d: Any, snr_min_db: float) -> np.ndarray:
        """P(SNR >= ``snr_min_db``) of a LoS link at 3D distance ``d`` [m] (any shape) under the
        configured shadowing and fading (a step at :meth:`los_range_m` when both are off); 0 past
        ``range_m``, where no UAV serves. The shadowing-plus-fading term X [dB] does not depend on
        d, so P = P(X >= snr_min_db - mean SNR(d)): X's distribution is tabulated once, from
        ``LINK_DRAWS`` draws of a fixed seed (deterministic)."""
        r = self.radio
        d = np.asarray(d, dtype=np.float64)
        margin = self.eirp_dbm - self.noise_dbm - self.path_loss_db(d, True) - float(snr_min_db)
        if self._x_sorted is None:
            rng = np.random.default_rng(LINK_SEED)
            x = np.zeros(LINK_DRAWS)
            if r.shadowing:
                x += float(r.los_sigma_db) * rng.standard_normal(LINK_DRAWS)
            if r.fading:
                x += 10.0 * np.log10(np.maximum(fading_power(np.ones(LINK_DRAWS, dtype=bool), float(r.rician_k), rng),
                                                1e-30))
            self._x_sorted = np.sort(x)
        xs = self._x_sorted
        p = 1.0 - np.searchsorted(xs, -margin, side="left") / len(xs)
        return np.where(d <= float(r.range_m), p, 0.0)

    def associate(self, snr_db: np.ndarray, in_range: np.ndarray) -> Any:
        """:func:`twin.radio.association.associate` with this channel's bandwidth."""
        from twin.radio.association import associate

        return associate(snr_db, in_range, bandwidth_hz=self.bandwidth_hz)


def _snr_db(users: np.ndarray, uavs: np.ndarray, los: np.ndarray, shadow: np.ndarray | None,
            fade: tuple[np.ndarray, np.ndarray] | None, r: Any, budget_db: float) -> np.ndarray:
    """SNR [dB] (n, m) from the draws (``snr_db``'s formulas, one compiled pass over the links)."""
    empty = np.zeros((0, 0))
    return _snr_loop(users, uavs, los, budget_db, float(r.los_alpha_db), float(r.los_beta), float(r.nlos_alpha_db),
                     float(r.nlos_beta), float(r.los_sigma_db), float(r.nlos_sigma_db), float(r.rician_k),
                     shadow is not None, shadow if shadow is not None else empty,
                     fade is not None, fade[0] if fade is not None else empty, fade[1] if fade is not None else empty)


@compiled
def _snr_loop(users: np.ndarray, uavs: np.ndarray, los: np.ndarray, budget_db: float, la: float, lb: float,
              na: float, nb: float, ls: float, ns: float, k: float, shadowing: bool, shadow: np.ndarray,
              fading: bool, fx: np.ndarray, fy: np.ndarray) -> np.ndarray:
    n, m = los.shape
    out = np.empty((n, m))
    for i in range(n):
        for j in range(m):
            dx, dy, dz = users[i, 0] - uavs[j, 0], users[i, 1] - uavs[j, 1], users[i, 2] - uavs[j, 2]
            d = max(math.sqrt(dx * dx + dy * dy + dz * dz), MIN_DISTANCE_M)
            lo = los[i, j]
            pl = (la + 10.0 * lb * math.log10(d)) if lo else (na + 10.0 * nb * math.log10(d))
            if shadowing:
                pl += shadow[i, j] * (ls if lo else ns)
            snr = budget_db - pl
            if fading:  # Rician with factor k under LoS, Rayleigh (k = 0) under NLoS: mean 1
                kk = k if lo else 0.0
                sc = math.sqrt(0.5 / (kk + 1.0))
                a = math.sqrt(kk / (kk + 1.0)) + sc * fx[i, j]
                b = sc * fy[i, j]
                snr += 10.0 * math.log10(max(a * a + b * b, 1e-30))
            out[i, j] = snr
    return out


def fading_power(los: np.ndarray, k: float, rng: np.random.Generator) -> np.ndarray:
    """Small-scale power gains |g|^2 (shape of ``los``), mean 1: Rician with factor ``k``
    (linear) where ``los``, Rayleigh (exponential) elsewhere."""
    los = np.asarray(los, dtype=bool)
    shape = los.shape
    x = rng.standard_normal(shape)
    y = rng.standard_normal(shape)
    # Rician: |sqrt(K/(K+1)) + CN(0, 1/(K+1))|^2; Rayleigh is the K = 0 case
    kk = np.where(los, float(k), 0.0)
    scatter = np.sqrt(0.5 / (kk + 1.0))
    return (np.sqrt(kk / (kk + 1.0)) + scatter * x) ** 2 + (scatter * y) ** 2
