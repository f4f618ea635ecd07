"""The failure-aware proposal on the tiny scenario's real (user, UAV) cases: its density is the one
its draws come from and integrates to 1 over the 32-gon it lives on, its weights integrate to 1
over C (the disc, or the street region its guide is cut to), and its estimate averaged over
repeats is the exact shadow P_f, on discs and on street regions, with the scenario's Embree rays."""

from __future__ import annotations

import numpy as np
import pytest

from twin.coverage.cases import decision_steps, step_cases
from twin.coverage.estimators import exact, failure_aware_is
from twin.coverage.guide import MIN_STREET_MASS, CoarseCity, Guide
from twin.coverage.kernels import SIDES
from twin.coverage.region import Discs, street_regions

BETA = 0.9


def _cases(scn, street: bool = False) -> tuple:  # noqa: ANN001
    """Every (URLLC user, UAV) case of the decision steps with 1e-4 < exact P_f < 1 - 1e-4: regions
    (per step), UAVs, P_f, user height."""
    ex, streets = scn.los_engine("exact"), scn.city.streets
    regs, uavs, ps = [], [], []
    for k in decision_steps(scn)[1:]:
        c = step_cases(scn, int(k), all_uavs=True, uavs="both")
        if len(c) == 0:
            continue
        reg = street_regions(c.discs(), streets) if street else c.discs()
        p = exact(ex, reg, c.uavs, c.user_height).p_fail
        sel = np.flatnonzero((p > 1e-4) & (p < 1 - 1e-4))
        regs.append(reg.take(sel))
        uavs.append(c.uavs[sel])
        ps.append(p[sel])
    return regs, np.concatenate(uavs), np.concatenate(ps), scn.config.radio.user_height_m


def _q_within(g: Guide, reg, z: np.ndarray) -> np.ndarray:  # noqa: ANN001
    """beta q_G 1_R / G(R) + (1 - beta) U(R) at z (m, n, 2) in R, beta = 0 where G(R) < MIN_STREET_MASS."""
    gr = g.mass_in(reg)
    b = np.where(gr >= MIN_STREET_MASS, g.beta_row, 0.0)[:, None]
    den = (g.total * gr)[:, None]
    return b * np.divide(g.counts(z), den, out=np.zeros(z.shape[:2]), where=den > 0) + (1.0 - b) / reg.area[:, None]


def _stack(regs: list) -> Discs:
    return Discs(np.concatenate([r.centers for r in regs]), np.concatenate([r.radii for r in regs]))


@pytest.fixture(scope="module")
def disc_cases(tiny_scenario) -> tuple:  # noqa: ANN001
    regs, uavs, p, h = _cases(tiny_scenario)
    d = _stack(regs)
    assert len(d) >= 8 and (p < 0.1).sum() >= 2  # shadows that clip the disc and ones that fill most of it
    return d, uavs, p, h


def test_the_density_is_the_draws_and_integrates_to_one(tiny_scenario, disc_cases: tuple) -> None:  # noqa: ANN001
    d, uavs, _, h = disc_cases
    g = Guide(d, CoarseCity.of(tiny_scenario), uavs, h, BETA)
    guided = np.flatnonzero(g.beta_row > 0)
    assert len(guided) >= 0.5 * len(d)
    n = 20_000
    z = g.sample(n, np.random.default_rng(11))
    inside, q, _, _ = g.terms(z, h)
    assert np.array_equal(inside, d.contains(z)) and np.allclose(q[inside], g.pdf(z)[inside], rtol=1e-12)
    # every draw lies in the regular 32-gon circumscribing C, the guide's support
    rho = np.sqrt(((z - d.centers[:, None, :]) ** 2).sum(-1)) / d.radii[:, None]
    assert (rho <= 1.0 / np.cos(np.pi / SIDES) + 1e-9).all()
    # E_q[1_C p / q] = 1: the weights of the estimate integrate p over C to 1 (q > 0 on all of C)
    w = np.where(inside, (1.0 / d.area[:, None]) / np.where(inside, q, 1.0), 0.0)
    assert (w <= 1.0 / (1.0 - BETA) + 1e-9).all()
    mean, se = w.mean(1), w.std(1, ddof=1) / np.sqrt(n)
    assert np.all(np.abs(mean - 1.0) <= 4 * se + 1e-9), (mean, se)
    # the density itself, by midpoint quadrature over the 32-gon's bounding square: 1 on the 32-gon,
    # at most the pieces' share beyond the circle (0.3 % of its area) less on C
    k = 500
    t = (np.arange(k) + 0.5) / k * 2.0 - 1.0
    grid = np.stack(np.meshgrid(t, t), -1).reshape(-1, 2) / np.cos(np.pi / SIDES)
    for i in guided[:6]:
        pts = d.centers[i] + d.radii[i] * grid
        gi = Guide(d.take([i]), CoarseCity.of(tiny_scenario), uavs[i:i + 1], h, BETA)
        dens = gi.pdf(pts[None])[0]
        cell = (2.0 * d.radii[i] / np.cos(np.pi / SIDES) / k) ** 2
        on_c = (((pts - d.centers[i]) ** 2).sum(1) <= d.radii[i] ** 2)
        total, in_c = dens.sum() * cell, dens[on_c].sum() * cell
        assert abs(total - 1.0) <= 1e-2, (i, total)
        assert 1.0 - BETA * 4e-3 - 1e-2 <= in_c <= 1.0 + 1e-2, (i, in_c)


def test_the_estimate_averages_to_the_exact_p_f_on_discs(tiny_scenario, disc_cases: tuple) -> None:  # noqa: ANN001
    d, uavs, p, h = disc_cases
    r = 200
    rep = np.repeat(np.arange(len(d)), r)
    e = failure_aware_is(tiny_scenario.los, d.take(rep), CoarseCity.of(tiny_scenario), 100,
                         np.random.default_rng(12), uavs[rep], h, beta=BETA)
    est = e.p_fail.reshape(len(d), r)
    mean, se = est.mean(1), est.std(1, ddof=1) / np.sqrt(r)
    assert np.all(np.abs(mean - p) <= 4 * se + 1e-4), (mean, p, se)
    pooled = np.sqrt((se**2).sum()) / len(d)
    assert abs((mean - p).mean()) <= 3 * pooled, ((mean - p).mean(), pooled)
    low = p < 0.5  # where shadows clip C the guide beats uniform MC at equal rays
    assert low.sum() >= 4 and (se[low] ** 2).sum() < 0.25 * (p * (1 - p))[low].sum() / (100 * r)
    assert (e.rays <= 100).all() and e.rays.mean() >= 99


def test_the_estimate_averages_to_the_exact_p_f_on_street_regions(tiny_scenario) -> None:  # noqa: ANN001
    regs, uavs, p, h = _cases(tiny_scenario, street=True)
    assert len(p) >= 4
    r = 200
    cc = CoarseCity.of(tiny_scenario)
    at = guided = 0
    for reg in regs:  # one call per decision step's regions (a street region's take keeps its polygons)
        m = len(reg)
        if m == 0:
            continue
        rep = np.repeat(np.arange(m), r)
        e = failure_aware_is(tiny_scenario.los, reg.take(rep), cc, 100, np.random.default_rng(13 + at),
                             uavs[at:at + m][rep], h, beta=BETA)
        est = e.p_fail.reshape(m, r)
        mean, se = est.mean(1), est.std(1, ddof=1) / np.sqrt(r)
        pe = p[at:at + m]
        assert np.all(np.abs(mean - pe) <= 4 * se + 1e-4), (mean, pe, se)
        assert (e.rays == 100).all()  # every draw lies on the street region
        # the guide cut to the region: draws inside it, weights integrating p = 1 / |R| over it to 1
        g = Guide(reg.discs, cc, uavs[at:at + m], h, BETA)
        z, q = g.sample_within(reg, 4000, np.random.default_rng(14 + at))
        assert reg.contains(z).all() and (q > 0).all()
        assert np.allclose(q, _q_within(g, reg, z), rtol=1e-12)
        w = 1.0 / (reg.area[:, None] * q)
        assert (w <= 1.0 / (1.0 - BETA) + 1e-9).all()
        # the SE from the exact variance, E_q[w^2] - 1 = E_U(R)[w] - 1, by uniform points of R: where the
        # guide misses a sliver of R (w = 1 / (1 - beta) there, drawn a few times in 4000 or not at all)
        # the sample SE of 4000 draws is near 0
        zu = reg.sample_uniform(20_000, np.random.default_rng(15 + at))
        var = np.maximum((1.0 / (reg.area[:, None] * _q_within(g, reg, zu))).mean(1) - 1.0, 0.0)
        wm, ws = w.mean(1), np.sqrt(var / 4000)
        assert np.all(np.abs(wm - 1.0) <= 4 * ws + 1e-9), (wm, ws)
        guided += int((g.mass_in(reg) >= MIN_STREET_MASS).sum())
        at += m
    assert guided >= 0.5 * len(p)  # most rows sample the guide, not U(R) alone
