from __future__ import annotations

import numpy as np
import shapely
from shapely.geometry import LineString, Polygon, box

from twin.city.buildings import blocks, draw_heights, lots
from twin.city.mesh import extrude
from twin.config import BuildingsConfig


def test_no_building_covers_a_lane_or_junction(tiny_scenario) -> None:
    city = tiny_scenario.city
    assert len(city.footprints) > 0
    tree = shapely.STRtree(city.footprints)
    for lane in city.lanes:
        surface = LineString(lane.shape).buffer(lane.width_m / 2, cap_style="flat")
        hits = tree.query(surface, predicate="intersects")
        assert len(hits) == 0, f"lane {lane.id} ({lane.kind}) under building {hits}"
    assert not shapely.union_all(city.footprints).intersects(city.drivable)
    assert not shapely.union_all(city.footprints).intersects(city.walkable)


def test_footprints_heights_and_mesh_agree(tiny_scenario) -> None:
    city = tiny_scenario.city
    cfg = tiny_scenario.config.buildings
    assert len(city.heights) == len(city.footprints)
    assert city.heights.min() >= cfg.height_min_m and city.heights.max() <= cfg.height_max_m
    assert all(p.is_valid and p.area >= cfg.min_area_m2 for p in city.footprints)
    # disjoint footprints
    total = sum(p.area for p in city.footprints)
    assert abs(shapely.union_all(city.footprints).area - total) < 1e-6 * total
    mesh = city.mesh
    assert mesh.is_watertight
    assert abs(mesh.bounds[0][2]) < 1e-9 and abs(mesh.bounds[1][2] - city.heights.max()) < 1e-9
    assert abs(mesh.volume - float(np.dot([p.area for p in city.footprints], city.heights))) < 1e-3 * mesh.volume


def test_blocks_and_lots_on_a_cross() -> None:
    streets = shapely.union(box(45, 0, 55, 100), box(0, 45, 100, 55))
    faces = blocks(streets, (0, 0, 100, 100))
    assert len(faces) == 4
    cfg = BuildingsConfig(setback_m=2.0, lots_x=2, lots_y=1, lot_gap_m=4.0, min_area_m2=1.0)
    pieces = lots(faces[0], cfg)
    assert len(pieces) == 2
    assert all(not p.intersects(streets) for p in pieces)
    assert abs(pieces[0].distance(pieces[1]) - 4.0) < 1e-9


def test_heights_are_seeded_and_in_range() -> None:
    cfg = BuildingsConfig(height_min_m=20, height_max_m=80, height_distribution="lognormal")
    a = draw_heights(500, cfg, np.random.default_rng(1))
    b = draw_heights(500, cfg, np.random.default_rng(1))
    assert np.array_equal(a, b) and a.min() >= 20 and a.max() <= 80


def test_extrude_non_convex_footprint() -> None:
    ell = Polygon([(0, 0), (10, 0), (10, 4), (4, 4), (4, 10), (0, 10)])
    mesh = extrude([ell], np.array([12.0]))
    assert mesh.is_watertight and abs(mesh.volume - ell.area * 12.0) < 1e-6
    assert set(mesh.face_attributes["building"]) == {0}


def test_city_roundtrip(tiny_scenario, tmp_path) -> None:
    from twin.city.model import City

    city = tiny_scenario.city
    city.save(tmp_path)
    back = City.load(tmp_path)
    assert back.bounds == city.bounds
    assert np.array_equal(back.heights, city.heights)
    assert all(a.equals(b) for a, b in zip(back.footprints, city.footprints))
    assert len(back.lanes) == len(city.lanes) and back.walkable.equals(city.walkable)
    assert len(back.mesh.faces) == len(city.mesh.faces)
