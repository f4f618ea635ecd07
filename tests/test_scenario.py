from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.conftest import tiny_config
from twin.errors import TwinError
from twin.scenario import build_bundle, resolve, summary
from twin.sumo_tools import run_tool


def test_summary_keys(tiny_scenario) -> None:
    info = summary(tiny_scenario)
    for key in ("area_m", "buildings", "triangles", "height_range_m", "persons", "vehicles", "urllc", "embb",
                "duration_s", "dt_s"):
        assert key in info
    assert info["area_m"] == [300.0, 300.0] and info["dt_s"] == 1.0
    assert info["buildings"] == len(tiny_scenario.city.footprints) > 0
    manifest = json.loads((tiny_scenario.folder / "manifest.json").read_text())
    assert manifest["config_hash"] == tiny_scenario.config.build_hash() and manifest["sumo_version"]


def test_failed_build_leaves_previous_bundle_intact(tiny_scenario, cache_root, monkeypatch) -> None:
    before = {p.name: p.read_bytes() for p in tiny_scenario.folder.iterdir()}

    def boom(*a: object, **k: object) -> None:
        raise TwinError("simulated SUMO failure")

    monkeypatch.setattr("twin.scenario.record_traffic", boom)
    with pytest.raises(TwinError, match="simulated"):
        build_bundle(tiny_scenario.config, cache=cache_root, force=True)
    after = {p.name: p.read_bytes() for p in tiny_scenario.folder.iterdir()}
    assert before == after
    assert not [p for p in cache_root.iterdir() if p.name.startswith(".tmp")]


def test_network_without_sidewalks_is_refused(tmp_path: Path) -> None:
    net = tmp_path / "plain.net.xml"
    run_tool("netgenerate", ["--grid", "--grid.number=3", "--grid.length=100", "-o", str(net)])
    cfg = tiny_config(network={"source": "file", "file": str(net)})
    with pytest.raises(TwinError, match="no pedestrian lanes"):
        build_bundle(cfg, cache=tmp_path / "c")
    assert not (tmp_path / "c").exists() or not any((tmp_path / "c").iterdir())


def test_broken_network_file(tmp_path: Path) -> None:
    net = tmp_path / "bad.net.xml"
    net.write_text("<net><oops")
    with pytest.raises(TwinError, match="not a readable SUMO network"):
        build_bundle(tiny_config(network={"source": "file", "file": str(net)}), cache=tmp_path / "c")
    with pytest.raises(TwinError, match="does not exist"):
        build_bundle(tiny_config(network={"source": "file", "file": str(tmp_path / "nope.net.xml")}),
                     cache=tmp_path / "c")


def test_sumo_missing_is_one_clear_line(monkeypatch) -> None:
    import twin.sumo_tools as tools

    tools.sumo_home.cache_clear()
    monkeypatch.setitem(__import__("sys").modules, "sumo", None)
    monkeypatch.delenv("SUMO_HOME", raising=False)
    try:
        with pytest.raises(TwinError, match="SUMO is not installed; run 'pip install"):
            tools.sumo_home()
    finally:
        tools.sumo_home.cache_clear()


def test_resolve() -> None:
    assert resolve("manhattan").name == "manhattan.toml"
    with pytest.raises(TwinError, match="unknown scenario 'atlantis'"):
        resolve("atlantis")
    with pytest.raises(TwinError, match="no such scenario file"):
        resolve("some/where.toml")


@pytest.mark.parametrize("source", ["spider", "random"])
def test_other_network_generators(tmp_path: Path, source: str) -> None:
    cfg = tiny_config(network={"source": source, "spider_circles": 3, "spider_arms": 5, "random_iterations": 15},
                      demand={"duration_s": 5.0, "warmup_s": 5.0})
    folder, built = build_bundle(cfg, cache=tmp_path)
    assert built and (folder / "manifest.json").is_file()


def test_every_bundled_scenario_validates_and_metropolis_is_city_scale() -> None:
    from twin.config import load_config
    from twin.scenario import bundled_scenario_dir, list_scenarios

    bundled = sorted(p.stem for p in bundled_scenario_dir().glob("*.toml"))
    assert {"tiny", "manhattan", "manhattan-sparse", "braunschweig", "metropolis"} <= set(bundled)
    assert set(bundled) <= set(list_scenarios())
    for name in bundled:
        load_config(resolve(name))  # every key known, every value in range
    m = load_config(resolve("metropolis"))
    n, b = m.network, m.buildings
    assert n.width_m >= 4000 and n.height_m >= 4000
    assert n.blocks_x * n.blocks_y * b.lots_x * b.lots_y >= 5000  # one building per lot
    assert m.demand.pedestrian_model == "nonInteracting" and m.uavs.count >= 20
