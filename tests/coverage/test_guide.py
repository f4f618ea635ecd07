"""The compiled failure-aware guide on box and irregular (L-shaped, courtyard) cities: its pieces
against the exact shadows of the coarse city, its density against its draws, and the estimate's
unbiasedness against the exact shadow truth with real Embree rays."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from twin.city.mesh import extrude
from twin.coverage.estimators import exact, failure_aware_is
from twin.coverage.guide import MAX_VERTICES, CoarseCity, Guide
from twin.coverage.region import Discs
from twin.errors import TwinError
from twin.radio.embree import EmbreeLos
from twin.radio.shadows import ShadowLos

H = 1.5
BOUNDS = (-150.0, -150.0, 150.0, 150.0)


def _irregular() -> tuple[list, np.ndarray]:
    ell = shapely.Polygon([(10, -20), (40, -20), (40, -10), (20, -10), (20, 15), (10, 15)])
    court = shapely.Polygon([(-60, -30), (-20, -30), (-20, 10), (-60, 10)],
                            [[(-50, -20), (-30, -20), (-30, 0), (-50, 0)]])
    star = shapely.Point(50, 50).buffer(12, quad_segs=8).difference(shapely.box(50, 50, 70, 70))
    box = shapely.box(-40, 40, -25, 70)
    return [ell, court, star, box], np.array([25.0, 18.0, 40.0, 12.0])


def _cases(rng: np.random.Generator, k: int) -> tuple[Discs, np.ndarray]:
    centers = rng.uniform(-90, 90, (k, 2))
    radii = rng.uniform(2.0, 15.0, k)
    ang = rng.uniform(0, 2 * np.pi, k)
    d = rng.uniform(0, 120, k)
    uavs = np.column_stack([centers[:, 0] + d * np.cos(ang), centers[:, 1] + d * np.sin(ang),
                            rng.uniform(30.0, 80.0, k)])
    return Discs(centers, radii), uavs


@pytest.fixture(scope="module")
def city() -> dict:
    fp, h = _irregular()
    coarse = CoarseCity(fp, h)
    return {"fp": fp, "h": h, "coarse": coarse, "emb": EmbreeLos(extrude(fp, h), threads=1),
            "exact": ShadowLos(fp, h, BOUNDS),
            "coarse_exact": ShadowLos(coarse.polygons(), coarse.height, BOUNDS)}


def test_coarse_city_covers_the_buildings_in_convex_parts(city: dict) -> None:
    polys = city["coarse"].polygons()
    assert city["coarse"].count > 4  # the L, the courtyard and the cut disc are split
    union = shapely.union_all(polys)
    for p in city["fp"]:
        assert union.buffer(1e-6).contains(p)
    assert shapely.union_all(city["fp"]).area > 0.9 * union.area  # close to the buildings, unlike their hulls
    for q in polys:
        assert len(q.exterior.coords) - 1 <= MAX_VERTICES
        assert q.convex_hull.area <= q.area * (1 + 1e-9)


def test_pieces_are_the_coarse_shadow_inside_the_disc(city: dict) -> None:
    d, uavs = _cases(np.random.default_rng(0), 60)
    g = Guide(d, city["coarse"], uavs, H, 0.9)
    circles = d.polygons()
    kinds = set()
    for i in range(len(d)):
        truth = shapely.intersection(city["coarse_exact"].shadow(uavs[i], H), circles[i])
        if g.beta_row[i] == 0:  # no piece, or the disc is all coarse shadow: U(C) alone
            assert min(truth.area, circles[i].area - truth.area) <= 1e-6 * circles[i].area + 1e-6, i
            kinds.add("none" if truth.area < 0.5 * circles[i].area else "full")
            continue
        pieces = [shapely.Polygon(g.verts[p, :g.nv[p]]) for p in range(g.row_start[i], g.row_start[i + 1])
                  if g.area[p] > 0]
        mine = shapely.intersection(shapely.union_all(pieces), circles[i])
        assert abs(mine.area - truth.area) <= 1e-6 * circles[i].area + 1e-6, i
        kinds.add("partial")
    assert kinds == {"none", "full", "partial"}


def test_density_is_normalised_and_matches_the_draws(city: dict) -> None:
    d, uavs = _cases(np.random.default_rng(1), 40)
    g = Guide(d, city["coarse"], uavs, H, 0.9)
    rows = np.flatnonzero(g.beta_row > 0)
    assert len(rows) >= 5
    n = 20_000
    z = g.sample(n, np.random.default_rng(2))
    q = g.pdf(z)
    inside = d.contains(z)
    assert (q > 0).all()  # every draw lies where the density is positive
    circles = d.polygons()
    for i in rows:
        pieces = [shapely.Polygon(g.verts[p, :g.nv[p]]) for p in range(g.row_start[i], g.row_start[i + 1])
                  if g.area[p] > 0]
        assert abs(sum(p.area for p in pieces) - g.total[i]) <= 1e-9 * g.total[i]  # q_G integrates to 1
        # the share of draws inside C against the density's mass there
        want = 0.1 + 0.9 * sum(shapely.intersection(p, circles[i]).area for p in pieces) / g.total[i]
        ins = inside[i]
        got = ins.mean()
        assert abs(got - want) <= 4 * np.sqrt(want * (1 - want) / n) + 1e-3, (i, got, want)
        # E_q[1_C / q] = |C|: the density at the draws is the one they were drawn from
        t = np.where(ins, 1.0 / q[i], 0.0)
        assert abs(t.mean() - d.area[i]) <= 4 * t.std() / np.sqrt(n), (i, t.mean(), d.area[i])


@pytest.mark.parametrize("kind", ["box", "irregular"])
def test_failure_aware_is_unbiased(city: dict, kind: str) -> None:
    if kind == "box":
        fp = [shapely.box(10.0, -5.0, 20.0, 5.0), shapely.box(-30, 20, -10, 35)]
        h = np.array([30.0, 20.0])
        emb, ex, coarse = EmbreeLos(extrude(fp, h), threads=1), ShadowLos(fp, h, BOUNDS), CoarseCity(fp, h)
    else:
        emb, ex, coarse = city["emb"], city["exact"], city["coarse"]
    d, uavs = _cases(np.random.default_rng(3), 200)
    p = exact(ex, d, uavs, H).p_fail
    sel = np.flatnonzero((p > 0) & (p < 1))[:12]
    assert len(sel) >= 8
    d, uavs, p = d.take(sel), uavs[sel], p[sel]
    r = 300
    rep = np.repeat(np.arange(len(d)), r)
    e = failure_aware_is(emb, d.take(rep), coarse, 100, np.random.default_rng(4), uavs[rep], H)
    est = e.p_fail.reshape(len(d), r)
    mean, se = est.mean(1), est.std(1, ddof=1) / np.sqrt(r)
    assert np.all(np.abs(mean - p) <= 4 * se + 2e-3), (mean, p, se)
    assert (e.rays <= 100).all() and e.rays.mean() >= 95


def test_same_seed_same_estimate(city: dict) -> None:
    d, uavs = _cases(np.random.default_rng(5), 20)
    a = failure_aware_is(city["emb"], d, city["coarse"], 50, np.random.default_rng(9), uavs, H)
    b = failure_aware_is(city["emb"], d, city["coarse"], 50, np.random.default_rng(9), uavs, H)
    assert np.array_equal(a.p_fail, b.p_fail) and np.array_equal(a.rays, b.rays)


@pytest.mark.parametrize("kind", ["box", "irregular"])
def test_cross_entropy_is_unbiased(city: dict, kind: str) -> None:
    from twin.coverage.adaptive import cross_entropy

    if kind == "box":
        fp, h = [shapely.box(10.0, -5.0, 20.0, 5.0), shapely.box(-30, 20, -10, 35)], np.array([30.0, 20.0])
        emb, ex = EmbreeLos(extrude(fp, h), threads=1), ShadowLos(fp, h, BOUNDS)
    else:
        emb, ex = city["emb"], city["exact"]
    d, uavs = _cases(np.random.default_rng(6), 200)
    p = exact(ex, d, uavs, H).p_fail
    sel = np.flatnonzero((p > 0) & (p < 1))[:12]
    d, uavs, p = d.take(sel), uavs[sel], p[sel]
    r = 300
    rep = np.repeat(np.arange(len(d)), r)
    e = cross_entropy(emb, d.take(rep), 50, np.random.default_rng(7), uavs[rep], H)
    est = e.p_fail.reshape(len(d), r)
    mean, se = est.mean(1), est.std(1, ddof=1) / np.sqrt(r)
    assert np.all(np.abs(mean - p) <= 4 * se + 2e-3), (mean, p, se)
    assert (e.rays <= 50).all()


def test_planning_coverage_check_fa_mode(city: dict) -> None:
    from types import SimpleNamespace

    from twin.coverage.check import CoverageCheck
    from twin.coverage.proposals import constant_velocity
    from twin.coverage.qpred import Prediction

    cfg = SimpleNamespace(alpha=0.6, samples=100, epsilon=0.01, min_radius_m=0.5)
    check = CoverageCheck(city["emb"], cfg, H, "fa", q_pred=object(), coarse=city["coarse"])
    d, uavs = _cases(np.random.default_rng(8), 200)
    p = exact(city["exact"], d, uavs, H).p_fail
    sel = np.flatnonzero((p > 0.01) & (p < 0.5))[:6]
    assert len(sel) >= 3
    vel = np.column_stack([d.radii[sel] / 10.0, np.zeros(len(sel))])  # |v| dt = the disc's radius
    r = 200
    rep = np.repeat(np.arange(len(sel)), r)
    xy = d.centers[sel][rep]
    pred = Prediction(constant_velocity(xy, vel[rep], 10.0, 0.5), d.radii[sel][rep])
    res = check(xy, uavs[sel][rep], np.random.default_rng(9), prediction=pred)
    q, pf, rays = res.q_u, res.p_fail, res.total_rays
    est = pf.reshape(len(sel), r)
    se = est.std(1, ddof=1) / np.sqrt(r)
    assert np.all(np.abs(est.mean(1) - p[sel]) <= 4 * se + 2e-3), (est.mean(1), p[sel])
    assert q.dtype == bool and np.array_equal(q, pf < 0.01) and 0 < rays <= 100 * len(rep)
    with pytest.raises(TwinError, match="coarse city"):
        CoverageCheck(city["emb"], cfg, H, "fa", q_pred=object())
