"""Shared fixtures: a tiny scenario built once per session through the real netgenerate and libsumo."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from twin.config import ScenarioConfig, from_dict, to_dict

TINY = {
    "name": "tinytest", "seed": 3,
    "network": {"source": "grid", "width_m": 300.0, "height_m": 300.0, "blocks_x": 3, "blocks_y": 3, "lanes": 1},
    "buildings": {"setback_m": 4.0, "lots_x": 2, "lots_y": 2, "lot_gap_m": 6.0,
                  "height_min_m": 15.0, "height_max_m": 45.0},
    "demand": {"duration_s": 60.0, "warmup_s": 40.0, "step_s": 1.0, "pedestrian_period_s": 2.0,
               "vehicle_period_s": 5.0, "min_trip_m": 80.0},
    "users": {"urllc": 4, "embb": 10},
    "uavs": {"count": 2},
}


def tiny_config(**overrides: object) -> ScenarioConfig:
    """The tiny test scenario, with top-level or section overrides ({'demand': {...}})."""
    d = to_dict(from_dict(TINY, origin="tiny"))
    for k, v in overrides.items():
        if isinstance(v, dict):
            d[k].update(v)
        else:
            d[k] = v
    return from_dict(d, origin="tiny")


@pytest.fixture(scope="session")
def cache_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("twin-cache")


@pytest.fixture(scope="session")
def tiny_scenario(cache_root: Path):
    """A built and loaded tiny scenario (3 x 3 blocks, a minute of traffic)."""
    from twin.scenario import Scenario, build_bundle

    cfg = tiny_config()
    folder, _ = build_bundle(cfg, cache=cache_root)
    return Scenario(cfg, folder)


@pytest.fixture(autouse=True)
def _isolated_dirs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Never touch the user's real cache or scenario folder from a test."""
    if "TWIN_CACHE_DIR" not in os.environ or os.environ.get("CI"):
        monkeypatch.setenv("TWIN_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setenv("TWIN_SCENARIO_DIR", str(tmp_path / "user-scenarios"))
