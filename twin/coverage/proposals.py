"""Proposal densities q over the ground plane, batched over m users.

Every proposal offers

- ``sample(n, rng) -> (m, n, 2)`` float64 points [m], consuming ``rng`` in a fixed order, and
  ``sample_at(rows, rng) -> (k, 2)``, one point for each listed row (what mixtures use, so that
  each draw costs one component's sampling only);
- ``pdf(z, inside=None) -> (m, n)`` float64 density [1/m^2] at z (m, n, 2), *not* truncated to
  the region (``inside``, the (m, n) mask of z in the region a uniform component lives on, saves
  recomputing it);
- ``mass(region) -> (m,)`` the probability the proposal puts inside each user's region (1 for
  densities that live inside it; Gauss-Legendre quadrature for Gaussian mixtures on discs);
- ``take(index)``: the rows at ``index`` (repeats allowed, nothing recomputed).

The paper's defensive mixture q_pis = alpha q_pred + (1 - alpha) U(C) is :func:`defensive_mixture`;
the failure-aware proposal of docs/COVERAGE.md is :class:`twin.coverage.guide.Guide`.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.special import ndtr

from twin.coverage.region import Discs, Region
from twin.errors import TwinError

_GL_T, _GL_W = np.polynomial.legendre.leggauss(96)


def check_alpha(alpha: float, what: str = "alpha") -> float:
    """alpha as a float in [0, 1); TwinError otherwise."""
    a = float(alpha)
    if not (0.0 <= a < 1.0):
        raise TwinError(f"{what} = {alpha} is outside [0, 1); give a mixture weight such as 0.6 "
                        "(1 would drop the uniform fallback and unbound the importance weights)")
    return a


class UniformProposal:
    """U(C): uniform over each user's region; density 1 / area inside, 0 outside."""

    def __init__(self, region: Region) -> None:
        self.region = region
        self.m = len(region)

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        return self.region.sample_uniform(n, rng)

    def sample_at(self, rows: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        return self.region.sample_at(rows, rng)

    def pdf(self, z: np.ndarray, inside: np.ndarray | None = None) -> np.ndarray:
        ins = self.region.contains(z) if inside is None else inside
        return ins / self.region.area[:, None]

    def mass(self, region: Region) -> np.ndarray:
        if region is not self.region:
            raise TwinError("the uniform proposal's mass is known only on its own region; pass that region")
        return np.ones(self.m)

    def take(self, index: Any) -> UniformProposal:
        return UniformProposal(self.region.take(index))


class GaussianMixture:
    """Per-user Gaussian mixtures with diagonal covariances, in world coordinates.

    Args:
        weights: (m, K) mixture weights (rows sum to 1).
        means: (m, K, 2) component means [m] (world frame).
        sigmas: (m, K, 2) component standard deviations along x and y [m], > 0.
    """

    def __init__(self, weights: Any, means: Any, sigmas: Any) -> None:
        self.weights = np.asarray(weights, dtype=np.float64)
        self.means = np.asarray(means, dtype=np.float64)
        self.sigmas = np.asarray(sigmas, dtype=np.float64)
        m, k = self.weights.shape
        if self.means.shape != (m, k, 2) or self.sigmas.shape != (m, k, 2):
            raise TwinError(f"mixture shapes disagree: weights {self.weights.shape}, means {self.means.shape}, "
                            f"sigmas {self.sigmas.shape}; expected (m, K), (m, K, 2), (m, K, 2)")
        # one reduction each on the fast path: a NaN/inf mean makes the sum non-finite (an overflowing
        # sum of finite means falls back to the exact check); min/max propagate NaN
        s = self.sigmas
        finite_mu = bool(np.isfinite(self.means.sum())) or bool(np.isfinite(self.means).all())
        if not (finite_mu and (s.size == 0 or (s.min() > 0 and s.max() < np.inf))):
            raise TwinError("a mixture has non-finite means or non-positive sigmas; check the predictor output")
        self.m = m
        self._cum = np.cumsum(self.weights, axis=1)
        self._cum /= self._cum[:, -1:]
        self._lognorm = np.log(self.weights + 1e-300) - np.log(2 * np.pi) - np.log(self.sigmas).sum(-1)
        self._inv_sigma = 1.0 / self.sigmas
        self._cum_t = np.ascontiguousarray(self._cum[:, :-1].T)  # (K - 1, m)
        self._means2, self._sigmas2 = self.means.reshape(-1, 2), self.sigmas.reshape(-1, 2)
        self._pdf_terms = (self.means[:, :, 0, None], self.means[:, :, 1, None],
                           self._inv_sigma[:, :, 0, None], self._inv_sigma[:, :, 1, None])

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        return self.sample_at(np.repeat(np.arange(self.m), n), rng).reshape(self.m, n, 2)

    def sample_at(self, rows: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        u = rng.random(len(rows), dtype=np.float32)
        eps = rng.standard_normal((len(rows), 2), dtype=np.float32)
        kk = self.weights.shape[1]
        flat = rows * kk  # + the component: the count of cumulative weights below u
        for j in range(kk - 1):
            flat += u > self._cum_t[j].take(rows)
        out = self._means2.take(flat, axis=0)
        out += self._sigmas2.take(flat, axis=0) * eps
        return out

    def pdf(self, z: np.ndarray, inside: np.ndarray | None = None) -> np.ndarray:
        # (m, K, n): components outside, draws innermost (contiguous inner loops)
        zx, zy = z[:, None, :, 0], z[:, None, :, 1]
        mx, my, ix, iy = self._pdf_terms
        dx = zx - mx
        dx *= ix
        dy = zy - my
        dy *= iy
        dx *= dx
        dy *= dy
        dx += dy
        dx *= -0.5
        dx += self._lognorm[:, :, None]
        np.exp(dx, out=dx)
        return dx.sum(1)

    def mass(self, region: Region) -> np.ndarray:
        """(m,) mixture mass inside each disc (quadrature, |error| < 1e-6 in the tests)."""
        if not isinstance(region, Discs):
            raise TwinError("truncation = 'renormalise' needs disc regions (a Gaussian's mass over a street "
                            "polygon is not computed); use truncation = 'zero'")
        per = gaussian_disc_mass(self.means, self.sigmas, region.centers[:, None, :], region.radii[:, None])
        return (self.weights * per).sum(1)

    def take(self, index: Any) -> GaussianMixture:
        i = np.asarray(index, dtype=np.int64)
        return GaussianMixture(self.weights[i], self.means[i], self.sigmas[i])


def constant_velocity(xy: Any, velocity: Any, interval_s: float, min_radius_m: float) -> GaussianMixture:
    """q_pred without a trained predictor: one Gaussian at the constant-velocity midpoint
    u + v Delta t / 2 with standard deviation r / 3, r = max(|v| Delta t, ``min_radius_m``) (the
    planning env's kinematic stand-in for the LSTM-MDN). xy, velocity: (m, 2) [m], [m/s]."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    v = np.asarray(velocity, dtype=np.float64).reshape(-1, 2)
    r = np.maximum(np.sqrt((v * v).sum(1)) * interval_s, min_radius_m)
    sig = np.repeat((r / 3.0)[:, None, None], 2, axis=2)
    return GaussianMixture(np.ones((len(xy), 1)), (xy + 0.5 * interval_s * v)[:, None, :], sig)


def gaussian_disc_mass(mu: np.ndarray, sigma: np.ndarray, center: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """Mass of N(mu, diag(sigma^2)) inside the disc |z - center| <= radius (broadcast shapes).

    mu, sigma, center: (..., 2) [m]; radius (...) [m]. The x-integral of
    phi_x(x) [Phi_y(y_hi(x)) - Phi_y(y_lo(x))] is taken with x = cx + r sin(theta) (smooth at the
    disc's edge) over the part of the disc within 9 sigma_x of mu_x, by 96-point Gauss-Legendre.
    """
    mu, sigma, center = np.broadcast_arrays(mu, sigma, center)
    r = np.broadcast_to(radius, mu.shape[:-1])
    mx, my, sx, sy = mu[..., 0], mu[..., 1], sigma[..., 0], sigma[..., 1]
    cx, cy = center[..., 0], center[..., 1]
    lo = np.clip((np.maximum(cx - r, mx - 9 * sx) - cx) / r, -1, 1)
    hi = np.clip((np.minimum(cx + r, mx + 9 * sx) - cx) / r, -1, 1)
    a, b = np.arcsin(lo), np.arcsin(hi)
    half, mid = 0.5 * np.maximum(b - a, 0.0), 0.5 * (a + b)
    th = mid[..., None] + half[..., None] * _GL_T
    x = cx[..., None] + r[..., None] * np.sin(th)
    h = r[..., None] * np.cos(th)
    px = np.exp(-0.5 * ((x - mx[..., None]) / sx[..., None]) ** 2) / (np.sqrt(2 * np.pi) * sx[..., None])
    py = ndtr((cy[..., None] + h - my[..., None]) / sy[..., None]) - ndtr((cy[..., None] - h - my[..., None]) / sy[..., None])
    return np.clip(half * (px * py * h * _GL_W).sum(-1), 0.0, 1.0)


class Mixture:
    """sum_j w_j q_j, with per-user weights.

    Args:
        components: proposals with the same m.
        weights: (J,) or (m, J) non-negative weights (rows are normalised to sum to 1).
    """

    def __init__(self, components: list, weights: Any) -> None:
        self.components = list(components)
        self.m = self.components[0].m
        w = np.broadcast_to(np.asarray(weights, dtype=np.float64), (self.m, len(self.components))).copy()
        if (w < 0).any() or not (w.sum(1) > 0).all():
            raise TwinError("mixture weights must be >= 0 with a positive sum per user; fix the weights")
        self.weights = w / w.sum(1, keepdims=True)
        self._cum = np.cumsum(self.weights, axis=1)

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """The draws of ``sample_at(np.repeat(np.arange(m), n), rng)``, without the per-draw
        gathers (draw i of row r is flat index r n + i)."""
        u = rng.random(self.m * n).reshape(self.m, n)
        j = np.zeros((self.m, n), dtype=np.intp)
        for jj in range(len(self.components) - 1):
            j += u > self._cum[:, jj, None]
        j = j.reshape(-1)
        out = np.empty((self.m * n, 2))
        for jj, comp in enumerate(self.components):
            sel = np.flatnonzero(j == jj)
            if len(sel):
                out[sel] = comp.sample_at(sel // n, rng)
        return out.reshape(self.m, n, 2)

    def sample_at(self, rows: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Pick each draw's component, then draw from each component only its own draws."""
        u = rng.random(len(rows))
        j = (u[:, None] > self._cum[rows, :-1]).sum(-1)
        out = np.empty((len(rows), 2))
        for jj, comp in enumerate(self.components):
            sel = np.flatnonzero(j == jj)
            if len(sel):
                out[sel] = comp.sample_at(rows[sel], rng)
        return out

    def pdf(self, z: np.ndarray, inside: np.ndarray | None = None) -> np.ndarray:
        out = np.zeros(z.shape[:2])
        for jj, comp in enumerate(self.components):
            out += self.weights[:, jj, None] * comp.pdf(z, inside)
        return out

    def mass(self, region: Region) -> np.ndarray:
        return sum(self.weights[:, jj] * comp.mass(region) for jj, comp in enumerate(self.components))

    def take(self, index: Any) -> Mixture:
        i = np.asarray(index, dtype=np.int64)
        return Mixture([c.take(i) for c in self.components], self.weights[i])


def defensive_mixture(pred: Any, region: Region, alpha: float) -> Mixture:
    """The paper's q_pis = alpha q_pred + (1 - alpha) U(C), alpha in [0, 1)."""
    a = check_alpha(alpha)
    return Mixture([pred, UniformProposal(region)], [a, 1.0 - a])
