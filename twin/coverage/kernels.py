"""Compiled loops for PIS on mobility discs (Algorithm 1's hot path; numba, cached on disk).

``estimators.pis`` on :class:`twin.coverage.region.Discs` with a
:class:`twin.coverage.proposals.GaussianMixture` and truncation "zero" runs here: at ~10-30
users x 100 draws per call, numpy's per-call overhead (some 40 calls) cost more than the
arithmetic. The random numbers are still drawn by the caller's numpy Generator, in the same
order and with the same calls as ``defensive_mixture(...).sample``, and the float32 trig of the
disc draws stays in numpy, so the points are bit for bit those of the numpy path (tested). The
density uses libm's exp: the same formula, equal to numpy's to ~1e-16 relative.
"""

from __future__ import annotations

import math

import numpy as np

from twin.jit import compiled


@compiled
def defensive_points(from_pred: np.ndarray, n: int, u: np.ndarray, eps: np.ndarray, cum_t: np.ndarray,
                     means2: np.ndarray, sigmas2: np.ndarray, rho: np.ndarray, cos: np.ndarray, sin: np.ndarray,
                     centers: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """(m * n, 2) draws: row t from the mixture (its next u, eps) where ``from_pred[t]``, else
    uniform in disc t // n (its next rho, cos, sin), as ``_defensive_draw`` assembles them."""
    total = from_pred.shape[0]
    kk = cum_t.shape[0] + 1
    out = np.empty((total, 2))
    a = 0
    b = 0
    for t in range(total):
        row = t // n
        if from_pred[t]:
            flat = row * kk
            for j in range(kk - 1):
                if np.float64(u[a]) > cum_t[j, row]:
                    flat += 1
            out[t, 0] = means2[flat, 0] + sigmas2[flat, 0] * np.float64(eps[a, 0])
            out[t, 1] = means2[flat, 1] + sigmas2[flat, 1] * np.float64(eps[a, 1])
            a += 1
        else:
            r = radii[row]
            out[t, 0] = centers[row, 0] + r * np.float64(rho[b] * cos[b])
            out[t, 1] = centers[row, 1] + r * np.float64(rho[b] * sin[b])
            b += 1
    return out


@compiled
def disc_terms(z: np.ndarray, centers: np.ndarray, radii: np.ndarray, means: np.ndarray, inv_sigma: np.ndarray,
               lognorm: np.ndarray, user_height: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """For draws z (m, n, 2): inside (m, n) bool, q_pred density g (m, n), and the LoS query of
    the inside draws in row-major order: points (k, 3) [m] and their flat indices (k,)."""
    m, n = z.shape[0], z.shape[1]
    kk = means.shape[1]
    inside = np.zeros((m, n), dtype=np.bool_)
    g = np.zeros((m, n))
    pts = np.empty((m * n, 3))
    idx = np.empty(m * n, dtype=np.int64)
    k = 0
    for i in range(m):
        cx, cy, r2 = centers[i, 0], centers[i, 1], radii[i] * radii[i]
        for j in range(n):
            x, y = z[i, j, 0], z[i, j, 1]
            s = 0.0
            for c in range(kk):
                dx = (x - means[i, c, 0]) * inv_sigma[i, c, 0]
                dy = (y - means[i, c, 1]) * inv_sigma[i, c, 1]
                s += math.exp(lognorm[i, c] - 0.5 * (dx * dx + dy * dy))
            g[i, j] = s
            ex, ey = x - cx, y - cy
            if ex * ex + ey * ey <= r2:
                inside[i, j] = True
                pts[k, 0], pts[k, 1], pts[k, 2] = x, y, user_height
                idx[k] = i * n + j
                k += 1
    return inside, g, pts[:k], idx[:k]


@compiled
def pis_reduce(inside: np.ndarray, g: np.ndarray, fail: np.ndarray, alpha: float,
               area: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per user: the PIS estimate p, its standard error (sample std of the N terms / sqrt N), the
    rays (inside draws) and the predictive P_f (self-normalised weights g / q on the same draws)."""
    m, n = inside.shape
    p = np.zeros(m)
    se = np.full(m, np.inf)
    rays = np.zeros(m, dtype=np.int64)
    pp = np.full(m, np.nan)
    y = np.zeros(n)
    for i in range(m):
        inv_area = 1.0 / area[i]
        tot = 0.0
        den = 0.0
        num = 0.0
        for j in range(n):
            y[j] = 0.0
            if inside[i, j]:
                rays[i] += 1
                inv_q = 1.0 / (alpha * g[i, j] + (1.0 - alpha) / area[i])
                wt = g[i, j] * inv_q
                den += wt
                if fail[i, j]:
                    y[j] = inv_area * inv_q
                    num += wt
            tot += y[j]
        p[i] = tot / n
        if n > 1:
            ss = 0.0
            for j in range(n):
                d = y[j] - p[i]
                ss += d * d
            se[i] = math.sqrt(ss / (n - 1)) / math.sqrt(n)
        if den > 0:
            pp[i] = num / den
    return p, se, rays, pp
