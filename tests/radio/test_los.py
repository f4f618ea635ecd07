"""LoS engines: the contract, once per engine; the float32 frame; agreement between engines."""

from __future__ import annotations

import inspect
from types import SimpleNamespace

import numpy as np
import pytest
import shapely
import trimesh

from twin.errors import TwinError
from twin.radio.embree import SPLIT_MIN_RAYS, EmbreeLos
from twin.radio.engines import make_los
from twin.radio.los import EPS_M, LosEngine
from twin.radio.shadows import ShadowLos


def build_city(footprints, heights, bounds):
    mesh = (trimesh.util.concatenate([trimesh.creation.extrude_polygon(p, h) for p, h in zip(footprints, heights)])
            if footprints else trimesh.Trimesh(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)))
    return SimpleNamespace(footprints=list(footprints), heights=np.asarray(heights, float), bounds=bounds, mesh=mesh)


# every engine that keeps the contract of twin.radio.los: each contract test runs once per entry
ENGINES = {
    "embree": lambda city: make_los(city, "embree", threads=1),  # the compiled kernel over Embree's C API
    "embreex": lambda city: EmbreeLos(city.mesh, threads=1, direct=False),  # embreex's own calls
    "exact": lambda city: make_los(city, "exact"),  # exact shadows of the prisms
}


@pytest.fixture(params=list(ENGINES))
def engine(request):
    """A function city -> engine, once per engine."""
    return ENGINES[request.param]

@pytest.fixture(scope="module")
def small():
    """A box, a tall box, an L-shaped and a courtyard building in 200 m x 200 m."""
    L = shapely.Polygon([(120, 20), (180, 20), (180, 40), (140, 40), (140, 80), (120, 80)])
    court = shapely.box(20, 120, 80, 180).difference(shapely.box(40, 140, 60, 160))
    return build_city([shapely.box(40, 40, 60, 60), shapely.box(90, 90, 100, 100), L, court],
                      [30.0, 120.0, 40.0, 25.0], (0.0, 0.0, 200.0, 200.0))


@pytest.fixture(scope="module")
def grid_city():
    rng = np.random.default_rng(7)
    fps, hs = [], []
    for i in range(8):
        for j in range(8):
            x0, y0 = i * 187.5 + 12, j * 187.5 + 12
            w, d = rng.uniform(60, 160, 2)
            box = shapely.box(x0, y0, x0 + w, y0 + d)
            if (i + j) % 3 == 0:  # every third lot is L-shaped (non-convex)
                box = box.difference(shapely.box(x0 + w / 2, y0 + d / 2, x0 + w + 1, y0 + d + 1))
            fps.append(box)
            hs.append(rng.uniform(20, 80))
    return build_city(fps, hs, (0.0, 0.0, 1500.0, 1500.0))


def test_every_engine_keeps_the_protocol(engine, small):
    eng = engine(small)
    assert isinstance(eng, LosEngine)
    for name in ("visible", "visible_pairs", "visible_segments", "visible_segments_unchecked", "uav_inside", "close"):
        want = list(inspect.signature(getattr(LosEngine, name)).parameters)[1:]
        assert list(inspect.signature(getattr(eng, name)).parameters) == want, name


def test_blocked_and_clear(engine, small):
    uav = np.array([50.0, 10.0, 20.0])
    pts = np.array([[50.0, 90.0, 1.5],    # behind the 30 m box, UAV at 20 m: blocked
                    [10.0, 10.0, 1.5],    # open street
                    [50.0, 30.0, 1.5]])   # between UAV and box
    eng = engine(small)
    assert eng.visible(pts, uav).tolist() == [False, True, True]
    assert eng.visible_segments(pts, np.tile(uav, (3, 1))).tolist() == [False, True, True]
    assert eng.visible_segments_unchecked(pts, np.tile(uav, (3, 1))).tolist() == [False, True, True]


def test_building_behind_uav_does_not_block(engine, small):
    # the 120 m tower lies beyond the UAV on the same line: whole-ray tests would call it blocked
    uav = np.array([85.0, 85.0, 60.0])
    pts = np.array([[70.0, 70.0, 1.5]])
    assert engine(small).visible(pts, uav).tolist() == [True]
    d = uav - pts[0]
    assert small.mesh.ray.intersects_any(pts, d[None])[0]  # what the trimesh query would say


def test_point_inside_building_is_nlos(engine, small):
    uav = np.array([10.0, 10.0, 100.0])
    pts = np.array([[50.0, 50.0, 1.5], [50.0, 50.0, 29.0], [130.0, 70.0, 5.0]])
    assert not engine(small).visible(pts, uav).any()


def test_courtyard_and_roof(engine, small):
    uav = np.array([50.0, 150.0, 100.0])   # straight above the courtyard of the 25 m building
    pts = np.array([[50.0, 150.0, 1.5],    # in the courtyard: clear
                    [30.0, 130.0, 1.5],    # inside the ring building: NLoS
                    [50.0, 50.0, 30.5]])   # just above the 30 m roof, line clear of the ring
    assert engine(small).visible(pts, uav).tolist() == [True, False, True]


def test_nonconvex_notch_is_visible(engine, small):
    # a point in the L's notch, UAV beyond it: inside the footprint's convex hull (so inside any
    # hull-based shadow) yet the segment never meets the L
    uav = np.array([200.0, 100.0, 60.0])
    pts = np.array([[150.0, 55.0, 1.5]])
    assert shapely.Point(150, 55).within(small.footprints[2].convex_hull)
    assert engine(small).visible(pts, uav).tolist() == [True]


def test_uav_inside_building_sees_nothing(engine, small):
    uav = np.array([50.0, 50.0, 20.0])
    pts = np.array([[10.0, 10.0, 1.5], [50.0, 50.0, 5.0], [190.0, 190.0, 1.5]])
    eng = engine(small)
    assert not eng.visible(pts, uav).any()
    assert not eng.visible_pairs(pts, uav[None]).any()
    assert not eng.visible_segments(pts, np.tile(uav, (3, 1))).any()
    assert eng.uav_inside(uav)
    assert eng.uav_inside(np.array([50.0, 50.0, 30.0]))  # on the roof: inside the closed prism
    assert not eng.uav_inside(np.array([50.0, 50.0, 31.0]))
    assert not eng.uav_inside(np.array([10.0, 10.0, 5.0]))


def test_zero_length_segment_is_visible(engine, small):
    uav = np.array([10.0, 10.0, 50.0])
    eng = engine(small)
    assert eng.visible(uav[None], uav).tolist() == [True]
    assert eng.visible(np.array([[10.0, 10.0, 50.0 - EPS_M / 2]]), uav).tolist() == [True]
    assert eng.visible_segments(uav[None], uav[None]).tolist() == [True]


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_nonfinite_points_raise(engine, small, bad):
    uav = np.array([10.0, 10.0, 50.0])
    pts = np.array([[1.0, 2.0, 1.5], [bad, 2.0, 1.5]])
    eng = engine(small)
    with pytest.raises(TwinError, match="not finite"):
        eng.visible(pts, uav)
    with pytest.raises(TwinError, match="not finite"):
        eng.visible(pts[:1], np.array([bad, 0.0, 50.0]))
    with pytest.raises(TwinError, match="not finite"):
        eng.visible_pairs(pts, uav[None])
    with pytest.raises(TwinError, match="not finite"):
        eng.visible_segments(pts, np.tile(uav, (2, 1)))
    with pytest.raises(TwinError, match="not finite"):
        eng.uav_inside(np.array([bad, 0.0, 50.0]))


def test_below_ground_and_bad_shapes_raise(engine, small):
    eng = engine(small)
    with pytest.raises(TwinError, match="below ground"):
        eng.visible(np.array([[1.0, 2.0, -0.1]]), np.array([10.0, 10.0, 50.0]))
    with pytest.raises(TwinError, match="below ground"):
        eng.visible(np.array([[1.0, 2.0, 1.5]]), np.array([10.0, 10.0, -1.0]))
    with pytest.raises(TwinError, match="shape"):
        eng.visible(np.zeros((4, 2)), np.array([10.0, 10.0, 50.0]))
    with pytest.raises(TwinError, match="match row for row"):
        eng.visible_segments(np.zeros((4, 3)), np.zeros((3, 3)))
    assert eng.visible(np.zeros((0, 3)), np.array([1.0, 1.0, 9.0])).shape == (0,)
    assert eng.visible_segments(np.zeros((0, 3)), np.zeros((0, 3))).shape == (0,)
    assert eng.visible_pairs(np.zeros((0, 3)), np.ones((2, 3))).shape == (0, 2)


def test_empty_city_sees_everything(engine):
    city = build_city([], [], (0.0, 0.0, 100.0, 100.0))
    pts = np.random.default_rng(0).uniform(0, 100, (50, 3))
    uavs = np.random.default_rng(1).uniform(0, 100, (50, 3))
    eng = engine(city)
    assert eng.visible(pts, np.array([50.0, 50.0, 30.0])).all()
    assert eng.visible_segments(pts, uavs).all() and eng.visible_segments_unchecked(pts, uavs).all()
    assert eng.visible_pairs(pts, uavs[:3]).all()
    assert not eng.uav_inside(np.array([50.0, 50.0, 30.0]))


def test_empty_city_has_no_shadow():
    sh = ShadowLos([], [], (0.0, 0.0, 100.0, 100.0))
    assert sh.nlos_fraction(shapely.Point(50, 50).buffer(15), np.array([50.0, 50.0, 30.0]), 1.5) == 0.0


def test_close_twice_and_context_manager(engine, small):
    pts, uav = np.array([[50.0, 90.0, 1.5], [10.0, 10.0, 1.5]]), np.array([50.0, 10.0, 20.0])
    with engine(small) as eng:
        want = eng.visible(pts, uav)
    eng.close()
    assert np.array_equal(eng.visible(pts, uav), want)  # it still answers


def test_unknown_engine(small):
    with pytest.raises(TwinError, match="unknown LoS engine"):
        make_los(small, "magic")


@pytest.mark.parametrize("offset", [(0.0, 0.0), (1400.0, 1400.0), (500_000.0, 5_400_000.0)])
def test_float32_frame_grazing_segments(engine, offset):
    """Segments passing 5 mm from a corner stay right far from the world origin (UTM-like)."""
    ox, oy = offset
    fps = [shapely.box(ox, oy, ox + 10, oy + 10), shapely.box(ox + 1490, oy + 1490, ox + 1500, oy + 1500)]
    city = build_city(fps, [50.0, 50.0], (ox, oy, ox + 1500, oy + 1500))
    for side, expect in [(+0.005, True), (-0.005, False)]:
        # a segment parallel to the wall x = ox + 10, 5 mm outside / inside it, below the roof
        x = ox + 10.0 + side
        uav = np.array([x, oy - 50.0, 40.0])
        pt = np.array([[x, oy + 60.0, 1.5]])
        assert engine(city).visible(pt, uav).tolist() == [expect], side


def test_engines_agree_on_random_segments(grid_city):
    rng = np.random.default_rng(3)
    embree, exact = make_los(grid_city, "embree", threads=1), make_los(grid_city, "exact")
    n = 20_000
    pts = np.c_[rng.uniform(0, 1500, (n, 2)), rng.choice([1.5, 1.5, 0.0, 10.0, 45.0], n)]
    uavs = np.c_[pts[:, :2] + rng.uniform(-300, 300, (n, 2)), rng.uniform(22, 150, n)]
    uavs[:, :2] = np.clip(uavs[:, :2], 0, 1500)
    a = embree.visible_segments(pts, uavs)
    b = exact.visible_segments(pts, uavs)
    agree = np.mean(a == b)
    assert agree >= 0.999
    # every disagreement is a segment within a few EPS_M of a building surface: the answer of the
    # exact engine changes when buildings grow or shrink by that much
    bad = np.flatnonzero(a != b)
    if len(bad):
        tol = 3 * EPS_M
        grow = ShadowLos([f.buffer(tol, join_style="mitre") for f in grid_city.footprints],
                         grid_city.heights + tol, grid_city.bounds)
        shrink = ShadowLos([f.buffer(-tol, join_style="mitre") for f in grid_city.footprints],
                           grid_city.heights - tol, grid_city.bounds)
        for i in bad:
            g = grow.blocked_segments(pts[i:i + 1], uavs[i])[0]
            s = shrink.blocked_segments(pts[i:i + 1], uavs[i])[0]
            assert g != s, (pts[i], uavs[i])


def test_shadow_lookup_equals_segment_test(grid_city):
    exact = ShadowLos(grid_city.footprints, grid_city.heights, grid_city.bounds)
    rng = np.random.default_rng(5)
    for z in (22.0, 70.0, 150.0):
        uav = np.array([rng.uniform(200, 1300), rng.uniform(200, 1300), z])
        pts = np.c_[rng.uniform(0, 1500, (3000, 2)), np.full(3000, 1.5)]
        assert np.array_equal(exact.visible(pts, uav), ~exact.blocked_segments(pts, uav))


def test_nlos_fraction_matches_sampling(grid_city):
    exact = ShadowLos(grid_city.footprints, grid_city.heights, grid_city.bounds)
    rng = np.random.default_rng(11)
    uav = np.array([700.0, 650.0, 60.0])
    checked = 0
    for c in rng.uniform(300, 1200, (40, 2)):
        disc = shapely.Point(c).buffer(15.0, quad_segs=16)
        f = exact.nlos_fraction(disc, uav, 1.5)
        assert 0.0 <= f <= 1.0
        if 0.0 < f < 1.0:
            pts = shapely.get_coordinates(shapely.points(rng.uniform(c - 15, c + 15, (20_000, 2))))
            pts = pts[shapely.contains_xy(disc, pts[:, 0], pts[:, 1])]
            blocked = exact.blocked_segments(np.c_[pts, np.full(len(pts), 1.5)], uav)
            assert abs(blocked.mean() - f) < 0.02
            checked += 1
    assert checked >= 3
    with pytest.raises(TwinError, match="positive area"):
        exact.nlos_fraction(shapely.Point(1, 1), uav, 1.5)
    shadow = exact.shadow(uav, 1.5)
    assert shadow.area > 0 and shapely.within(shadow, exact.clip_box)


def test_pairs_and_segments_are_consistent(engine, grid_city):
    rng = np.random.default_rng(9)
    pts = np.c_[rng.uniform(0, 1500, (300, 2)), np.full(300, 1.5)]
    uavs = np.c_[rng.uniform(0, 1500, (4, 2)), rng.uniform(22, 150, 4)]
    eng = engine(grid_city)
    pairs = eng.visible_pairs(pts, uavs)
    assert pairs.shape == (300, 4)
    for j in range(4):
        assert np.array_equal(pairs[:, j], eng.visible(pts, uavs[j]))
    seg = eng.visible_segments(np.repeat(pts, 4, axis=0), np.tile(uavs, (300, 1)))
    assert np.array_equal(seg.reshape(300, 4), pairs)


def test_unchecked_segments_equal_checked_ones(engine, grid_city):
    """For input the caller guarantees (UAVs outside buildings), the unchecked call answers as
    the checked one, on few and on many segments per pose."""
    rng = np.random.default_rng(4)
    pts, uavs = _random_segments(rng, 6000, 1500.0)
    uavs[:, 2] = np.maximum(uavs[:, 2], 85.0)  # above every roof
    eng = engine(grid_city)
    assert np.array_equal(eng.visible_segments_unchecked(pts, uavs), eng.visible_segments(pts, uavs))
    one = np.tile(uavs[0], (len(pts), 1))
    assert np.array_equal(eng.visible_segments_unchecked(pts, one), eng.visible(pts, uavs[0]))


def test_threads_give_the_same_answers(grid_city):
    rng = np.random.default_rng(1)
    n = 4 * SPLIT_MIN_RAYS + 5000
    pts = np.c_[rng.uniform(0, 1500, (n, 2)), np.full(n, 1.5)]
    uavs = np.repeat(np.c_[rng.uniform(0, 1500, (5, 2)), rng.uniform(22, 150, 5)], -(-n // 5), axis=0)[:n]
    one = EmbreeLos(grid_city.mesh, threads=1)
    expect = one.visible_segments(pts, uavs)
    with EmbreeLos(grid_city.mesh, threads=3) as three:
        assert three.kernel == "direct"
        for _ in range(3):
            assert np.array_equal(three.visible_segments(pts, uavs), expect)
        assert three._pool is not None  # the batch was shared
        assert np.array_equal(three.visible(pts, uavs[0]), one.visible(pts, uavs[0]))
    three.close()  # twice is fine
    assert np.array_equal(three.visible_segments(pts, uavs), expect)  # and it still answers


def test_direct_kernel_and_embreex_agree(grid_city):
    """The compiled loop over Embree's C API (cast from the point, culled in the loop) and
    embreex's own calls (cast from the UAV, culled in numpy) give the same flags."""
    rng = np.random.default_rng(5)
    pts, uavs = _random_segments(rng, 50_000, 1500.0)
    uavs[:, 2] = np.maximum(uavs[:, 2], 1.0)
    direct = EmbreeLos(grid_city.mesh, threads=1)
    fallback = EmbreeLos(grid_city.mesh, threads=1, direct=False)
    assert direct.kernel == "direct" and fallback.kernel == "embreex"
    a, b = direct.visible_segments(pts, uavs), fallback.visible_segments(pts, uavs)
    assert np.mean(a == b) >= 0.9999  # float32 rounding within EPS_M of a surface may differ
    assert 0.05 < direct.culled / direct.traced < 0.95
    fast = direct.visible_segments_unchecked(pts, uavs)
    outside = ~np.array([direct.uav_inside(u) for u in uavs])
    assert np.array_equal(fast[outside], a[outside])


def _random_segments(rng, n, size, zmax=150.0):
    pts = np.c_[rng.uniform(0, size, (n, 2)), rng.choice([0.0, 1.5, 1.5, 10.0, 45.0], n)]
    uavs = np.c_[np.clip(pts[:, :2] + rng.uniform(-300, 300, (n, 2)), 0, size), rng.uniform(0.0, zmax, n)]
    return pts, uavs


@pytest.mark.parametrize("city_name", ["grid_city", "small"])
def test_culled_and_unculled_answers_are_identical(city_name, request):
    """The samples that prove a segment blocked before tracing never change an answer: on a built
    city, tracing with and without culling gives the same flags for every segment (points inside
    buildings, on roofs, UAVs inside buildings and below roofs included)."""
    city = request.getfixturevalue(city_name)
    size = city.bounds[2]
    eng = EmbreeLos(city.mesh, threads=1)
    assert eng._grid is not None  # closed prisms: culling is on
    rng = np.random.default_rng(13)
    pts, uavs = _random_segments(rng, 60_000, size)
    # points and UAVs inside buildings, and segments along the roofs and walls
    inside = np.c_[rng.uniform(0, size, (5000, 2)), rng.uniform(0, 80, 5000)]
    pts = np.r_[pts, inside, inside[::-1]]
    uavs = np.r_[uavs, uavs[:5000], inside]
    culled, plain = np.empty(len(pts), bool), np.empty(len(pts), bool)
    eng._tracer.trace(pts, uavs, culled)
    eng._tracer.trace(pts, uavs, plain, cull=False)
    # the raw traces differ only where the UAV is inside a building (which then sees nothing)
    differ = np.flatnonzero(culled != plain)
    assert all(eng.uav_inside(uavs[i]) for i in differ)
    # the public answers are identical
    unculled = EmbreeLos(city.mesh, threads=1, cull=False)
    assert np.array_equal(eng.visible_segments(pts, uavs), unculled.visible_segments(pts, uavs))
    assert np.array_equal(eng.visible_pairs(pts[:3000], uavs[:7]), unculled.visible_pairs(pts[:3000], uavs[:7]))
    proven = 0
    for a in range(0, len(pts), 8192):
        k = eng._tracer.prepare(pts[a:a + 8192], uavs[a:a + 8192])
        proven += int(eng._tracer.proven_blocked(k).sum())
    assert proven > 0.05 * len(pts)  # the test exercises the culling
    # and the raw embreex trace, every segment traced, agrees where the UAV is outside
    outside = ~np.array([eng.uav_inside(u) for u in uavs])
    traced = EmbreeLos(city.mesh, threads=1, direct=False, cull=False)
    assert np.array_equal(culled[outside], traced.visible_segments(pts, uavs)[outside])
    assert traced.culled == 0 and traced.traced == len(pts)


def test_courtyard_is_not_solid(small):
    eng = EmbreeLos(small.mesh, threads=1)
    g = eng._grid
    for x, y, solid in [(50.0, 150.0, False), (30.0, 130.0, True), (50.0, 50.0, True), (10.0, 10.0, False),
                        (150.0, 55.0, False)]:
        xs, ys = (x - eng.origin[0] - g.x0) * g.ig, (y - eng.origin[1] - g.y0) * g.ig
        assert np.isfinite(g.top[int(xs) * g.ny + int(ys)]) == solid, (x, y)


def test_open_mesh_is_not_culled(small):
    mesh = small.mesh.copy()
    mesh.update_faces(np.arange(1, len(mesh.faces)))  # one triangle missing: not watertight
    eng = EmbreeLos(mesh, threads=1)
    assert eng._grid is None
    pts = np.array([[50.0, 90.0, 1.5], [10.0, 10.0, 1.5]])
    assert eng.visible(pts, np.array([50.0, 10.0, 20.0])).tolist() == [False, True]


def test_two_sided_sheets_are_not_solid():
    # two horizontal two-sided squares (closed as a surface, but enclosing nothing): no culling,
    # and a segment between them is clear
    sq = np.array([[0, 0, 0], [10, 0, 0], [10, 10, 0], [0, 10, 0]], float)
    verts = np.r_[sq, sq + [0, 0, 10]]
    faces = []
    for o in (0, 4):
        for tri in ([0, 1, 2], [0, 2, 3]):
            faces += [[o + i for i in tri], [o + i for i in tri[::-1]]]
    mesh = trimesh.Trimesh(verts, np.array(faces), process=False)
    eng = EmbreeLos(mesh, threads=1)
    assert eng._grid is None
    assert eng.visible(np.array([[5.0, 5.0, 4.0]]), np.array([-20.0, 5.0, 6.0])).tolist() == [True]


def test_concurrent_calls_from_threads(grid_city):
    from concurrent.futures import ThreadPoolExecutor

    rng = np.random.default_rng(21)
    pts, uavs = _random_segments(rng, 20_000, 1500.0)
    eng = EmbreeLos(grid_city.mesh, threads=1)
    expect = eng.visible_segments(pts, uavs)
    with ThreadPoolExecutor(4) as pool:
        results = list(pool.map(lambda i: eng.visible_segments(pts[i:], uavs[i:]), range(0, 8000, 1000)))
    for i, r in zip(range(0, 8000, 1000), results):
        assert np.array_equal(r, expect[i:])


def test_without_direct_calls_the_engine_falls_back(grid_city, monkeypatch, caplog):
    """No libembree4 / numba: a warning, embreex's calls, the same answers."""
    import twin.radio.embree_direct as ed

    rng = np.random.default_rng(6)
    pts, uavs = _random_segments(rng, 5000, 1500.0)
    uavs[:, 2] = np.maximum(uavs[:, 2], 1.0)
    want = EmbreeLos(grid_city.mesh, threads=1, direct=False).visible_segments(pts, uavs)
    monkeypatch.setattr(ed, "_KERNEL", None)
    monkeypatch.setattr(ed, "_WHY", "direct Embree calls unavailable: OSError: no libembree4")
    with caplog.at_level("WARNING"):
        eng = EmbreeLos(grid_city.mesh, threads=2)
    assert eng.kernel == "embreex" and "no libembree4" in caplog.text
    assert np.array_equal(eng.visible_segments(pts, uavs), want)
    assert np.array_equal(eng.visible_segments_unchecked(pts, uavs)[uavs[:, 2] > 90], want[uavs[:, 2] > 90])
