"""The 73 GHz channel: path loss, noise, SNR, fading and shadowing statistics, rate."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from twin.config import RadioConfig
from twin.errors import TwinError
from twin.radio.channel import MIN_DISTANCE_M, Channel, fading_power, pairwise_distance


@pytest.fixture
def ch():
    return Channel(RadioConfig())


def test_path_loss_values(ch):
    assert ch.path_loss_db(100.0, True) == pytest.approx(69.8 + 20 * 2.0)
    assert ch.path_loss_db(100.0, False) == pytest.approx(86.6 + 10 * 2.45 * 2.0)
    pl = ch.path_loss_db(np.array([[10.0, 1000.0]]), np.array([[True, False]]))
    assert pl.shape == (1, 2) and pl[0, 1] == pytest.approx(86.6 + 24.5 * 3)
    assert ch.path_loss_db(0.0, True) == ch.path_loss_db(MIN_DISTANCE_M, True) == pytest.approx(69.8)


def test_noise_and_snr_budget(ch):
    r = RadioConfig()
    assert ch.noise_dbm == pytest.approx(r.noise_psd_dbm_hz + 10 * math.log10(r.bandwidth_mhz * 1e6) + r.noise_figure_db)
    users = np.array([[0.0, 0.0, 1.5], [100.0, 0.0, 1.5]])
    uavs = np.array([[0.0, 0.0, 101.5]])
    los = np.array([[True], [False]])
    snr = ch.snr_db(users, uavs, los)
    d = pairwise_distance(users, uavs)
    expect = r.tx_power_dbm + r.tx_gain_dbi + r.rx_gain_dbi - ch.path_loss_db(d, los) - ch.noise_dbm
    assert np.allclose(snr, expect)
    assert snr[0, 0] == pytest.approx(r.tx_power_dbm + r.tx_gain_dbi + r.rx_gain_dbi - 109.8 - ch.noise_dbm)


def test_snr_max_is_los_straight_below(ch):
    r = RadioConfig()
    h = 22.0
    users = np.array([[5.0, 5.0, r.user_height_m]])
    assert ch.snr_max_db(h) == pytest.approx(ch.snr_db(users, np.array([[5.0, 5.0, h]]), np.array([[True]]))[0, 0])
    assert ch.snr_max_db(h) > ch.snr_max_db(150.0)


def test_rate_shares_bandwidth(ch):
    b = RadioConfig().bandwidth_mhz * 1e6
    assert ch.rate_bps(0.0) == pytest.approx(b)  # SNR 1 -> 1 bit/s/Hz
    assert np.allclose(ch.rate_bps(np.array([0.0, 0.0]), np.array([4, 0])), [b / 4, b])


def test_fading_statistics():
    rng = np.random.default_rng(0)
    k = 2.0
    los = np.zeros((200_000,), dtype=bool)
    los[::2] = True
    g = fading_power(los, k, rng)
    assert g[los].mean() == pytest.approx(1.0, abs=0.01)
    assert g[~los].mean() == pytest.approx(1.0, abs=0.01)
    assert g[los].var() == pytest.approx((1 + 2 * k) / (1 + k) ** 2, abs=0.02)  # Rician power variance
    assert g[~los].var() == pytest.approx(1.0, abs=0.03)  # exponential


def test_random_draws_are_explicit_and_switchable():
    users = np.zeros((4000, 3))
    uavs = np.array([[0.0, 100.0, 50.0]])
    los = np.ones((4000, 1), dtype=bool)
    base = Channel(RadioConfig()).snr_db(users, uavs, los)
    a = Channel(RadioConfig()).snr_db(users, uavs, los, rng=np.random.default_rng(1))
    b = Channel(RadioConfig()).snr_db(users, uavs, los, rng=np.random.default_rng(1))
    assert np.array_equal(a, b) and not np.allclose(a, base)
    shadow_only = Channel(replace(RadioConfig(), fading=False)).snr_db(users, uavs, los, rng=np.random.default_rng(2))
    assert (shadow_only - base).std() == pytest.approx(RadioConfig().los_sigma_db, rel=0.05)
    off = Channel(replace(RadioConfig(), fading=False, shadowing=False))
    assert np.array_equal(off.snr_db(users, uavs, los, rng=np.random.default_rng(3)), base)


def test_bad_input_raises(ch):
    with pytest.raises(TwinError, match="NaN"):
        ch.snr_db(np.array([[np.nan, 0.0, 1.5]]), np.array([[0.0, 0.0, 50.0]]), np.array([[True]]))
    with pytest.raises(TwinError, match="shape"):
        ch.snr_db(np.zeros((2, 3)), np.zeros((1, 3)), np.ones((1, 2), dtype=bool))
    with pytest.raises(TwinError, match="lacks"):
        Channel(object())


def test_in_range(ch):
    users = np.array([[0.0, 0.0, 1.5], [400.0, 0.0, 1.5]])
    assert ch.in_range(users, np.array([[0.0, 0.0, 100.0]])).ravel().tolist() == [True, False]


def test_compiled_snr_matches_the_formulas(ch):
    """snr_db's one-pass loop = PL + shadowing + fading written out in numpy, same draws."""
    rng = np.random.default_rng(4)
    users = np.c_[rng.uniform(0, 500, (60, 2)), np.full(60, 1.5)]
    uavs = np.c_[rng.uniform(0, 500, (4, 2)), rng.uniform(22, 150, 4)]
    users[0] = uavs[0]  # a zero distance: clamped to 1 m
    los = rng.random((60, 4)) < 0.5
    got = ch.snr_db(users, uavs, los, rng=np.random.default_rng(9))
    r, draws = ch.radio, np.random.default_rng(9)
    d = np.maximum(np.linalg.norm(users[:, None] - uavs[None], axis=2), 1.0)
    pl = np.where(los, r.los_alpha_db + 10 * r.los_beta * np.log10(d), r.nlos_alpha_db + 10 * r.nlos_beta * np.log10(d))
    if r.shadowing:
        pl = pl + draws.standard_normal(los.shape) * np.where(los, r.los_sigma_db, r.nlos_sigma_db)
    want = ch.eirp_dbm - ch.noise_dbm - pl
    if r.fading:  # fading_power (whose statistics test_fading_statistics checks), the same draws
        want = want + 10 * np.log10(np.maximum(fading_power(los, r.rician_k, draws), 1e-30))
    assert np.allclose(got, want, rtol=0, atol=1e-9)
    assert np.allclose(ch.snr_db(users, uavs, los), ch.eirp_dbm - ch.noise_dbm - ch.path_loss_db(d, los), atol=1e-9)


def test_the_link_probability_is_the_share_of_draws_that_clear_the_threshold(ch):
    snr_min = 0.0
    edge = ch.los_range_m(snr_min)
    uav = np.array([[0.0, 0.0, 0.0]])
    rng = np.random.default_rng(7)
    for d in (0.3 * edge, 0.8 * edge, 0.97 * edge):  # (edge: capped at range_m, past which nobody serves)
        users = np.tile([[d, 0.0, 0.0]], (20000, 1))
        drawn = ch.snr_db(users, uav, np.ones((20000, 1), dtype=bool), rng=rng)[:, 0]
        assert ch.los_link_probability(d, snr_min) == pytest.approx((drawn >= snr_min).mean(), abs=0.015)
    d = np.linspace(1.0, ch.radio.range_m, 50)
    p = ch.los_link_probability(d, snr_min)
    assert np.all(np.diff(p) <= 0) and p[0] > 0.99 and ch.los_link_probability(ch.radio.range_m + 1, snr_min) == 0
    # without draws the mean channel decides: a step at los_range_m
    off = Channel(replace(RadioConfig(), fading=False, shadowing=False))
    e = off.los_range_m(snr_min)
    assert off.los_link_probability(0.99 * e, snr_min) == 1.0 and off.los_link_probability(1.01 * e, snr_min) == 0.0
