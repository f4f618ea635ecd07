"""The planning env's street region and `twin verify`'s are one region: C = disc ∩ (walkable ∪
drivable) for every user, pedestrian or vehicle. The env represents it on the street raster
(:class:`twin.coverage.street.StreetMask` through :class:`twin.coverage.check.CoverageCheck`),
`twin verify` by polygons (:func:`twin.coverage.verify.make_region`, the exact engine). On the tiny
scenario's real (user, UAV) cases the two give the same street share of the disc and the same P_f
within the raster's resolution and the Monte-Carlo error.

Tolerance. The raster calls a point street when the centre of its 1 m cell is, so along C's
boundary (the disc's rim where it crosses street, and the street's edges inside the disc) the two
sets differ by about half a cell either way: |C| by up to cell L / 2, L = C's perimeter, and
|F ∩ C| (F the NLoS set) by up to cell L_F / 2, L_F the length of C's boundary in F. Hence
|share_raster - |C| / |D|| <= cell L / (2 |D|), and P_f = |F ∩ C| / |C| moves by at most
cell (L_F + P_f L) / (2 |C|), to which 4 standard errors of the env's uniform estimate are added
(taken at the exact P_f: a sample SE is 0 when no draw fails). On the 40 cases here the shares
use at most 0.29 of their tolerance (|difference| <= 0.016) and P_f 0.12 of its; a pedestrian's
disc cut to the walkable area alone misses the share by up to 0.32, 2.9 times its tolerance.

The raster covers the city's bounds and the outer streets reach a few metres past them, so the
cases are the discs that lie inside the bounds (docs/COVERAGE.md, known limits).
"""

from __future__ import annotations

import numpy as np
import shapely

from twin.coverage.cases import decision_steps, step_cases, store_step
from twin.coverage.check import CoverageCheck
from twin.coverage.qpred import ConstantVelocity, Prediction
from twin.coverage.street import StreetMask
from twin.coverage.verify import make_region, run_verify

N = 20_000
"""Uniform draws per case for the env's estimate (SE <= 0.0035 / street share)."""


def test_the_env_raster_and_twin_verify_polygons_are_one_street_region(tiny_scenario) -> None:  # noqa: ANN001
    scn = tiny_scenario
    assert scn.config.coverage.region == "street"  # the default: what the env and twin verify read
    mask = StreetMask.of(scn)
    cov = scn.config.coverage
    check = CoverageCheck(scn.los, cov, scn.config.radio.user_height_m, "uniform", street=mask, samples=N)
    cv = ConstantVelocity(scn.traffic, scn.config.uavs.decision_interval_s, cov.min_radius_m)
    shadows, h = scn.los_engine("exact"), scn.config.radio.user_height_m
    x0, y0, x1, y1 = scn.city.bounds
    got = []  # per case: raster share, polygon share, env P_f, twin verify's P_f, SE, P_f and share tolerances
    for s in range(1, len(decision_steps(scn))):
        k = store_step(scn, s)
        c = step_cases(scn, k, uavs="both")  # the cases twin verify --uavs both checks at step s
        if len(c) == 0:
            continue
        ver = run_verify(scn, method="exact", step=s, uavs="both")["users"]
        assert [r["user"] for r in ver] == [str(u) for u in c.ids] and np.allclose([r["uav_m"] for r in ver], c.uavs)
        box = c.discs().bbox
        sel = np.flatnonzero((box[:, 0] >= x0) & (box[:, 1] >= y0) & (box[:, 2] <= x1) & (box[:, 3] <= y1))
        if len(sel) == 0:
            continue
        d, uavs = c.discs().take(sel), c.uavs[sel]
        reg = make_region(scn, c).take(sel)
        pred = Prediction(cv.advance(k, c.users[sel]).mixture, d.radii)  # the cases' discs (uniform: no q_pred)
        est = check(d.centers, uavs, np.random.default_rng([5, s]), prediction=pred)
        share = mask.share(d.centers, d.radii)
        share = np.where(share > 0.0, share, 1.0)  # no street cell: the disc is used whole
        p = np.array([ver[i]["p_fail"] for i in sel])
        poly_share = reg.area / d.area
        q = p * poly_share  # the share of the disc that is street and NLoS
        se = np.sqrt(q * (1.0 - q) / N) / poly_share
        edge = shapely.boundary(reg.polys)  # C's boundary, length L; L_F of it in the NLoS set F
        lf = np.array([shapely.intersection(edge[i], shadows.shadow(uavs[i], h)).length for i in range(len(sel))])
        half = 0.5 * mask.cell
        got.append(np.column_stack([share, poly_share, est.p_fail, p, se,
                                    half * (lf + p * shapely.length(edge)) / reg.area,
                                    half * shapely.length(edge) / d.area]))
    share, poly_share, p_env, p, se, tol_p, tol_share = np.concatenate(got).T
    assert len(p) >= 30 and (poly_share < 0.6).sum() >= 20  # the cut matters: most discs hold buildings
    assert ((p > 0.05) & (p < 0.95)).sum() >= 5  # and some shadows clip C
    assert np.all(np.abs(share - poly_share) <= tol_share), np.abs(share - poly_share) / tol_share
    assert np.all(np.abs(p_env - p) <= tol_p + 4 * se), (np.abs(p_env - p) - 4 * se) / tol_p


def test_a_disc_with_no_street_cell_is_checked_whole(tiny_scenario) -> None:  # noqa: ANN001
    """A user just off the raster (its disc holds no street cell centre) is checked over its whole
    disc, with rays, as without the street; not passed with P_f = 0 and no ray."""
    from twin.coverage.proposals import constant_velocity

    scn = tiny_scenario
    mask = StreetMask.of(scn)
    cov = scn.config.coverage
    h = scn.config.radio.user_height_m
    x0, y0, x1, y1 = scn.city.bounds
    xy = np.array([[x1 + 40.0, y0 + 40.0], [x0 + 0.5 * (x1 - x0), y0 + 0.5 * (y1 - y0)]])  # off the raster; inside
    r = np.array([5.0, 5.0])
    assert mask.share(xy[:1], r[:1])[0] < 0.0  # no street cell
    uavs = np.array([[x1 - 20.0, y0 + 20.0, 80.0], [x1 - 20.0, y0 + 20.0, 80.0]])
    pred = Prediction(constant_velocity(xy, np.zeros((2, 2)), 1.0, 5.0), r)
    street = CoverageCheck(scn.los, cov, h, "uniform", street=mask, samples=200)
    plain = CoverageCheck(scn.los, cov, h, "uniform", street=None, samples=200)
    got = street(xy, uavs, np.random.default_rng(0), prediction=pred)
    whole = plain(xy[:1], uavs[:1], np.random.default_rng(1), prediction=pred.take([0]))
    assert got.rays[0] == 200 and got.rays[1] > 0
    assert abs(got.p_fail[0] - whole.p_fail[0]) <= 4 * max(got.std_err[0], whole.std_err[0], 0.01)
