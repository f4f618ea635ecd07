"""OSM import: a small extract written here, eclipse-sumo's spreewaldring.osm, and every bad input."""

from __future__ import annotations

import argparse
import gzip
import json
import math
import resource
import time
from pathlib import Path

import numpy as np
import pytest
import shapely

from twin.city.network import parse_network
from twin.cli.osm import parse_bbox, register
from twin.config import BuildingsConfig, NetworkConfig
from twin.errors import TwinError
from twin.osm import extract as osm_extract
from twin.osm.buildings import osm_buildings, parse_height, parse_levels
from twin.osm.extract import EXTRACT_NAME, check_input, write_extract
from twin.osm.importer import import_osm, scale_to_extent
from twin.osm.network import osm_network, walkable_lanes
from twin.scenario import list_scenarios, load_scenario, summary, user_scenario_dir

LAT0, LON0 = 52.5200, 13.4000
M_LAT = 111_320.0
M_LON = M_LAT * math.cos(math.radians(LAT0))
FAST = {"demand": {"duration_s": 30.0, "warmup_s": 20.0}, "users": {"urllc": 1, "embb": 2, "min_presence_s": 5.0}}


def lonlat(x: float, y: float) -> tuple[float, float]:
    return LON0 + x / M_LON, LAT0 + y / M_LAT


class Osm:
    """A tiny OSM XML writer with coordinates in metres east/north of (LAT0, LON0)."""

    def __init__(self) -> None:
        self.nodes: list[str] = []
        self.ways: list[str] = []
        self.rels: list[str] = []

    def node(self, x: float, y: float) -> int:
        lon, lat = lonlat(x, y)
        self.nodes.append(f'<node id="{len(self.nodes) + 1}" version="1" lat="{lat:.7f}" lon="{lon:.7f}"/>')
        return len(self.nodes)

    def way(self, pts: list[tuple[float, float]], tags: dict[str, str], close: bool = False) -> int:
        refs = [self.node(x, y) for x, y in pts]
        refs += [refs[0]] if close else []
        wid = len(self.ways) + 1
        body = "".join(f'<nd ref="{r}"/>' for r in refs) + "".join(f'<tag k="{k}" v="{v}"/>' for k, v in tags.items())
        self.ways.append(f'<way id="{wid}" version="1">{body}</way>')
        return wid

    def rect(self, x0: float, y0: float, x1: float, y1: float, tags: dict[str, str]) -> int:
        return self.way([(x0, y0), (x1, y0), (x1, y1), (x0, y1)], tags, close=True)

    def relation(self, members: list[tuple[int, str]], tags: dict[str, str]) -> None:
        body = "".join(f'<member type="way" ref="{r}" role="{role}"/>' for r, role in members)
        body += "".join(f'<tag k="{k}" v="{v}"/>' for k, v in tags.items())
        self.rels.append(f'<relation id="{len(self.rels) + 1}" version="1">{body}</relation>')

    def streets(self, n: int = 3, step: float = 120.0) -> None:
        for k in range(n):
            self.way([(i * step, k * step) for i in range(n)], {"highway": "residential", "name": f"S{k}"})
            self.way([(k * step, i * step) for i in range(n)], {"highway": "residential", "name": f"A{k}"})

    def write(self, path: Path) -> Path:
        xml = '<?xml version="1.0" encoding="UTF-8"?>\n<osm version="0.6" generator="test">\n'
        xml += "\n".join(self.nodes + self.ways + self.rels) + "\n</osm>\n"
        path.write_text(xml, encoding="utf-8")
        return path


def small_city(path: Path) -> Path:
    """3 x 3 streets 120 m apart; buildings with height / levels / nothing, a courtyard multipolygon,
    one building across a street, two overlapping ones, a shed, a broken multipolygon, an open way."""
    o = Osm()
    o.streets()
    o.way([(0, 57), (60, 57), (120, 57)], {"highway": "footway"})  # between the two rows of block 1
    o.rect(15, 15, 45, 45, {"building": "yes", "height": "12 m"})                        # A
    o.rect(60, 15, 100, 45, {"building": "yes", "height": "40'"})                        # B
    o.rect(15, 70, 45, 100, {"building": "house", "building:levels": "4"})               # C
    o.rect(75, 70, 105, 100, {"building": "yes"})                                        # D
    outer = o.rect(140, 20, 220, 100, {})
    inner = o.rect(165, 45, 195, 75, {})
    o.relation([(outer, "outer"), (inner, "inner")],
               {"type": "multipolygon", "building": "yes", "building:levels": "2"})     # E, with a hole
    o.rect(90, 140, 150, 180, {"building": "yes", "height": "9.5"})                      # F across the street x = 120
    o.rect(20, 190, 60, 225, {"building": "yes"})                                        # G
    o.rect(40, 190, 80, 225, {"building": "yes"})                                        # H overlaps G
    o.rect(20, 140, 23, 143, {"building": "shed"})                                       # I: 9 m^2, dropped
    broken = o.way([(150, 150), (170, 150), (170, 170)], {})
    o.relation([(broken, "outer")], {"type": "multipolygon", "building": "yes"})        # never closes
    o.way([(180, 180), (200, 180), (200, 200)], {"building": "yes"})                     # open building way
    return o.write(path)


def streets_only(path: Path) -> Path:
    o = Osm()
    o.streets()
    return o.write(path)


@pytest.fixture(scope="module")
def small_net(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    d = tmp_path_factory.mktemp("osm-small")
    src = small_city(d / "small.osm")
    net = osm_network(NetworkConfig(source="osm", file=str(src)), src, d / "net.net.xml")
    return src, net


def no_half_written(name: str) -> None:
    d = user_scenario_dir()
    assert not (d / f"{name}.toml").exists()
    assert not list((d / "osm").glob("*")) if (d / "osm").is_dir() else True


def one_line(e: pytest.ExceptionInfo) -> str:
    msg = str(e.value)
    assert "\n" not in msg and ";" in msg, msg  # one line: the problem; the fix
    return msg


# ---------------------------------------------------------------------- tags
@pytest.mark.parametrize(("text", "metres"), [
    ("12", 12.0), ("12 m", 12.0), ("12.5m", 12.5), ("7,5", 7.5), ("40'", 40 * 0.3048), ("40 ft", 40 * 0.3048),
    ("12'6\"", 12 * 0.3048 + 6 * 0.0254), (" 30 metres ", 30.0), ("tall", None), ("", None), (None, None),
    ("0", None), ("5000", None), ("-3", None),
])
def test_parse_height(text: str | None, metres: float | None) -> None:
    got = parse_height(text)
    assert got == pytest.approx(metres) if metres is not None else got is None


def test_parse_levels() -> None:
    assert parse_levels("4") == 4 and parse_levels("3.5") == 3.5 and parse_levels("4;5") == 4
    assert parse_levels("many") is None and parse_levels("0") is None and parse_levels("999") is None


# ---------------------------------------------------------------------- the small city
def test_network_is_pedestrian_ready(small_net: tuple[Path, Path]) -> None:
    _, net = small_net
    geom = parse_network(net)
    kinds = {ln.kind for ln in geom.lanes}
    assert {"sidewalk", "road"} <= kinds and "crossing" in kinds
    assert walkable_lanes(net) > 0 and (net.parent / EXTRACT_NAME).is_file()
    assert 230 < geom.bounds[2] - geom.bounds[0] < 260  # 240 m of streets plus their lanes


def test_buildings_heights_holes_and_cleaning(small_net: tuple[Path, Path]) -> None:
    src, net = small_net
    geom = parse_network(net)
    cfg = BuildingsConfig(source="osm", storey_m=3.0, min_area_m2=20.0)
    fps, heights, counts = osm_buildings(src, net, geom, cfg, np.random.default_rng(0))
    # A, B, C, D, E, F left and right of its street, G, H; the shed is too small
    assert len(fps) == len(heights) == 9
    assert counts == {"height": 4, "levels": 2, "default": 3, "broken_multipolygons": 1, "broken_ways": 1, "dropped": 1}
    assert all(p.is_valid and p.area >= 20.0 for p in fps)
    assert sum(len(p.interiors) for p in fps) == 1  # the courtyard survives as a hole
    hole_owner = next(p for p in fps if p.interiors)
    assert hole_owner.area == pytest.approx(80 * 80 - 30 * 30, rel=0.03)
    union = shapely.union_all(fps)
    assert union.area == pytest.approx(sum(p.area for p in fps), abs=1e-6)  # disjoint
    streets = geom.streets
    assert min(p.distance(streets) for p in fps) >= 0.49  # none over a lane or junction
    from twin.osm.buildings import _projector

    project = _projector(net)

    def height_at(x: float, y: float) -> list[float]:
        pt = shapely.Point(project(np.array([lonlat(x, y)]))[0])
        return [h for p, h in zip(fps, heights.tolist()) if p.contains(pt)]

    assert height_at(30, 30) == [12.0]  # "12 m"
    assert height_at(80, 30) == [pytest.approx(40 * 0.3048)]  # "40'"
    assert height_at(30, 85) == [12.0]  # 4 levels x 3 m
    assert height_at(150, 30) == [6.0]  # the multipolygon's 2 levels
    assert height_at(180, 60) == []  # its courtyard
    assert height_at(100, 160) == height_at(140, 160) == [9.5]  # both sides of the street it crossed
    assert height_at(120, 160) == []  # the street itself
    assert height_at(50, 200) != [] and height_at(70, 200) != []  # G and H, disjoint now
    (d,) = height_at(90, 85)  # untagged: drawn from the configured distribution
    assert cfg.height_min_m <= d <= cfg.height_max_m
    from twin.city.mesh import extrude

    mesh = extrude(fps, heights)
    assert mesh.is_watertight
    # deterministic: same rng seed, same heights
    fps2, heights2, _ = osm_buildings(src, net, geom, cfg, np.random.default_rng(0))
    assert np.array_equal(heights, heights2) and all(a.equals(b) for a, b in zip(fps, fps2))


def test_bbox_keeps_touching_ways_whole(tmp_path: Path) -> None:
    src = check_input(small_city(tmp_path / "small.osm"))
    full = write_extract(src, tmp_path / "full.osm", None)
    (w, s), (e, n) = lonlat(-5, -5), lonlat(110, 110)
    out = tmp_path / "crop.osm"
    stats = write_extract(src, out, [w, s, e, n])
    assert 0 < stats.ways_kept < full.ways_kept
    import osmium

    locs = [(o.location.lon, o.location.lat) for o in osmium.FileProcessor(str(out), osmium.osm.NODE)]
    far = lonlat(240, 0)  # the far end of street S0, which touches the box
    assert min(math.dist(far, q) for q in locs) < 1e-6
    assert 'v="multipolygon"' not in out.read_text()  # the courtyard lies outside the box
    # a box between two nodes of a street still keeps the street (its segment crosses the box)
    (w, s), (e, n) = lonlat(50, -3), lonlat(70, 3)
    stats = write_extract(src, out, [w, s, e, n])
    assert stats.ways_kept == 1 and 'v="S0"' in out.read_text()
    # a box on a corner of the courtyard's outer ring brings the whole multipolygon, inner ring too
    (w, s), (e, n) = lonlat(135, 15), lonlat(150, 25)
    stats = write_extract(src, out, [w, s, e, n])
    kept = sorted((o.type_str(), len(o.members) if o.is_relation() else len(o.nodes))
                  for o in osmium.FileProcessor(str(out), osmium.osm.WAY | osmium.osm.RELATION))
    assert stats.ways_kept == 1 and kept == [("r", 2), ("w", 5), ("w", 5)]


def test_pbf_input(tmp_path: Path) -> None:
    import osmium

    xml = small_city(tmp_path / "small.osm")
    pbf = tmp_path / "small.osm.pbf"
    with osmium.SimpleWriter(str(pbf)) as w:
        for obj in osmium.FileProcessor(str(xml)):
            w.add(obj)
    src = check_input(pbf)
    assert src.format == "pbf"
    net = osm_network(NetworkConfig(source="osm", file=str(pbf)), pbf, tmp_path / "net.net.xml")
    assert walkable_lanes(net) > 0


def test_import_writes_scenario_after_build(tmp_path: Path) -> None:
    src = small_city(tmp_path / "small.osm")
    res = import_osm(src, "smallcity", overrides=FAST)
    assert res.built_now and res.scenario_file == user_scenario_dir() / "smallcity.toml"
    assert list_scenarios()["smallcity"] == res.scenario_file
    cfg = res.config
    assert cfg.network.source == "osm" and cfg.buildings.source == "osm"
    copy = Path(cfg.network.file)
    assert copy.is_absolute() and copy.is_file() and user_scenario_dir() in copy.parents
    src.unlink()  # the scenario no longer needs the original
    scn = load_scenario("smallcity")
    info = summary(scn)
    assert info["buildings"] == 9
    assert info["height_sources"]["broken_multipolygons"] == 1
    assert info["height_sources"]["height"] + info["height_sources"]["levels"] + info["height_sources"]["default"] == 9
    with pytest.raises(TwinError) as e:
        import_osm(copy, "smallcity", overrides=FAST)
    assert "--force" in one_line(e)


def test_scaling_to_extent() -> None:
    demand, users = scale_to_extent(1500.0, 1500.0)
    assert users == {"urllc": 30, "embb": 200} and demand["pedestrian_period_s"] == 0.6
    demand, users = scale_to_extent(500.0, 500.0)
    assert users["urllc"] < 30 and users["embb"] < 200 and demand["pedestrian_period_s"] > 0.6
    assert demand["min_trip_m"] == 100.0


# ---------------------------------------------------------------------- a file from a dependency
def test_spreewaldring_through_the_cli(capsys: pytest.CaptureFixture[str]) -> None:
    """eclipse-sumo's race-track extract: service and tertiary roads give sidewalks, three buildings."""
    from twin.cli.main import _Parser
    from twin.sumo_tools import sumo_home

    src = sumo_home() / "tools" / "game" / "racing" / "spreewaldring.osm"
    parser = _Parser(prog="twin")
    register(parser.add_subparsers(parser_class=_Parser))
    args = parser.parse_args(["import-osm", str(src), "--name", "spreewald", "--duration-s", "60", "--json"])
    assert args.func(args) == 0
    out = json.loads(capsys.readouterr().out)
    hs = out["height_sources"]
    assert hs["height"] == hs["levels"] == 0 and 1 <= hs["default"] <= 3  # no height tags in the file
    assert "spreewald" in list_scenarios()
    info = summary(load_scenario("spreewald"))
    assert info["buildings"] == hs["default"] and info["persons"] > 0


# ---------------------------------------------------------------------- bad input
def test_not_osm(tmp_path: Path) -> None:
    for body in ("hello, world\n", '<?xml version="1.0"?>\n<gpx version="1.1"></gpx>\n', "\x00\x01binary"):
        p = tmp_path / "x.osm"
        p.write_text(body)
        with pytest.raises(TwinError) as e:
            import_osm(p, "bad")
        assert "not an OSM file" in one_line(e)
        no_half_written("bad")


def test_billion_laughs_refused_fast_with_bounded_memory(tmp_path: Path) -> None:
    ents = ['<!ENTITY lol "lol">'] + [f'<!ENTITY lol{i} "{("&lol" + str(i - 1) + ";") * 10 if i > 1 else "&lol;" * 10}">'
                                      for i in range(1, 10)]
    doc = (f'<?xml version="1.0"?>\n<!DOCTYPE osm [{"".join(ents)}]>\n'
           '<osm version="0.6"><node id="1" lat="1" lon="1"><tag k="n" v="&lol9;"/></node></osm>\n')
    p = tmp_path / "laughs.osm"
    p.write_text(doc)
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0 = time.perf_counter()
    for fn in (lambda: import_osm(p, "laughs"), lambda: check_input(p)):
        with pytest.raises(TwinError) as e:
            fn()
        assert "DOCTYPE" in one_line(e)
    assert time.perf_counter() - t0 < 1.0
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - rss0 < 50 * 1024  # kB: no expansion happened
    no_half_written("laughs")
    # hidden behind comments, or gzipped: still refused before any parser runs
    hidden = "<?xml version='1.0'?>\n<!-- export -->\n" + doc.split("\n", 1)[1]
    (tmp_path / "h.osm").write_text(hidden)
    with gzip.open(tmp_path / "g.osm.gz", "wt") as f:
        f.write(doc)
    for name in ("h.osm", "g.osm.gz"):
        with pytest.raises(TwinError, match="DOCTYPE"):
            check_input(tmp_path / name)


def test_broken_xml_and_undeclared_entity(tmp_path: Path) -> None:
    p = tmp_path / "x.osm"
    p.write_text('<?xml version="1.0"?>\n<osm version="0.6"><node id="1" lat="1" lon="1"><tag k="a" v="&x;"/>')
    with pytest.raises(TwinError) as e:
        write_extract(check_input(p), tmp_path / "out.osm")
    assert "not a readable OSM file" in one_line(e)
    assert not list(tmp_path.glob("*out.osm*"))


def test_empty_bbox(tmp_path: Path) -> None:
    src = small_city(tmp_path / "small.osm")
    with pytest.raises(TwinError) as e:
        import_osm(src, "nowhere", bbox=[1.0, 1.0, 2.0, 2.0], overrides=FAST)
    msg = one_line(e)
    assert "holds no ways" in msg and "small.osm" in msg and "13.40" in msg  # names the file's extent
    no_half_written("nowhere")
    with pytest.raises(TwinError, match="empty or invalid box"):
        import_osm(src, "nowhere", bbox=[2.0, 1.0, 1.0, 2.0])
    with pytest.raises(TwinError, match="four numbers"):
        parse_bbox("1,2,3")


def test_no_buildings_builds_with_a_warning(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    src = streets_only(tmp_path / "streets.osm")
    with caplog.at_level("WARNING", logger="twin"):
        res = import_osm(src, "bare", overrides=FAST)
    assert "line of sight everywhere" in caplog.text
    info = summary(load_scenario("bare"))
    assert info["buildings"] == 0 and info["triangles"] == 0
    assert res.manifest["height_sources"]["default"] == 0


def test_no_walkable_ways(tmp_path: Path) -> None:
    o = Osm()
    o.way([(0, 0), (400, 0), (800, 0)], {"highway": "motorway"})
    o.rect(100, 50, 140, 90, {"building": "yes"})
    p = o.write(tmp_path / "motorway.osm")
    with pytest.raises(TwinError) as e:
        import_osm(p, "motorway", overrides=FAST)
    msg = one_line(e)
    assert "no walkable ways" in msg and "motorway.osm" in msg and "/osm/" not in msg  # the user's file
    no_half_written("motorway")
    o = Osm()
    o.rect(100, 50, 140, 90, {"building": "yes"})
    with pytest.raises(TwinError, match="no walkable ways"):
        import_osm(o.write(tmp_path / "buildings.osm"), "motorway", overrides=FAST)


def test_huge_way_and_relation_refused(tmp_path: Path) -> None:
    n = osm_extract.MAX_WAY_NODES + 1
    nodes = "".join(f'<node id="{i}" lat="52.5" lon="13.{i:07d}"/>' for i in range(1, n + 1))
    way = '<way id="1">' + "".join(f'<nd ref="{i}"/>' for i in range(1, n + 1)) + '<tag k="highway" v="residential"/></way>'
    p = tmp_path / "hugeway.osm"
    p.write_text(f'<?xml version="1.0"?>\n<osm version="0.6">{nodes}{way}</osm>\n')
    with pytest.raises(TwinError) as e:
        import_osm(p, "huge")
    assert "way 1" in one_line(e) and "refused" in str(e.value)
    no_half_written("huge")
    m = osm_extract.MAX_RELATION_MEMBERS + 1
    rel = '<relation id="7">' + '<member type="way" ref="1" role="outer"/>' * m + "</relation>"
    p.write_text(f'<?xml version="1.0"?>\n<osm version="0.6"><node id="1" lat="52.5" lon="13.4"/>{rel}</osm>\n')
    with pytest.raises(TwinError, match="relation 7"):
        write_extract(check_input(p), tmp_path / "out.osm")


def test_size_caps(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    src = small_city(tmp_path / "small.osm")
    monkeypatch.setattr(osm_extract, "MAX_XML_BYTES", 1000)
    with pytest.raises(TwinError) as e:
        check_input(src)
    assert "import cap" in one_line(e)
    gz = tmp_path / "small.osm.gz"  # compressed well under the cap, but not once inflated
    gz.write_bytes(gzip.compress(src.read_bytes()))
    monkeypatch.setattr(osm_extract, "MAX_XML_BYTES", gz.stat().st_size + 10)
    with pytest.raises(TwinError, match="import cap"):
        check_input(gz)
    empty = tmp_path / "empty.osm"
    empty.write_text("")
    with pytest.raises(TwinError, match="empty"):
        check_input(empty)


def test_bad_names() -> None:
    for name in ("a b", "../up", "", "manhattan"):
        with pytest.raises(TwinError):
            import_osm("whatever.osm", name)


def test_cli_registers_import_osm() -> None:
    sub = argparse.ArgumentParser().add_subparsers()
    register(sub)
    assert "import-osm" in sub.choices


def test_cli_error_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from twin.cli import main

    p = tmp_path / "notes.osm"
    p.write_text("not a map\n")
    assert main(["import-osm", str(p), "--name", "notes"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("twin: error: ") and "not an OSM file" in err and "\n" not in err
    no_half_written("notes")


def test_synthetic_extract_reads_back(tmp_path):
    """The generator behind docs/EXPERIMENTS.md's import figures writes what it says: deterministic
    XML whose buildings osmium reads back, the unclosed multipolygon counted as broken."""
    from tests.city.osm_synth import write_synthetic_osm
    from twin.osm.buildings import read_buildings

    a, b = tmp_path / "a.osm", tmp_path / "b.osm"
    counts = write_synthetic_osm(a, blocks_x=3, blocks_y=3, courtyard_every=4)
    write_synthetic_osm(b, blocks_x=3, blocks_y=3, courtyard_every=4)
    assert a.read_bytes() == b.read_bytes()
    extract = tmp_path / EXTRACT_NAME
    write_extract(check_input(a), extract, None)
    shapes, tags, broken = read_buildings(extract)
    assert len(shapes) == counts["buildings"] and broken["broken_multipolygons"] == counts["broken"] == 1
