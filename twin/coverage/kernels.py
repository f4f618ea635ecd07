"""The coverage estimators' compiled loops (numba, cached on disk): PIS on mobility discs and the
failure-aware guide.

**PIS on discs** (``defensive_points``, ``disc_terms``, ``pis_reduce``). ``estimators.pis`` on
:class:`twin.coverage.region.Discs` with a :class:`twin.coverage.proposals.GaussianMixture` and
truncation "zero" runs here: at ~10-30 users x 100 draws per call, numpy's per-call overhead
(some 40 calls) cost more than the arithmetic. The random numbers are still drawn by the
caller's numpy Generator, in the same order and with the same calls as
``defensive_mixture(...).sample``, and the float32 trig of the disc draws stays in numpy, so the
points are bit for bit those of the numpy path (tested). The density uses libm's exp: the same
formula, equal to numpy's to ~1e-16 relative.

**The failure-aware guide** (``guide_cull``, ``guide_pieces``, ``guide_draw``, ``guide_count``,
``guide_terms``): the loops behind :class:`twin.coverage.guide.Guide` (the culling, the shadow
pieces, the draws from q_fa and its density); the method is described in
:mod:`twin.coverage.guide`.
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


# ---------------------------------------------------------------- the failure-aware guide
MAX_VERTICES = 24
"""Coarse footprints are simplified until their hull has at most this many vertices."""
SIDES = 32
"""Pieces are clipped to the regular polygon with this many sides circumscribing the disc."""
_VMAX = 2 * MAX_VERTICES + SIDES + 4


@compiled
def guide_cull(centers: np.ndarray, radii: np.ndarray, uavs: np.ndarray, zu: float, bx: np.ndarray, bc: np.ndarray, br: np.ndarray,
          bh: np.ndarray, rmax: float) -> tuple[np.ndarray, np.ndarray]:
    """(user, building) pairs, users in order: the buildings that can shadow each disc."""
    m = centers.shape[0]
    cap = 64
    cu = np.empty(cap, dtype=np.int64)
    cb = np.empty(cap, dtype=np.int64)
    k = 0
    for i in range(m):
        cx, cy, r = centers[i, 0], centers[i, 1], radii[i]
        ux, uy, uz = uavs[i, 0], uavs[i, 1], uavs[i, 2]
        dz = uz - zu
        lo_x = min(cx, ux) - r - rmax
        hi_x = max(cx, ux) + r + rmax
        j0 = np.searchsorted(bx, lo_x)
        j1 = np.searchsorted(bx, hi_x, side="right")
        for b in range(j0, j1):
            h = bh[b]
            if h <= zu:
                continue
            t = 1.0 if dz <= 0.0 or h >= uz else (h - zu) / dz
            ex, ey = t * (ux - cx), t * (uy - cy)  # the segment from the centre, as far as it is below h
            px, py = bc[b, 0] - cx, bc[b, 1] - cy
            ll = ex * ex + ey * ey
            s = 0.0 if ll <= 0.0 else min(1.0, max(0.0, (px * ex + py * ey) / ll))
            qx, qy = px - s * ex, py - s * ey
            lim = r + br[b]
            if qx * qx + qy * qy > lim * lim:
                continue
            if k == cap:
                cap *= 2
                ncu = np.empty(cap, dtype=np.int64)
                ncb = np.empty(cap, dtype=np.int64)
                ncu[:k] = cu[:k]
                ncb[:k] = cb[:k]
                cu, cb = ncu, ncb
            cu[k] = i
            cb[k] = b
            k += 1
    return cu[:k].copy(), cb[:k].copy()


@compiled
def _hull(pts: np.ndarray, n: int, out: np.ndarray) -> int:
    """Convex hull (Andrew's monotone chain, CCW, no repeated end) of pts[:n] into out; vertex count."""
    # insertion sort by (x, y)
    for a in range(1, n):
        x, y = pts[a, 0], pts[a, 1]
        b = a - 1
        while b >= 0 and (pts[b, 0] > x or (pts[b, 0] == x and pts[b, 1] > y)):
            pts[b + 1, 0], pts[b + 1, 1] = pts[b, 0], pts[b, 1]
            b -= 1
        pts[b + 1, 0], pts[b + 1, 1] = x, y
    k = 0
    for a in range(n):  # lower hull
        while k >= 2 and ((out[k - 1, 0] - out[k - 2, 0]) * (pts[a, 1] - out[k - 2, 1])
                          - (out[k - 1, 1] - out[k - 2, 1]) * (pts[a, 0] - out[k - 2, 0])) <= 0.0:
            k -= 1
        out[k, 0], out[k, 1] = pts[a, 0], pts[a, 1]
        k += 1
    lo = k + 1
    for a in range(n - 2, -1, -1):  # upper hull
        while k >= lo and ((out[k - 1, 0] - out[k - 2, 0]) * (pts[a, 1] - out[k - 2, 1])
                           - (out[k - 1, 1] - out[k - 2, 1]) * (pts[a, 0] - out[k - 2, 0])) <= 0.0:
            k -= 1
        out[k, 0], out[k, 1] = pts[a, 0], pts[a, 1]
        k += 1
    return k - 1 if k > 1 else k


GUIDE_NORMALS = np.stack([np.cos(2 * np.pi * np.arange(SIDES) / SIDES), np.sin(2 * np.pi * np.arange(SIDES) / SIDES)], 1)
GON_AREA = SIDES * math.tan(math.pi / SIDES)
"""The circumscribing polygon's area over r^2."""


@compiled
def _clip(poly: np.ndarray, n: int, cx: float, cy: float, apothem: float, tmp: np.ndarray,
          normals: np.ndarray) -> int:
    """Clip the CCW convex polygon poly[:n] (in place) to the regular SIDES-gon with the given
    apothem about (cx, cy) (Sutherland-Hodgman, only the sides some vertex is beyond); the new
    vertex count."""
    for side in range(SIDES):
        nx, ny = normals[side, 0], normals[side, 1]
        out = False
        for a in range(n):
            if (poly[a, 0] - cx) * nx + (poly[a, 1] - cy) * ny > apothem:
                out = True
                break
        if not out:
            continue
        k = 0
        for a in range(n):
            b = (a + 1) % n
            da = (poly[a, 0] - cx) * nx + (poly[a, 1] - cy) * ny - apothem
            db = (poly[b, 0] - cx) * nx + (poly[b, 1] - cy) * ny - apothem
            if da <= 0.0:
                tmp[k, 0], tmp[k, 1] = poly[a, 0], poly[a, 1]
                k += 1
            if (da < 0.0 < db) or (db < 0.0 < da):
                f = da / (da - db)
                tmp[k, 0] = poly[a, 0] + f * (poly[b, 0] - poly[a, 0])
                tmp[k, 1] = poly[a, 1] + f * (poly[b, 1] - poly[a, 1])
                k += 1
        for a in range(k):
            poly[a, 0], poly[a, 1] = tmp[a, 0], tmp[a, 1]
        n = k
        if n < 3:
            return 0
    return n


@compiled
def _area(poly: np.ndarray, n: int) -> float:
    s = 0.0
    for a in range(n):
        b = (a + 1) % n
        s += poly[a, 0] * poly[b, 1] - poly[b, 0] * poly[a, 1]
    return 0.5 * s


@compiled
def guide_pieces(cu: np.ndarray, cb: np.ndarray, centers: np.ndarray, radii: np.ndarray, uavs: np.ndarray, zu: float,
            start: np.ndarray, verts: np.ndarray, bh: np.ndarray, m: int, normals: np.ndarray,
            gon_area: float, beta: float) -> tuple:
    """Each (user, building) pair's shadow piece: hull of F and its scaled copy, clipped to the
    32-gon around the disc. Also (m,) bool: the disc is all coarse shadow (the UAV inside a
    coarse building, or a piece covering the whole 32-gon)."""
    p_count = cu.shape[0]
    out = np.zeros((p_count, _VMAX, 2))
    nv = np.zeros(p_count, dtype=np.int64)
    area = np.zeros(p_count)
    bbox = np.zeros((p_count, 4))
    tri_cum = np.zeros((p_count, _VMAX))
    full = np.zeros(m, dtype=np.bool_)
    pts = np.empty((_VMAX, 2))
    tmp = np.empty((_VMAX, 2))
    rgon = 1.0 / math.cos(math.pi / SIDES)  # circumradius / apothem of the clipping polygon
    for p in range(p_count):
        i, b = cu[p], cb[p]
        if full[i]:
            continue
        ux, uy, uz = uavs[i, 0], uavs[i, 1], uavs[i, 2]
        h = bh[b]
        s0, s1 = start[b], start[b + 1]
        k = s1 - s0
        # distance from the UAV's ground point to the (convex, CCW) footprint; 0 inside
        inside = True
        dmin = np.inf
        for a in range(k):
            ax, ay = verts[s0 + a, 0], verts[s0 + a, 1]
            bx, by = verts[s0 + (a + 1) % k, 0], verts[s0 + (a + 1) % k, 1]
            ex, ey = bx - ax, by - ay
            if ex * (uy - ay) - ey * (ux - ax) < 0.0:
                inside = False
            ll = ex * ex + ey * ey
            t = 0.0 if ll <= 0.0 else min(1.0, max(0.0, ((ux - ax) * ex + (uy - ay) * ey) / ll))
            qx, qy = ux - ax - t * ex, uy - ay - t * ey
            dmin = min(dmin, math.sqrt(qx * qx + qy * qy))
        if inside:
            dmin = 0.0
        reach = math.sqrt((centers[i, 0] - ux) ** 2 + (centers[i, 1] - uy) ** 2) + radii[i] * 1.1
        if h >= uz:
            if dmin <= 0.0:
                full[i] = True
                continue
            s = 1.0 + reach / dmin
        else:
            s = (uz - zu) / (uz - h)
            if dmin > 0.0:
                s = min(s, 1.0 + reach / dmin)
        s = min(s, 1e6)
        for a in range(k):
            x, y = verts[s0 + a, 0], verts[s0 + a, 1]
            pts[a, 0], pts[a, 1] = x, y
            pts[k + a, 0] = ux + s * (x - ux)
            pts[k + a, 1] = uy + s * (y - uy)
        nh = _hull(pts, 2 * k, out[p])
        # the disc against the hull's edges: outside one by more than r: no piece; inside all by
        # the clipping polygon's circumradius: the disc is all shadow
        cx, cy, r = centers[i, 0], centers[i, 1], radii[i]
        contain, apart = nh >= 3, nh < 3
        for a in range(nh):
            bb = a + 1 if a + 1 < nh else 0
            ex, ey = out[p, bb, 0] - out[p, a, 0], out[p, bb, 1] - out[p, a, 1]
            ll = math.sqrt(ex * ex + ey * ey)
            if ll <= 0.0:
                continue
            d = (ex * (cy - out[p, a, 1]) - ey * (cx - out[p, a, 0])) / ll
            if d < rgon * r:
                contain = False
            if d < -r:
                apart = True
                break
        if apart:
            continue
        if contain:
            full[i] = True
            continue
        nc = _clip(out[p], nh, centers[i, 0], centers[i, 1], radii[i], tmp, normals) if nh >= 3 else 0
        nv[p] = nc
        area[p] = _area(out[p], nc) if nc >= 3 else 0.0
        if area[p] >= (1.0 - 1e-9) * gon_area * radii[i] * radii[i]:
            full[i] = True  # the coarse shadow covers the whole disc: U(C) alone
        if nc >= 3:
            bbox[p, 0], bbox[p, 1] = out[p, :nc, 0].min(), out[p, :nc, 1].min()
            bbox[p, 2], bbox[p, 3] = out[p, :nc, 0].max(), out[p, :nc, 1].max()
            acc = 0.0
            for j in range(1, nc - 1):  # the fan triangles' cumulative areas
                ax, ay = out[p, 0, 0], out[p, 0, 1]
                acc += 0.5 * ((out[p, j, 0] - ax) * (out[p, j + 1, 1] - ay)
                              - (out[p, j + 1, 0] - ax) * (out[p, j, 1] - ay))
                tri_cum[p, j] = acc
    row_start = np.zeros(m + 1, dtype=np.int64)
    total = np.zeros(m)
    for p in range(p_count):
        row_start[cu[p] + 1] += 1
        if full[cu[p]]:
            area[p] = 0.0  # rows that sample U(C) alone keep no pieces
        total[cu[p]] += area[p]
    for i in range(m):
        row_start[i + 1] += row_start[i]
    beta_row = np.zeros(m)
    for i in range(m):
        if total[i] > 0.0 and not full[i]:
            beta_row[i] = beta
    return out, nv, area, bbox, tri_cum, row_start, total, beta_row


@compiled
def guide_draw(u: np.ndarray, n: int, beta: np.ndarray, centers: np.ndarray, radii: np.ndarray, row_start: np.ndarray,
          verts: np.ndarray, nv: np.ndarray, area: np.ndarray, total: np.ndarray, tri_cum: np.ndarray) -> np.ndarray:
    """(m * n, 2) draws of q_fa from the uniforms u (m * n, 4): u0 picks the component; for q_G,
    u1 the piece and its fan triangle (by area) and u2, u3 the point in the triangle; for U(C),
    (u1, u2) a point of the disc's bounding square, kept when inside the disc (pi / 4 of the time,
    no trigonometry), else the polar point of (u0 given u0 >= beta, u3), which is independent of
    the rejected pair: uniform on the disc either way."""
    out = np.empty((u.shape[0], 2))
    for t in range(u.shape[0]):
        i = t // n
        if u[t, 0] < beta[i]:
            target = u[t, 1] * total[i]
            p = row_start[i]
            acc = 0.0
            for q in range(row_start[i], row_start[i + 1]):  # the piece, by area
                if area[q] > 0.0:
                    p = q
                    if acc + area[q] >= target:
                        break
                    acc += area[q]
            target -= acc
            j = nv[p] - 2
            for jj in range(1, nv[p] - 1):  # its fan triangle, by area
                if tri_cum[p, jj] >= target and tri_cum[p, jj] > tri_cum[p, jj - 1]:
                    j = jj
                    break
            s, r2 = u[t, 2], u[t, 3]
            if s + r2 > 1.0:
                s, r2 = 1.0 - s, 1.0 - r2
            ax, ay = verts[p, 0, 0], verts[p, 0, 1]
            out[t, 0] = ax + s * (verts[p, j, 0] - ax) + r2 * (verts[p, j + 1, 0] - ax)
            out[t, 1] = ay + s * (verts[p, j, 1] - ay) + r2 * (verts[p, j + 1, 1] - ay)
            continue
        x, y = 2.0 * u[t, 1] - 1.0, 2.0 * u[t, 2] - 1.0
        if x * x + y * y < 1.0:
            out[t, 0] = centers[i, 0] + radii[i] * x
            out[t, 1] = centers[i, 1] + radii[i] * y
        else:
            rho = radii[i] * math.sqrt((u[t, 0] - beta[i]) / (1.0 - beta[i])) * (1.0 - 1e-12)
            ang = 2.0 * math.pi * u[t, 3]
            out[t, 0] = centers[i, 0] + rho * math.cos(ang)
            out[t, 1] = centers[i, 1] + rho * math.sin(ang)
    return out


@compiled
def _count_one(x: float, y: float, p0: int, p1: int, verts: np.ndarray, nv: np.ndarray, area: np.ndarray,
               bbox: np.ndarray) -> int:
    """The number of pieces p0..p1-1 (closed, CCW, convex) containing (x, y)."""
    c = 0
    for p in range(p0, p1):
        if area[p] <= 0.0 or x < bbox[p, 0] or y < bbox[p, 1] or x > bbox[p, 2] or y > bbox[p, 3]:
            continue
        k = nv[p]
        ok = True
        for a in range(k):
            b = a + 1 if a + 1 < k else 0
            if (verts[p, b, 0] - verts[p, a, 0]) * (y - verts[p, a, 1]) \
                    - (verts[p, b, 1] - verts[p, a, 1]) * (x - verts[p, a, 0]) < 0.0:
                ok = False
                break
        if ok:
            c += 1
    return c


@compiled
def guide_count(z: np.ndarray, row_start: np.ndarray, verts: np.ndarray, nv: np.ndarray, area: np.ndarray,
           bbox: np.ndarray) -> np.ndarray:
    """(m, n) the number of the row's pieces containing z[i, j]."""
    m, n = z.shape[0], z.shape[1]
    out = np.zeros((m, n), dtype=np.int64)
    for i in range(m):
        for j in range(n):
            out[i, j] = _count_one(z[i, j, 0], z[i, j, 1], row_start[i], row_start[i + 1], verts, nv, area, bbox)
    return out


@compiled
def guide_terms(z: np.ndarray, centers: np.ndarray, radii: np.ndarray, area_c: np.ndarray, beta: np.ndarray,
           total: np.ndarray, row_start: np.ndarray, verts: np.ndarray, nv: np.ndarray, area: np.ndarray,
           bbox: np.ndarray, user_height: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Inside C, q_fa and the LoS query of the inside draws (Guide.terms)."""
    m, n = z.shape[0], z.shape[1]
    inside = np.zeros((m, n), dtype=np.bool_)
    q = np.zeros((m, n))
    pts = np.empty((m * n, 3))
    idx = np.empty(m * n, dtype=np.int64)
    k = 0
    for i in range(m):
        cx, cy, r2 = centers[i, 0], centers[i, 1], radii[i] * radii[i]
        b = beta[i]
        base = (1.0 - b) / area_c[i]
        for j in range(n):
            x, y = z[i, j, 0], z[i, j, 1]
            ex, ey = x - cx, y - cy
            if ex * ex + ey * ey > r2:
                continue
            inside[i, j] = True
            qq = base
            if b > 0.0:
                qq += b * _count_one(x, y, row_start[i], row_start[i + 1], verts, nv, area, bbox) / total[i]
            q[i, j] = qq
            pts[k, 0], pts[k, 1], pts[k, 2] = x, y, user_height
            idx[k] = i * n + j
            k += 1
    return inside, q, pts[:k], idx[:k]
