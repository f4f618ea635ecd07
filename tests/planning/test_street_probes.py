"""The env's street region for Algorithm 1 and its LoS-probe observation."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from tests.conftest import tiny_config
from tests.planning.served import reset_until_served
from twin.coverage.street import StreetMask
from twin.planning import planning_config
from twin.planning.env import PROBE_SCALE, PROBES, UavCoverageEnv, segments_clear
from twin.scenario import Scenario

CFG = planning_config(episode_steps=5, weights="fixed")


@pytest.fixture(scope="module")
def scn(tiny_scenario: Scenario) -> Scenario:
    return Scenario(tiny_config(uavs={"count": 3, "decision_interval_s": 2.0}), tiny_scenario.folder)


@pytest.fixture(scope="module")
def mask(scn: Scenario) -> StreetMask:
    return StreetMask.rasterise(scn.city)


def test_mask_cells_are_the_street_polygons(scn: Scenario, mask: StreetMask) -> None:
    street = shapely.union_all([scn.city.walkable, scn.city.drivable])
    h, w = mask.mask.shape
    j, i = np.mgrid[0:h:7, 0:w:7]
    centres = np.stack([mask.origin[0] + (i.ravel() + 0.5) * mask.cell, mask.origin[1] + (j.ravel() + 0.5) * mask.cell], 1)
    want = shapely.contains_xy(street, centres[:, 0], centres[:, 1])
    assert want.any() and not want.all()
    assert np.array_equal(mask.contains(centres), want)
    assert not mask.contains(np.array([[-1e4, -1e4]])).any()  # off the raster: not street


def test_the_scanline_fill_is_the_cell_centre_test_on_every_cell() -> None:
    """Holes, overlapping parts, slanted and axis-parallel edges, two cell sizes: every cell as
    shapely.contains_xy says for its centre (no centre lies exactly on an edge here: there the
    two may differ by rounding)."""
    from types import SimpleNamespace

    from shapely.geometry import Polygon

    rng = np.random.default_rng(1)
    outer = shapely.box(0.0, 0.0, 60.0, 40.0)
    holes = shapely.union_all([shapely.box(5.0, 5.0, 15.0, 12.5), shapely.Point(40.3, 20.1).buffer(7.3)])
    road = outer.difference(holes)  # one polygon with two holes
    lane = Polygon([(3.5, 30.5), (57.2, 33.7), (55.0, 38.9), (2.0, 35.5)])  # overlaps the road
    star = Polygon([(70 + 9 * np.cos(a) * (1 + (k % 2)), 20 + 9 * np.sin(a) * (1 + (k % 2)))
                    for k, a in enumerate(np.linspace(0, 2 * np.pi, 14, endpoint=False))])
    bits = shapely.union_all([shapely.Point(rng.uniform(0, 90), rng.uniform(0, 40)).buffer(rng.uniform(0.4, 3))
                              for _ in range(25)])
    city = SimpleNamespace(bounds=(-0.25, -0.75, 90.0, 41.0), walkable=shapely.union_all([lane, bits]),
                           drivable=shapely.MultiPolygon([road, star]))
    for cell, x0, y0 in ((1.0, -0.25, -0.75), (0.7, -0.2513, -0.7513)):
        city.bounds = (x0, y0, 90.0, 41.0)
        m = StreetMask.rasterise(city, cell)
        h, w = m.mask.shape
        X, Y = np.meshgrid(m.origin[0] + (np.arange(w) + 0.5) * cell, m.origin[1] + (np.arange(h) + 0.5) * cell)
        want = shapely.contains_xy(shapely.union_all([city.walkable, city.drivable]), X, Y)
        assert want.sum() > 1000
        assert np.array_equal(m.mask, want)


def test_share_counts_the_street_cells_of_a_disc(mask: StreetMask) -> None:
    rng = np.random.default_rng(0)
    h, w = mask.mask.shape
    centres = np.stack([rng.uniform(0, w * mask.cell, 40), rng.uniform(0, h * mask.cell, 40)], 1) + mask.origin
    radii = rng.uniform(2.0, 30.0, 40)
    got = mask.share(centres, radii)
    ys, xs = np.mgrid[0:h, 0:w]
    cx, cy = mask.origin[0] + (xs + 0.5) * mask.cell, mask.origin[1] + (ys + 0.5) * mask.cell
    for k in range(40):
        inside = (cx - centres[k, 0]) ** 2 + (cy - centres[k, 1]) ** 2 <= radii[k] ** 2
        street = (inside & mask.mask).sum()
        want = street / inside.sum() if street else -1.0
        assert got[k] == pytest.approx(want, abs=1e-12), k


def test_street_pis_estimates_the_street_share_of_failures(scn: Scenario) -> None:
    """Unbiased for P(NLoS | the user's reach on the street): means over seeds against a dense
    uniform reference over the same disc and raster."""
    env = UavCoverageEnv(scn, CFG, coverage="pis")
    assert env.coverage.street is not None
    sel = reset_until_served(env)
    svc, w = env.service, env.world
    xy, uav = svc.users.xyz[sel, :2], w.pos[svc.uav[sel]]
    pred = env.coverage.q_pred.advance(w.sample, svc.users.index[sel])
    est = np.array([env.coverage(xy, uav, np.random.default_rng(k), prediction=pred).p_fail for k in range(80)])
    st, r = env.coverage.street, pred.radius
    rng = np.random.default_rng(99)
    for i in range(len(sel)):
        a, t = rng.random(20000), rng.uniform(0, 2 * np.pi, 20000)
        z = xy[i] + r[i] * np.sqrt(a)[:, None] * np.stack([np.cos(t), np.sin(t)], 1)
        on = st.contains(z)
        if not on.any():
            continue
        pts = np.column_stack([z[on], np.full(on.sum(), w.user_height)])
        want = (~segments_clear(w.los, pts, np.repeat(uav[i][None], len(pts), 0))).mean()
        se = est[:, i].std() / np.sqrt(len(est))
        assert abs(est[:, i].mean() - want) <= 4 * se + 0.03, (i, est[:, i].mean(), want)


def test_probes_count_uncovered_users_with_los(scn: Scenario) -> None:
    env = UavCoverageEnv(scn, planning_config(episode_steps=5, weights="fixed", probe_m=40.0), coverage="snapshot")
    env.reset(seed=1)
    got = env._probes()
    assert got.shape == (env.world.n_uavs, PROBES + 2)
    svc, w = env.service, env.world
    sel = np.flatnonzero(svc.users.urllc)
    owner = np.where(svc.q_u, svc.uav[sel], -1)
    for i in range(w.n_uavs):
        here = w.pos[i]
        n = 0
        for k, j in enumerate(sel):
            if owner[k] >= 0 and owner[k] != i:
                continue
            if np.linalg.norm(svc.users.xyz[j] - here) > env.channel.radio.range_m:
                continue
            n += bool(w.los.visible(svc.users.xyz[j][None], here)[0])
        assert got[i, 0] == pytest.approx(min(n / PROBE_SCALE, 1.0))
    assert env.observation_space("uav_0").shape == (env.obs_dim,)


def test_wall_features_measure_the_flight_box_from_the_uav(scn: Scenario) -> None:
    base = UavCoverageEnv(scn, planning_config(episode_steps=5, weights="fixed"), coverage="snapshot")
    env = UavCoverageEnv(scn, planning_config(episode_steps=5, weights="fixed", observe_walls=True),
                         coverage="snapshot")
    assert env.obs_dim == base.obs_dim + 4
    env.reset(seed=3)
    w = env.world
    reach = w.v_max * w.dt_s
    w.pos[0, :2] = [w._lo[0] + 0.25 * reach, w._hi[1] - 0.5 * reach]  # near the west and north walls
    w.pos[1, :2] = 0.5 * (w._lo[:2] + w._hi[:2])  # the box's centre
    walls = env._walls()
    assert walls[0] == pytest.approx([0.25, min(1.0, (w._hi[0] - w.pos[0, 0]) / reach),
                                      min(1.0, (w.pos[0, 1] - w._lo[1]) / reach), 0.5])
    half = 0.5 * (w._hi[:2] - w._lo[:2]) / reach
    assert walls[1] == pytest.approx(np.minimum(1.0, [half[0], half[0], half[1], half[1]]))
    ob = env.observations()
    assert ob["uav_0"][-4:] == pytest.approx(walls[0].astype(np.float32))


def test_the_raster_reaches_the_outer_streets(scn: Scenario, mask: StreetMask) -> None:
    """The outer sidewalks lie past the network's bounds; a user walking there is on the raster."""
    street = shapely.union_all([scn.city.walkable, scn.city.drivable])
    x0, y0, x1, y1 = scn.city.bounds
    outside = shapely.difference(street, shapely.box(x0, y0, x1, y1))
    assert not outside.is_empty  # the tiny city has such streets too
    a0, b0, a1, b1 = outside.bounds
    pts = np.random.default_rng(0).uniform((a0, b0), (a1, b1), size=(20000, 2))
    pts = pts[shapely.contains_xy(outside, pts[:, 0], pts[:, 1])]
    assert len(pts) > 20
    assert mask.contains(pts).mean() > 0.9  # (cells whose centre lies just outside: the rim)
