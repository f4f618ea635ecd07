"""Association: best in-range SNR, per-UAV load, equal bandwidth shares."""

from __future__ import annotations

import numpy as np
import pytest

from twin.config import RadioConfig
from twin.errors import TwinError
from twin.radio.association import associate
from twin.radio.channel import Channel

B = 100e6


def test_best_snr_within_range():
    snr = np.array([[10.0, 20.0, 30.0],
                    [5.0, -1.0, 40.0],
                    [0.0, 0.0, 0.0],
                    [7.0, 3.0, 9.0]])
    in_range = np.array([[True, True, False],
                         [True, True, True],
                         [False, False, False],
                         [True, True, True]])
    a = associate(snr, in_range, bandwidth_hz=B)
    assert a.uav.tolist() == [1, 2, -1, 2]
    assert a.load.tolist() == [0, 1, 2]
    assert a.snr_db[2] == -np.inf and a.rate_bps[2] == 0.0
    assert a.rate_bps[0] == pytest.approx(B * np.log2(1 + 100.0))
    assert a.rate_bps[1] == pytest.approx(B / 2 * np.log2(1 + 1e4))


def test_ties_go_to_lowest_index_and_threshold():
    snr = np.array([[10.0, 10.0], [-20.0, -30.0]])
    a = associate(snr, np.ones((2, 2), dtype=bool), bandwidth_hz=B, min_snr_db=-10.0)
    assert a.uav.tolist() == [0, -1]
    assert a.load.tolist() == [1, 0]


def test_empty_and_bad_input():
    a = associate(np.zeros((0, 3)), np.zeros((0, 3), dtype=bool), bandwidth_hz=B)
    assert a.uav.shape == (0,) and a.load.tolist() == [0, 0, 0]
    a = associate(np.zeros((2, 0)), np.zeros((2, 0), dtype=bool), bandwidth_hz=B)
    assert a.uav.tolist() == [-1, -1]
    with pytest.raises(TwinError, match="NaN"):
        associate(np.array([[np.nan]]), np.array([[True]]), bandwidth_hz=B)
    with pytest.raises(TwinError, match="must both be"):
        associate(np.zeros((2, 2)), np.zeros((2, 3), dtype=bool), bandwidth_hz=B)


def test_channel_associate_uses_its_bandwidth():
    ch = Channel(RadioConfig())
    rng = np.random.default_rng(0)
    users = np.c_[rng.uniform(0, 600, (50, 2)), np.full(50, 1.5)]
    uavs = np.array([[100.0, 100.0, 60.0], [500.0, 500.0, 80.0]])
    los = np.ones((50, 2), dtype=bool)
    snr = ch.snr_db(users, uavs, los)
    a = ch.associate(snr, ch.in_range(users, uavs))
    served = a.uav >= 0
    assert np.allclose(a.rate_bps[served], ch.rate_bps(a.snr_db[served], a.load[a.uav[served]]))
    assert a.load.sum() == served.sum()
