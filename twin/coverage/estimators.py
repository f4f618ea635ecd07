"""Failure-probability estimators (paper Sec. III-A..D, Algorithm 1), batched over m users.

P_f = E_p[I_F(Z)], Z ~ p = U(C): the NLoS share of the mobility region C of a user for the UAV
checked. Every estimator is a pure function of (LoS engine, region, [proposal], N, Generator,
UAV positions, user height) and returns an :class:`Estimate` of (m,) arrays.

All LoS rays of one call go to the engine together: one ``visible_segments(points (k, 3), uavs
(k, 3))`` call, each ray with its own UAV (the :class:`twin.radio.los.LosEngine` contract). With
``street`` (:class:`twin.coverage.street.StreetMask`, the coverage check's C = disc ∩ street), a
point off the street raster is no failure and casts no ray (``rays`` still counts every draw in
C; the coverage check counts the ones on the street).

``pis`` with ``truncation="zero"`` draws from q_pis without building the mixture objects
(``_defensive_draw``): the same random numbers in the same order and the same points as
``defensive_mixture(pred, region, alpha).sample(n, rng)``, which twin.viz replays for display.

Truncation to C (a Gaussian proposal puts mass outside C):

- ``truncation="zero"`` (default, Algorithm 1 as written): z ~ q untruncated; a draw outside C
  costs no ray, counts as zero and still counts in N; w = p(z) / q(z) with q untruncated.
- ``truncation="renormalise"``: draws outside C are redrawn (rejection), so all N draws lie in C
  and follow q_C = q 1_C / Q(C); w = p(z) Q(C) / q(z), with Q(C) by quadrature.

Both are unbiased (tests/coverage/test_estimators.py measures it).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import shapely

from twin.coverage import kernels
from twin.coverage.proposals import GaussianMixture, UniformProposal, check_alpha, defensive_mixture
from twin.coverage.region import Discs, PolygonRegions, Region
from twin.errors import TwinError

TRUNCATIONS = ("zero", "renormalise")
ALLOCATIONS = ("random", "fixed")


@dataclass(frozen=True)
class Estimate:
    """Per-user results, all (m,), rows in the order given: what every estimator returns and what
    the coverage check (:class:`twin.coverage.check.CoverageCheck`) reports.

    p_fail: P_f estimate; std_err: its standard error (sample std of the N terms / sqrt(N));
    rays: LoS rays cast; q_u: 1[p_fail < epsilon] (the coverage check's snapshot mode: LoS at the
    instant); p_pred: the predictive P_f (P_f under the predicted mobility density within C,
    self-normalised from the same rays), NaN if not asked.

    The sampling estimators also keep their draws: ``samples`` (m, N, 2) [m], ``inside`` (m, N)
    (the draw lies in C and cast a ray) and ``nlos`` (m, N) (that ray was blocked; with path
    points, the path was); None for the exact forms and the snapshot check. ``radius`` (m,) [m]:
    C's radius, set by the coverage check (None from the estimators).
    """

    p_fail: np.ndarray
    std_err: np.ndarray
    rays: np.ndarray
    q_u: np.ndarray
    p_pred: np.ndarray
    samples: np.ndarray | None = None
    inside: np.ndarray | None = None
    nlos: np.ndarray | None = None
    radius: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.p_fail)

    @property
    def total_rays(self) -> int:
        return int(self.rays.sum())


def check_samples(n: Any) -> int:
    """N as a positive int; TwinError otherwise."""
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n <= 0:
        raise TwinError(f"N = {n} is not allowed; give a positive whole number of samples per user (for example --samples 100)")
    return int(n)


def _uav_rows(uavs: Any, m: int) -> np.ndarray:
    u = np.asarray(uavs, dtype=np.float64)
    if u.shape == (3,):
        u = np.broadcast_to(u, (m, 3))
    if u.shape != (m, 3):
        raise TwinError(f"UAV positions must be (3,) or ({m}, 3) [m], got {u.shape}; give one UAV per user")
    return u


def blocked(los: Any, xy: np.ndarray, user_height: float, uavs: np.ndarray) -> np.ndarray:
    """(k,) bool NLoS flags for points xy (k, 2) at height ``user_height`` [m] seen from the UAVs
    uavs (k, 3) or (3,) [m]: one ``los.visible_segments`` call."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    u = np.asarray(uavs, dtype=np.float64)
    if u.ndim == 1:
        u = np.broadcast_to(u, (len(xy), 3))
    mask = np.ones((len(xy), 1), dtype=bool)
    return _blocked_grid(los, xy[:, None, :], mask, u, user_height)[:, 0]


def _nlos(los: Any, pts: np.ndarray, uavs: np.ndarray, street: Any = None) -> np.ndarray:
    """(k,) bool NLoS of the segments pts[i] -> uavs[i] ((k, 3) [m]), in one ``visible_segments``
    call; with ``street``, a point off it is no failure and casts no ray."""
    if street is None:
        return ~np.asarray(los.visible_segments(pts, uavs), dtype=bool)
    out = np.zeros(len(pts), dtype=bool)
    idx = np.flatnonzero(street.contains(pts[:, :2]))
    if len(idx):
        out[idx] = ~np.asarray(los.visible_segments(pts[idx], uavs[idx]), dtype=bool)
    return out


def _blocked_grid(los: Any, z: np.ndarray, mask: np.ndarray, uavs: np.ndarray, user_height: float,
                  street: Any = None) -> np.ndarray:
    """(m, n) bool NLoS flags at z (m, n, 2) where ``mask`` (m, n), user i seen from uavs[i]: one
    ``visible_segments`` call for all draws, each with its own UAV."""
    out = np.zeros(mask.shape, dtype=bool)
    if not mask.any():
        return out
    flat = np.flatnonzero(mask)
    pts = np.empty((len(flat), 3))
    pts[:, :2] = z.reshape(-1, 2).take(flat, axis=0)
    pts[:, 2] = user_height
    out.reshape(-1)[flat] = _nlos(los, pts, uavs.take(flat // mask.shape[1], axis=0), street)
    return out


def _failures(los: Any, region: Region, z: np.ndarray, mask: np.ndarray, uavs: np.ndarray,
              user_height: float, path_points: int, street: Any = None) -> np.ndarray:
    """(m, n) bool: I_F at z where ``mask``; with ``path_points`` = L > 0, I_F anywhere on the
    straight path from the user's position to z, checked at L evenly spaced points (end included)."""
    if path_points <= 0:
        return _blocked_grid(los, z, mask, uavs, user_height, street)
    c = region.centers[:, None, None, :]
    s = (np.arange(1, path_points + 1) / path_points)[None, None, :, None]
    m, n = mask.shape
    xy = (c + s * (z[:, :, None, :] - c)).reshape(m, n * path_points, 2)
    hit = _blocked_grid(los, xy, np.repeat(mask, path_points, axis=1), uavs, user_height, street)
    return hit.reshape(m, n, path_points).any(2)


def _result(y: np.ndarray, rays: np.ndarray, epsilon: float, p_pred: np.ndarray | None = None,
            draws: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None) -> Estimate:
    n = y.shape[1]
    p = y.sum(1) / n
    if n > 1:  # y.std(1, ddof=1) / sqrt(n), the same operations in the same order
        d = y - p[:, None]
        d *= d
        se = np.sqrt(d.sum(1) / (n - 1)) / np.sqrt(n)
    else:
        se = np.full(len(p), np.inf)
    pp = np.full(len(p), np.nan) if p_pred is None else p_pred
    return Estimate(p, se, rays.astype(np.int64), p < epsilon, pp, *(draws or ()))


def uniform_mc(los: Any, region: Region, n: int, rng: np.random.Generator, uavs: Any, user_height: float,
               *, epsilon: float = 0.01, path_points: int = 0, street: Any = None) -> Estimate:
    """Standard Monte Carlo: mean of I_F over N uniform draws in each region (``street``: module doc)."""
    n = check_samples(n)
    u = _uav_rows(uavs, len(region))
    z = region.sample_uniform(n, rng)
    f = _failures(los, region, z, np.ones(z.shape[:2], dtype=bool), u, user_height, path_points, street)
    p = f.mean(1)
    se = np.sqrt(p * (1.0 - p) / (n - 1)) if n > 1 else np.full(len(p), np.inf)  # the sample std of 0/1 terms
    rays = np.full(len(region), n * max(1, path_points), np.int64)
    return Estimate(p, se, rays, p < epsilon, np.full(len(p), np.nan), z, np.ones(f.shape, dtype=bool), f)


def _draw(proposal: Any, region: Region, n: int, rng: np.random.Generator,
          truncation: str) -> tuple[np.ndarray, np.ndarray]:
    """(z (m, n, 2), inside (m, n)); with renormalisation every draw is redrawn until inside."""
    z = proposal.sample(n, rng)
    inside = region.contains(z)
    if truncation == "zero":
        return z, inside
    for _ in range(100_000):
        rows = np.flatnonzero(~inside.all(1))
        if len(rows) == 0:
            return z, inside
        sub = proposal if len(rows) == len(inside) else proposal.take(rows)
        znew = sub.sample(n, rng)
        inew = region.take(rows).contains(znew) if len(rows) < len(inside) else region.contains(znew)
        fill = ~inside[rows] & inew
        zr, ir = z[rows], inside[rows]
        zr[fill], ir[fill] = znew[fill], True
        z[rows], inside[rows] = zr, ir
    raise TwinError("the proposal puts (almost) no mass inside the region; lower alpha")


def importance_sampling(los: Any, region: Region, proposal: Any, n: int, rng: np.random.Generator, uavs: Any,
                        user_height: float, *, epsilon: float = 0.01, truncation: str = "zero",
                        target: GaussianMixture | None = None, path_points: int = 0) -> Estimate:
    """IS: (1/N) sum I_F(Z_i) p(Z_i) / q(Z_i), Z_i ~ q (see the module docstring for truncation).

    ``target``: a mobility density whose truncation to C gives the predictive P_f, estimated
    self-normalised from the same draws (no extra rays).
    """
    n = check_samples(n)
    if truncation not in TRUNCATIONS:
        raise TwinError(f"truncation {truncation!r} is not known; use one of {', '.join(TRUNCATIONS)}")
    if proposal.m != len(region):
        raise TwinError(f"the proposal has {proposal.m} users but the region {len(region)}; build them together")
    u = _uav_rows(uavs, len(region))
    z, inside = _draw(proposal, region, n, rng, truncation)
    q = proposal.pdf(z, inside)
    f = _failures(los, region, z, inside, u, user_height, path_points)
    scale = proposal.mass(region)[:, None] if truncation == "renormalise" else 1.0
    w = np.zeros(z.shape[:2])
    ok = inside & (q > 0)
    w[ok] = (scale / region.area[:, None] / np.where(ok, q, 1.0))[ok]
    y = np.where(f, w, 0.0)
    p_pred = None
    if target is not None:
        wt = np.where(ok, target.pdf(z) / np.where(ok, q, 1.0), 0.0)
        den = wt.sum(1)
        with np.errstate(invalid="ignore", divide="ignore"):
            p_pred = np.where(den > 0, (wt * f).sum(1) / den, np.nan)
    rays = inside.sum(1) * max(1, path_points)
    return _result(y, rays, epsilon, p_pred)


def pis(los: Any, region: Region, pred: GaussianMixture, alpha: float, n: int, rng: np.random.Generator,
        uavs: Any, user_height: float, *, epsilon: float = 0.01, truncation: str = "zero",
        path_points: int = 0, allocation: str = "random", street: Any = None) -> Estimate:
    """Algorithm 1: IS with q_pis = alpha q_pred + (1 - alpha) U(C); also the predictive P_f.

    ``allocation="random"``: each draw picks its component (q_pred with probability alpha): the
    same draws and weights as ``importance_sampling(..., defensive_mixture(pred, region, alpha),
    target=pred)``, with q_pred evaluated once per draw. ``"fixed"`` (disc regions, truncation
    "zero"): round(alpha N) draws from q_pred, the other N - round(alpha N) from U(C), every one
    weighted by p / q_pis (the deterministic mixture: unbiased, never worse than the random pick).
    ``street``: module doc.
    """
    a = check_alpha(alpha)
    n = check_samples(n)
    if truncation not in TRUNCATIONS:
        raise TwinError(f"truncation {truncation!r} is not known; use one of {', '.join(TRUNCATIONS)}")
    if allocation not in ALLOCATIONS:
        raise TwinError(f"allocation {allocation!r} is not known; use one of {', '.join(ALLOCATIONS)}")
    u = _uav_rows(uavs, len(region))
    if allocation == "random" and truncation == "zero" and path_points == 0 and type(region) is Discs \
            and type(pred) is GaussianMixture:
        return _pis_discs(los, region, pred, a, n, rng, u, user_height, epsilon, street)
    if allocation == "fixed":
        if not isinstance(region, Discs) or truncation != "zero":
            raise TwinError("allocation 'fixed' needs disc regions and truncation 'zero'; use those or another allocation")
        z = _fixed_draw(pred, region, a, n, rng)
        inside = region.contains(z)
        scale = 1.0
    elif truncation == "zero":
        z = _defensive_draw(pred, region, a, n, rng)
        inside = region.contains(z)
        scale = 1.0
    else:
        mix = defensive_mixture(pred, region, a)
        z, inside = _draw(mix, region, n, rng, truncation)
        scale = mix.mass(region)[:, None]
    g = pred.pdf(z)
    inv_area = 1.0 / region.area[:, None]
    q = a * g + (1.0 - a) * inside / region.area[:, None]
    f = _failures(los, region, z, inside, u, user_height, path_points, street)
    inv_q = np.divide(1.0, q, out=np.zeros_like(q), where=inside)
    if truncation == "zero":
        y = np.multiply(inv_area, inv_q, out=np.zeros_like(q), where=f)
    else:
        y = np.where(f, scale / region.area[:, None] * inv_q, 0.0)
    wt = g * inv_q
    den = wt.sum(1)
    with np.errstate(invalid="ignore", divide="ignore"):
        p_pred = np.where(den > 0, np.where(f, wt, 0.0).sum(1) / den, np.nan)
    return _result(y, inside.sum(1) * max(1, path_points), epsilon, p_pred, draws=(z, inside, f))


def _pis_discs(los: Any, region: Discs, pred: GaussianMixture, a: float, n: int, rng: np.random.Generator,
               u: np.ndarray, user_height: float, epsilon: float, street: Any = None) -> Estimate:
    """``pis`` on discs, truncation "zero", end positions only: the compiled path
    (:mod:`twin.coverage.kernels`), the same draws and formulas."""
    z = _defensive_draw(pred, region, a, n, rng)
    inside, g, pts, flat = kernels.disc_terms(z, region.centers, region.radii, pred.means, pred._inv_sigma,
                                              pred._lognorm, float(user_height))
    fail = np.zeros(inside.shape, dtype=bool)
    if len(flat):
        fail.reshape(-1)[flat] = _nlos(los, pts, u.take(flat // n, axis=0), street)
    p, se, rays, pp = kernels.pis_reduce(inside, g, fail, a, region.area)
    return Estimate(p, se, rays, p < epsilon, pp, z, inside, fail)


def _fixed_draw(pred: GaussianMixture, region: Discs, alpha: float, n: int, rng: np.random.Generator) -> np.ndarray:
    """(m, n, 2): ``pis``'s fixed allocation. The N - round(alpha N) uniform draws in each disc
    come first from the generator (float64 polar form), then the round(alpha N) draws from
    q_pred (a component per draw where K > 1, then standard normals); q_pred's draws fill the
    first columns."""
    m = len(region)
    ng = int(round(alpha * n))
    uv = rng.random((m, n - ng, 2))
    rho = region.radii[:, None] * np.sqrt(uv[..., 0])
    theta = 2.0 * np.pi * uv[..., 1]
    unif = region.centers[:, None, :] + np.stack([rho * np.cos(theta), rho * np.sin(theta)], axis=-1)
    if pred.weights.shape[1] == 1:
        mean, sigma = pred.means[:, :1, :], pred.sigmas[:, :1, :]
    else:
        comp = (rng.random((m, ng))[..., None] > pred._cum[:, None, :-1]).sum(-1)  # (m, ng)
        rows = np.arange(m)[:, None]
        mean, sigma = pred.means[rows, comp], pred.sigmas[rows, comp]
    gauss = mean + sigma * rng.standard_normal((m, ng, 2))
    return np.concatenate([gauss, unif], axis=1)


def _defensive_draw(pred: Any, region: Region, alpha: float, n: int, rng: np.random.Generator) -> np.ndarray:
    """(m, n, 2): the draws of ``defensive_mixture(pred, region, alpha).sample(n, rng)`` (the same
    random numbers in the same order, the same points), without building the mixture."""
    m = len(region)
    c0 = alpha / (alpha + (1.0 - alpha))  # the mixture's normalised first weight, as it computes it
    from_pred = rng.random(m * n) <= c0
    if type(pred) is GaussianMixture and type(region) is Discs:
        # GaussianMixture.sample_at's draws, then Discs.sample_at's, assembled by a compiled loop
        k = int(np.count_nonzero(from_pred))
        uc = rng.random(k, dtype=np.float32)
        eps = rng.standard_normal((k, 2), dtype=np.float32)
        v = rng.random((2, m * n - k), dtype=np.float32)
        rho = np.sqrt(v[0]) * np.float32(1.0 - 1e-6)
        ang = np.float32(2.0 * np.pi) * v[1]
        return kernels.defensive_points(from_pred, n, uc, eps, pred._cum_t, pred._means2, pred._sigmas2, rho,
                                        np.cos(ang), np.sin(ang), region.centers, region.radii).reshape(m, n, 2)
    out = np.empty((m * n, 2))
    sel = np.flatnonzero(from_pred)
    if len(sel):
        out[sel] = pred.sample_at(sel // n, rng)
    sel = np.flatnonzero(~from_pred)
    if len(sel):
        out[sel] = region.sample_at(sel // n, rng)
    return out.reshape(m, n, 2)


def failure_aware_is(los: Any, region: Region, coarse: Any, n: int, rng: np.random.Generator, uavs: Any,
                     user_height: float, *, beta: float = 0.9, epsilon: float = 0.01,
                     path_points: int = 0, street: Any = None) -> Estimate:
    """IS with the failure-aware proposal q_fa = beta q_G + (1 - beta) U(C), the guide q_G built
    per row from the coarse city's shadows (:mod:`twin.coverage.guide`; no rays spent on it).

    ``coarse``: a :class:`twin.coverage.guide.CoarseCity`. ``region``: discs, or street regions
    (:func:`twin.coverage.region.street_regions`: the guide of each disc cut to its street polygon,
    U(C) uniform on the polygon, every draw inside; :meth:`twin.coverage.guide.Guide.sample_within`).
    On discs a draw outside C (a piece reaches a little past the circle) costs no ray and counts
    as zero. w = p / q_fa <= 1 / (1 - beta). ``street``: module doc.
    """
    from twin.coverage.guide import Guide

    n = check_samples(n)
    b = check_alpha(beta, "beta")
    if not isinstance(region, (Discs, PolygonRegions)):
        raise TwinError("the failure-aware proposal needs discs or street regions; use coverage.region = 'disc' or 'street'")
    u = _uav_rows(uavs, len(region))
    if isinstance(region, PolygonRegions):
        z, q = Guide(region.discs, coarse, u, user_height, b).sample_within(region, n, rng)
        inside = np.ones(q.shape, dtype=bool)
        f = _failures(los, region, z, inside, u, user_height, path_points, street)
    else:
        guide = Guide(region, coarse, u, user_height, b)
        z = guide.sample(n, rng)
        inside, q, pts, flat = guide.terms(z, user_height)
        if path_points == 0:
            f = np.zeros(inside.shape, dtype=bool)
            if len(flat):
                f.reshape(-1)[flat] = _nlos(los, pts, u.take(flat // n, axis=0), street)
        else:
            f = _failures(los, region, z, inside, u, user_height, path_points, street)
    y = np.zeros(inside.shape)
    np.divide(1.0 / region.area[:, None], q, out=y, where=f)
    return _result(y, inside.sum(1) * max(1, path_points), epsilon, draws=(z, inside, f))


def failure_probability(los: Any, region: Region, proposal: Any, n: int, rng: np.random.Generator, uav: Any,
                        user_height: float, *, epsilon: float = 0.01, truncation: str = "zero") -> Estimate:
    """The one-call form of docs/INTERFACES.md: IS with any proposal (uniform: plain MC)."""
    if isinstance(proposal, UniformProposal) and proposal.region is region:
        return uniform_mc(los, region, n, rng, uav, user_height, epsilon=epsilon)
    return importance_sampling(los, region, proposal, n, rng, uav, user_height, epsilon=epsilon,
                               truncation=truncation)


def exact(shadow_los: Any, region: Region, uavs: Any, user_height: float, *, epsilon: float = 0.01) -> Estimate:
    """The region's exact NLoS share from the exact engine's shadow polygons (no rays)."""
    u = _uav_rows(uavs, len(region))
    polys = region.polygons()
    p = np.array([shadow_los.nlos_fraction(polys[i], u[i], user_height) for i in range(len(region))])
    return Estimate(p, np.zeros(len(p)), np.zeros(len(p), np.int64), p < epsilon, np.full(len(p), np.nan))


def exact_path(shadow_los: Any, region: Discs, uavs: Any, user_height: float, *, angles: int = 1440) -> np.ndarray:
    """(m,) continuous-time P_f: the chance that the straight path from the disc centre to
    Z ~ U(C) meets NLoS, = (1 / 2 pi) int (1 - (rho_min(theta) / r)^2)_+ dtheta, rho_min the
    distance to the first NLoS point along direction theta (midpoint rule over ``angles``)."""
    if not isinstance(region, Discs):
        raise TwinError("the exact continuous-time P_f is computed on disc regions only; use coverage.region = 'disc'")
    u = _uav_rows(uavs, len(region))
    polys = region.polygons()
    th = (np.arange(angles) + 0.5) * 2 * np.pi / angles
    ring = np.stack([np.cos(th), np.sin(th)], 1)
    out = np.zeros(len(region))
    for i in range(len(region)):
        c, r = region.centers[i], region.radii[i]
        fail = shapely.intersection(shadow_los.shadow(u[i], user_height), polys[i])
        if fail.is_empty or fail.area == 0:
            continue
        centre = shapely.Point(c)
        if shapely.intersects(fail, centre):
            out[i] = 1.0
            continue
        ends = c + 1.01 * r * ring
        lines = shapely.linestrings(np.stack([np.broadcast_to(c, ends.shape), ends], 1))
        hit = shapely.intersection(lines, fail)
        rho = np.where(shapely.is_empty(hit), np.inf, shapely.distance(centre, hit))
        out[i] = float(np.clip(1.0 - (rho / r) ** 2, 0.0, 1.0).mean())
    return out
