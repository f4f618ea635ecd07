"""Cross-entropy adaptive importance sampling (the rare-event literature's standard), batched.

Stage 0 draws a pilot share of the N samples uniformly in C. After each stage, the rows with
some but not only failures so far get a Gaussian q_CE = N(mu, Sigma) fitted to their failed draws
weighted by p / q (the cross-entropy update: the weighted maximum-likelihood fit to I_F p, the
zero-variance density), Sigma floored at (``sigma_floor`` r)^2 per axis; the next stage draws from
the defensive mixture beta q_CE + (1 - beta) U(C) (a row without a fit: U(C)).

The estimate is the mean of all N terms I_F p / q, each with the density it was drawn from. A
term of stage s is unbiased given stages < s (its density is fixed by them), so the mean is
unbiased; the stages are not independent, so the standard error reported (sample std / sqrt N)
is an approximation. Draws outside C cost no ray and count as zero.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from twin.coverage.estimators import Estimate, _failures, _result, _uav_rows, check_samples
from twin.coverage.proposals import check_alpha
from twin.coverage.region import Discs
from twin.errors import TwinError


def cross_entropy(los: Any, region: Discs, n: int, rng: np.random.Generator, uavs: Any, user_height: float, *,
                  pilot: float = 0.3, stages: int = 2, beta: float = 0.8, sigma_floor: float = 0.05,
                  epsilon: float = 0.01, path_points: int = 0) -> Estimate:
    """CE-adaptive IS of P_f over disc regions (module docstring): ``pilot`` share of N uniform,
    the rest in ``stages`` adaptive stages of equal size."""
    n = check_samples(n)
    b = check_alpha(beta, "beta")
    if not isinstance(region, Discs):
        raise TwinError("cross-entropy IS needs disc regions; use coverage.region = 'disc'")
    if not 0.0 < pilot <= 1.0 or stages < 1:
        raise TwinError(f"pilot {pilot}, stages {stages} are out of range; give a pilot share in (0, 1] and >= 1 stage")
    m = len(region)
    u = _uav_rows(uavs, m)
    n0 = min(n, max(1, int(round(pilot * n))))
    rest = n - n0
    sizes = [n0] + [len(c) for c in np.array_split(np.arange(rest), min(stages, rest)) if len(c)]
    inv_area = 1.0 / region.area
    y = np.zeros((m, n))
    rays = np.zeros(m, np.int64)
    sw, sz, szz = np.zeros(m), np.zeros((m, 2)), np.zeros((m, 2, 2))
    nfail, ndraw = np.zeros(m, np.int64), np.zeros(m, np.int64)
    mu, chol, inv, logdet = np.zeros((m, 2)), np.zeros((m, 2, 2)), np.zeros((m, 2, 2)), np.zeros(m)
    brow = np.zeros(m)
    col = 0
    for k in sizes:
        zu = region.sample_uniform(k, rng)
        if brow.any():
            pick = rng.random((m, k)) < brow[:, None]
            eps = rng.standard_normal((m, k, 2))
            zg = mu[:, None, :] + np.einsum("mab,mkb->mka", chol, eps)
            z = np.where(pick[..., None], zg, zu)
        else:
            z = zu
        inside = region.contains(z)
        if brow.any():
            d = z - mu[:, None, :]
            maha = np.einsum("mka,mab,mkb->mk", d, inv, d)
            g = np.exp(-0.5 * maha - np.log(2 * np.pi) - 0.5 * logdet[:, None])
            q = brow[:, None] * g + (1.0 - brow[:, None]) * inside * inv_area[:, None]
        else:
            q = inside * inv_area[:, None]
        f = _failures(los, region, z, inside, u, user_height, path_points)
        w = np.zeros((m, k))
        np.divide(inv_area[:, None], q, out=w, where=inside & (q > 0))
        yk = np.where(f, w, 0.0)
        y[:, col:col + k] = yk
        col += k
        rays += inside.sum(1) * max(1, path_points)
        # the weighted fit to the failures so far
        sw += yk.sum(1)
        sz += np.einsum("mk,mka->ma", yk, z)
        szz += np.einsum("mk,mka,mkb->mab", yk, z, z)
        nfail += f.sum(1)
        ndraw += k
        fit = (nfail > 0) & (nfail < ndraw) & (sw > 0)
        if fit.any():
            mu[fit] = sz[fit] / sw[fit, None]
            cov = szz[fit] / sw[fit, None, None] - mu[fit, :, None] * mu[fit, None, :]
            fl = (sigma_floor * region.radii[fit]) ** 2
            cov[:, 0, 0] += fl
            cov[:, 1, 1] += fl
            chol[fit] = np.linalg.cholesky(cov)
            inv[fit] = np.linalg.inv(cov)
            logdet[fit] = np.log(np.linalg.det(cov))
        brow = np.where(fit, b, 0.0)
    return _result(y, rays, epsilon)
