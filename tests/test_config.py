from __future__ import annotations

from pathlib import Path

import pytest

from twin.config import ScenarioConfig, from_dict, load_config, replace
from twin.errors import TwinError
from twin.scenario import list_scenarios


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "s.toml"
    p.write_text(text)
    return p


def test_bundled_scenarios_load() -> None:
    scns = list_scenarios()
    assert {"manhattan", "tiny"} <= set(scns)
    cfg = load_config(scns["manhattan"])
    assert cfg.network.width_m == 1500 and cfg.network.height_m == 1500
    assert (cfg.users.urllc, cfg.users.embb) == (30, 200)
    assert cfg.uavs.count == 5 and (cfg.uavs.altitude_min_m, cfg.uavs.altitude_max_m) == (22, 150)
    assert cfg.uavs.max_speed_mps == 30 and cfg.uavs.decision_interval_s == 10
    assert (cfg.buildings.height_min_m, cfg.buildings.height_max_m) == (20, 80)
    assert cfg.radio.carrier_ghz == 73 and cfg.radio.los_alpha_db == 69.8 and cfg.radio.rician_k == 2


@pytest.mark.parametrize("text, fragment", [
    ("seed = 1\n[demand]\npedestrain_period_s = 1.0\n", "unknown key 'pedestrain_period_s'"),
    ("colour = 'red'\n", "unknown key 'colour'"),
    ("[users]\nurllc = -3\n", "users.urllc = -3 is out of range"),
    ("[uavs]\naltitude_min_m = 200.0\naltitude_max_m = 100.0\n", "altitude_min_m (200.0) > uavs.altitude_max_m"),
    ("[network]\nwidth_m = 0.0\n", "network.width_m = 0.0 is out of range"),
    ("[network]\nwidth_m = -5.0\n", "network.width_m = -5.0 is out of range"),
    ("[buildings]\nheight_min_m = 90.0\n", "height_min_m (90.0) > buildings.height_max_m"),
    ("[network]\nsource = 'hexagon'\n", "'hexagon' is not one of"),
    ("[users]\nurllc = 'many'\n", "expected an integer"),
    ("[demand]\npedestrians = false\nvehicles = false\n", "enable at least one"),
    ("demand = 3\n", "must be a table"),
    ("[coverage]\nalpha = 1.0\n", "coverage.alpha = 1.0 is out of range"),
    ("[network]\nsource = 'file'\n", "needs network.file"),
    ("[planning]\nw_thr = 0.0\nw_cov = 0.0\nw_bal = 0.0\nw_energy = 0.0\nw_coll = 0.0\n",
     "planning.w_thr..w_coll are all 0"),
    ("[planning.maddpg]\nnoise_start = 0.1\nnoise_end = 0.2\n", "planning.maddpg.noise_end (0.2) > planning.maddpg.noise_start"),
])
def test_bad_values_name_the_key(tmp_path: Path, text: str, fragment: str) -> None:
    with pytest.raises(TwinError) as e:
        load_config(write(tmp_path, text))
    msg = str(e.value)
    assert fragment in msg and "\n" not in msg


def test_malformed_and_missing(tmp_path: Path) -> None:
    with pytest.raises(TwinError, match="malformed TOML"):
        load_config(write(tmp_path, "seed = = 3\n"))
    with pytest.raises(TwinError, match="no such scenario file"):
        load_config(tmp_path / "missing.toml")


def test_name_defaults_to_file_stem(tmp_path: Path) -> None:
    assert load_config(write(tmp_path, "seed = 5\n")).name == "s"


def test_hash_tracks_what_the_bundle_depends_on() -> None:
    base = from_dict({"seed": 1})
    assert base.build_hash() == from_dict({"seed": 1}).build_hash()
    assert base.build_hash() != from_dict({"seed": 2}).build_hash()
    assert base.build_hash() != replace(base, demand={"duration_s": 100.0}).build_hash()
    # radio and UAV settings do not change the city or the traffic
    assert base.build_hash() == replace(base, radio={"tx_power_dbm": 20.0}).build_hash()
    assert isinstance(base, ScenarioConfig)
