"""Estimators on a scene of known geometry: one box building, a UAV beside and above it."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from twin.city.mesh import extrude
from twin.coverage.estimators import (
    blocked,
    exact,
    exact_path,
    failure_aware_is,
    failure_probability,
    importance_sampling,
    pis,
    uniform_mc,
)
from twin.coverage.guide import CoarseCity
from twin.coverage.proposals import (
    GaussianMixture,
    UniformProposal,
    defensive_mixture,
    gaussian_disc_mass,
)
from twin.coverage.region import Disc, Discs, mobility_radius, street_regions
from twin.errors import TwinError
from twin.radio.embree import EmbreeLos
from twin.radio.shadows import ShadowLos

BOX = [shapely.box(10.0, -5.0, 20.0, 5.0)]
HEIGHT = np.array([30.0])
BOUNDS = (-100.0, -100.0, 100.0, 100.0)
UAV = np.array([0.0, 0.0, 60.0])
H = 1.5
# the box's shadow on z = 1.5 reaches x = 20 * (60 - 1.5) / (60 - 30) = 39 m: discs across its edge
CENTERS = np.array([[38.0, 0.0], [40.0, 6.0], [30.0, 8.0], [45.0, 0.0], [-20.0, 0.0]])
RADII = np.array([8.0, 4.0, 3.0, 6.3, 5.0])


@pytest.fixture(scope="module")
def scene() -> tuple[EmbreeLos, ShadowLos]:
    return EmbreeLos(extrude(BOX, HEIGHT), threads=1), ShadowLos(BOX, HEIGHT, BOUNDS)


def _mixture(d: Discs) -> GaussianMixture:
    m = len(d)
    means = d.centers[:, None, :] + np.array([[3.0, 0.0], [0.0, 5.0]])
    return GaussianMixture(np.full((m, 2), 0.5), means, np.full((m, 2, 2), 2.0))


def _check_unbiased(est: np.ndarray, p: np.ndarray, repeats: int) -> None:
    mean = est.reshape(len(p), repeats).mean(1)
    se = est.reshape(len(p), repeats).std(1, ddof=1) / np.sqrt(repeats)
    assert np.all(np.abs(mean - p) <= 4 * se + 2e-3), (mean, p, se)


def test_exact_share_and_unbiased_estimators(scene: tuple) -> None:
    emb, sh = scene
    d = Discs(CENTERS, RADII)
    p = exact(sh, d, UAV, H).p_fail
    assert 0.3 < p[0] < 0.8 and 0.0 < p[3] < 0.02 and p[4] == 0.0
    r = 300
    rep = np.repeat(np.arange(len(d)), r)
    dd = d.take(rep)
    rng = np.random.default_rng(1)
    _check_unbiased(uniform_mc(emb, dd, 100, rng, UAV, H).p_fail, p, r)
    mix = _mixture(d).take(rep)
    for trunc in ("zero", "renormalise"):
        _check_unbiased(pis(emb, dd, mix, 0.6, 100, rng, UAV, H, truncation=trunc).p_fail, p, r)
        broad = GaussianMixture(np.ones((len(d), 1)), d.centers[:, None, :] + 1.0,
                                np.repeat(d.radii[:, None, None], 2, axis=2)).take(rep)  # IS with a broad q
        _check_unbiased(importance_sampling(emb, dd, broad, 100, rng, UAV, H, truncation=trunc).p_fail, p, r)


@settings(max_examples=15, deadline=None)
@given(cx=st.floats(25, 50), cy=st.floats(-10, 10), r=st.floats(0.5, 15), seed=st.integers(0, 2**31 - 1))
def test_is_with_uniform_proposal_is_uniform_mc(scene: tuple, cx: float, cy: float, r: float, seed: int) -> None:
    emb, _ = scene
    d = Disc([cx, cy], r)
    a = uniform_mc(emb, d, 64, np.random.default_rng(seed), UAV, H)
    b = importance_sampling(emb, d, UniformProposal(d), 64, np.random.default_rng(seed), UAV, H)
    assert np.allclose(a.p_fail, b.p_fail) and np.allclose(a.std_err, b.std_err) and (a.rays == b.rays).all()


@settings(max_examples=15, deadline=None)
@given(alpha=st.floats(0.0, 0.99), dx=st.floats(-20, 20), s=st.floats(0.05, 30), r=st.floats(0.5, 20),
       seed=st.integers(0, 2**31 - 1))
def test_pis_weights_bounded(alpha: float, dx: float, s: float, r: float, seed: int) -> None:
    d = Disc([0.0, 0.0], r)
    g = GaussianMixture([[1.0]], [[[dx, 0.0]]], [[[s, s]]])
    q = defensive_mixture(g, d, alpha)
    rng = np.random.default_rng(seed)
    z = q.sample(200, rng)
    ins = d.contains(z)
    w = (1.0 / d.area[:, None]) / q.pdf(z, ins)
    bound = d.area[0] / (1.0 - alpha) * (1.0 / d.area[0])
    assert np.all(w[ins] <= bound * (1 + 1e-9))


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), method=st.sampled_from(["uniform", "is", "pis", "fa"]))
def test_same_seed_same_estimate(scene: tuple, seed: int, method: str) -> None:
    emb, _ = scene
    d = Discs(CENTERS, RADII)

    def once() -> np.ndarray:
        rng = np.random.default_rng(seed)
        if method == "uniform":
            e = uniform_mc(emb, d, 50, rng, UAV, H)
        elif method == "is":
            e = importance_sampling(emb, d, _mixture(d), 50, rng, UAV, H)
        elif method == "pis":
            e = pis(emb, d, _mixture(d), 0.6, 50, rng, UAV, H)
        else:
            e = failure_aware_is(emb, d, CoarseCity(BOX, HEIGHT), 50, rng, UAV, H)
        return np.concatenate([e.p_fail, e.std_err, e.rays])

    assert np.array_equal(once(), once())


def test_gaussian_disc_mass_matches_monte_carlo() -> None:
    rng = np.random.default_rng(0)
    mu = np.array([[0.0, 0.0], [5.0, 1.0], [9.0, 0.0], [0.0, 0.0]])
    sig = np.array([[1.0, 1.0], [10.0, 0.5], [2.0, 3.0], [50.0, 50.0]])
    c, r = np.zeros((4, 2)), np.array([2.0, 8.0, 10.0, 3.0])
    z = mu[:, None, :] + sig[:, None, :] * rng.standard_normal((4, 400_000, 2))
    mc = ((z**2).sum(-1) <= r[:, None] ** 2).mean(1)
    assert np.allclose(gaussian_disc_mass(mu, sig, c, r), mc, atol=3e-3)


def test_continuous_time_exact_and_estimate(scene: tuple) -> None:
    emb, sh = scene
    d = Discs(CENTERS[[1, 3]], RADII[[1, 3]])
    end = exact(sh, d, UAV, H).p_fail
    path = exact_path(sh, d, UAV, H)
    assert np.all(path >= end - 1e-3)
    r = 200
    e = uniform_mc(emb, d.take(np.repeat([0, 1], r)), 100, np.random.default_rng(3), UAV, H, path_points=20)
    _check_unbiased(e.p_fail, path, r)


def test_street_region_estimates(scene: tuple) -> None:
    emb, sh = scene
    d = Discs([[38.0, 0.0], [41.0, 1.0], [0.0, 30.0]], [8.0, 4.0, 3.0])
    street = shapely.box(-100, -2, 100, 2)  # a 4 m wide street along y = 0
    reg = street_regions(d, street)
    want = [shapely.Point(c).buffer(r, 256).intersection(street).area for c, r in zip(d.centers, d.radii)]
    assert np.allclose(reg.area[:2], want[:2], rtol=1e-3) and np.isclose(reg.area[2], d.area[2], rtol=1e-3)
    p = exact(sh, reg, UAV, H).p_fail
    r = 200
    e = uniform_mc(emb, reg.take(np.repeat([0, 1, 2], r)), 100, np.random.default_rng(4), UAV, H)
    _check_unbiased(e.p_fail, p, r)


def test_blocked_matches_exact_engine(scene: tuple) -> None:
    emb, sh = scene
    xy = np.random.default_rng(0).uniform(-50, 50, (500, 2))
    pts = np.column_stack([xy, np.full(500, H)])
    assert (blocked(emb, xy, H, UAV) == ~sh.visible(pts, UAV)).mean() > 0.995
    assert failure_probability(emb, Disc([38, 0], 8), UniformProposal(Disc([38, 0], 8)), 10,
                               np.random.default_rng(0), UAV, H).rays[0] == 10


@pytest.mark.parametrize("call, fragment", [
    (lambda emb: pis(emb, Disc([0, 0], 1), GaussianMixture([[1.0]], [[[0, 0]]], [[[1, 1]]]), 1.0, 10,
                     np.random.default_rng(0), UAV, H), "outside [0, 1)"),
    (lambda emb: pis(emb, Disc([0, 0], 1), GaussianMixture([[1.0]], [[[0, 0]]], [[[1, 1]]]), -0.1, 10,
                     np.random.default_rng(0), UAV, H), "outside [0, 1)"),
    (lambda emb: uniform_mc(emb, Disc([0, 0], 1), 0, np.random.default_rng(0), UAV, H), "positive whole number"),
    (lambda emb: Disc([0, 0], -1.0), "negative"),
    (lambda emb: Disc([0, 0], 0.0), "min_radius_m"),
    (lambda emb: mobility_radius(np.zeros((1, 3)), 10.0, 0.0), "min_radius_m"),
])
def test_bad_input_one_line(scene: tuple, call, fragment: str) -> None:  # noqa: ANN001
    with pytest.raises(TwinError) as e:
        call(scene[0])
    assert fragment in str(e.value) and "\n" not in str(e.value)


def test_standing_user_gets_floor_radius() -> None:
    r = mobility_radius(np.array([[0.0, 0.0, 0.0], [0.0, 1.2, 0.3]]), 10.0, 0.5)
    assert np.allclose(r, [0.5, 12.0])


def _pdf_reference(g: GaussianMixture, z: np.ndarray) -> np.ndarray:
    """The (m, n, K) broadcast form the vectorised pdf replaced (the same arithmetic)."""
    inv = 1.0 / g.sigmas
    dx = (z[:, :, None, 0] - g.means[:, None, :, 0]) * inv[:, None, :, 0]
    dy = (z[:, :, None, 1] - g.means[:, None, :, 1]) * inv[:, None, :, 1]
    return np.exp(g._lognorm[:, None, :] - 0.5 * (dx * dx + dy * dy)).sum(-1)


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), alpha=st.sampled_from([0.0, 0.3, 0.6, 0.9]), k=st.integers(1, 4))
def test_fast_pis_draws_and_density_are_the_mixtures(seed: int, alpha: float, k: int) -> None:
    """pis draws its samples without building the defensive mixture; the points (and the
    generator's state after them) are those of ``defensive_mixture(...).sample``, which the viz
    coverage layer replays, and the pdf is the plain broadcast formula, bit for bit."""
    from twin.coverage.estimators import _defensive_draw

    rng = np.random.default_rng(seed)
    d = Discs(CENTERS, RADII)
    w = rng.dirichlet(np.ones(k), len(d))
    g = GaussianMixture(w, d.centers[:, None, :] + rng.normal(0, 4, (len(d), k, 2)),
                        rng.uniform(0.1, 6.0, (len(d), k, 2)))
    a, b = np.random.default_rng(seed), np.random.default_rng(seed)
    z = _defensive_draw(g, d, alpha, 64, a)
    ref = defensive_mixture(g, d, alpha)
    assert np.array_equal(z, ref.sample(64, b))
    assert a.random() == b.random()
    rows = np.repeat(np.arange(len(d)), 64)
    assert np.array_equal(ref.sample(64, np.random.default_rng(seed)),
                          ref.sample_at(rows, np.random.default_rng(seed)).reshape(len(d), 64, 2))
    assert np.array_equal(g.pdf(z), _pdf_reference(g, z))


class _PlainDiscs(Discs):
    """Discs that ``pis`` does not recognise as its own type: it takes its numpy path."""


def test_compiled_pis_equals_the_numpy_path(scene: tuple) -> None:
    """The compiled disc path and the numpy path: the same draws, rays and flags; estimates equal
    to float rounding (libm's exp against numpy's, sums in another order)."""
    emb, _ = scene
    d = Discs(CENTERS, RADII)
    uavs = np.array([UAV, UAV + [5.0, 0.0, 0.0], UAV, [60.0, 10.0, 50.0], UAV + [0.0, 3.0, 0.0]])
    plain = _PlainDiscs(CENTERS, RADII)
    for alpha in (0.0, 0.3, 0.9):
        a, b = np.random.default_rng(11), np.random.default_rng(11)
        fast = pis(emb, d, _mixture(d), alpha, 120, a, uavs, H)
        slow = pis(emb, plain, _mixture(plain), alpha, 120, b, uavs, H)
        assert a.random() == b.random()  # the same random numbers were drawn
        assert np.array_equal(fast.rays, slow.rays) and np.array_equal(fast.q_u, slow.q_u)
        assert np.allclose(fast.p_fail, slow.p_fail, rtol=1e-12, atol=0)
        assert np.allclose(fast.std_err, slow.std_err, rtol=1e-9, atol=0)
        assert np.allclose(fast.p_pred, slow.p_pred, rtol=1e-12, atol=0, equal_nan=True)
    assert (fast.p_fail > 0).any()  # the case exercises failures
