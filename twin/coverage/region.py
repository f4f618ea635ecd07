"""Mobility regions C: where a user can be at the end of a decision interval.

Everything here is batched over m users: a region object holds m regions at once, points are
``(m, n, 2)`` float64 [m] (n points per user) and per-user quantities are ``(m,)``. One user is
simply m = 1 (:func:`Disc`).

- :class:`Discs`: the paper's mobility disc C = {z : |z - u_t| <= r}, r = v_u * Delta t.
- :class:`PolygonRegions`: any polygon per user; :func:`street_regions` builds C intersected with
  the street area, the city's walkable ∪ drivable polygons, for every user (a user cannot be
  inside a building; pedestrians cross roads and vehicles stop at kerbs): the region the planning
  env's street raster (:mod:`twin.coverage.street`) represents on 1 m cells.

Radius floor: a user standing still has r = v * Delta t = 0, for which C has no area and the
uniform density 1/A does not exist. :func:`mobility_radius` floors r at ``coverage.min_radius_m``
and takes the speed as the largest over the last H samples, so that a car waiting at a red light
is checked over the distance it covers once it starts again, not over a point.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import shapely

from twin.errors import TwinError

DISC_SEGMENTS = 128
"""Quarter-circle segments of the polygon that stands in for a disc in shapely (512 vertices)."""


def _check_radii(radii: Any, what: str = "radius") -> np.ndarray:
    r = np.asarray(radii, dtype=np.float64).reshape(-1)
    if not np.isfinite(r).all():
        raise TwinError(f"a mobility {what} is not finite ({r[~np.isfinite(r)][0]}); check the user velocities")
    if (r < 0).any():
        raise TwinError(f"mobility {what} {r[r < 0][0]:.6g} m is negative; give a radius >= 0 "
                        "(r = speed * decision interval)")
    if (r == 0).any():
        raise TwinError("mobility radius 0 m has no area; floor it with coverage.min_radius_m "
                        "(twin.coverage.region.mobility_radius does)")
    return r


class Discs:
    """m mobility discs.

    Args:
        centers: (m, 2) float64 disc centres u_t [m].
        radii: (m,) float64 radii r > 0 [m].
    """

    def __init__(self, centers: Any, radii: Any) -> None:
        c = np.asarray(centers, dtype=np.float64).reshape(-1, 2)
        r = _check_radii(radii)
        if len(r) != len(c):
            raise TwinError(f"{len(c)} disc centres but {len(r)} radii; give one radius per centre")
        if not np.isfinite(c).all():
            raise TwinError("a disc centre is not finite; drop absent users before verifying them")
        self.centers, self.radii = c, r
        self.area = np.pi * r**2
        self._poly: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.radii)

    @property
    def bbox(self) -> np.ndarray:
        """(m, 4) [xmin, ymin, xmax, ymax] [m]."""
        c, r = self.centers, self.radii[:, None]
        return np.concatenate([c - r, c + r], axis=1)

    def contains(self, z: np.ndarray) -> np.ndarray:
        """(m, n) bool: z (m, n, 2) [m] inside (or on) disc i."""
        d = z - self.centers[:, None, :]
        return np.einsum("mnk,mnk->mn", d, d) <= (self.radii**2)[:, None]

    def sample_uniform(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """(m, n, 2) points uniform over each disc [m]: radius r sqrt(U), angle 2 pi U."""
        return self.sample_at(np.repeat(np.arange(len(self)), n), rng).reshape(len(self), n, 2)

    def sample_at(self, rows: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """(k, 2) one uniform point in disc ``rows[i]`` for each i.

        The unit-disc offsets are float32 (twice as fast), shrunk by 1e-6 so that every point
        passes ``contains`` (the density's area is off by 2e-6 relative); the points are float64.
        """
        u = rng.random((2, len(rows)), dtype=np.float32)
        rho = np.sqrt(u[0]) * np.float32(1.0 - 1e-6)  # strictly inside despite float32 trig rounding
        ang = np.float32(2.0 * np.pi) * u[1]
        r = self.radii[rows]
        out = np.empty((len(rows), 2))
        out[:, 0] = self.centers[rows, 0] + r * (rho * np.cos(ang))
        out[:, 1] = self.centers[rows, 1] + r * (rho * np.sin(ang))
        return out

    def polygons(self) -> np.ndarray:
        """(m,) shapely polygons for the discs (512 vertices), the radius scaled so that the
        polygon's area equals pi r^2 (exact NLoS shares)."""
        if self._poly is None:
            k = 4 * DISC_SEGMENTS
            ang = np.linspace(0.0, 2.0 * np.pi, k, endpoint=False)
            ring = np.stack([np.cos(ang), np.sin(ang)], axis=1) * np.sqrt(2.0 * np.pi / (k * np.sin(2.0 * np.pi / k)))
            self._poly = shapely.polygons(self.centers[:, None, :] + self.radii[:, None, None] * ring[None])
        return self._poly

    def take(self, index: Any) -> Discs:
        """The discs at ``index`` (an int array, possibly with repeats)."""
        idx = np.asarray(index, dtype=np.int64)
        return Discs(self.centers[idx], self.radii[idx])


def Disc(center: Any, radius: float) -> Discs:  # noqa: N802 - reads as a constructor
    """One disc (a batch of m = 1): centre (2,) [m], radius > 0 [m]."""
    return Discs(np.asarray(center, dtype=np.float64).reshape(1, 2), [radius])


class PolygonRegions:
    """m polygonal regions (for example C intersected with the street area).

    Uniform samples come from rejection in each region's disc (every region here lies inside
    its bounding disc); the density is 1 / area(polygon). ``contains`` tests the polygon itself,
    so that sampling, density and the exact NLoS share all refer to the same set.

    Args:
        polys: (m,) shapely Polygons/MultiPolygons with positive area [m].
        discs: the (m,) discs the polygons were cut from (their centres anchor the continuous-time
            variant; samples are drawn in each disc's bounding square).
    """

    def __init__(self, polys: Any, discs: Discs) -> None:
        self.polys = np.asarray(polys, dtype=object).reshape(-1)
        if len(self.polys) != len(discs):
            raise TwinError(f"{len(self.polys)} polygons but {len(discs)} discs; give one of each per user")
        self.area = shapely.area(self.polys).astype(np.float64)
        if not (self.area > 0).all():
            raise TwinError("a region has no area; use the disc region or a larger coverage.min_radius_m")
        shapely.prepare(self.polys)
        self.discs = discs
        self.centers, self.radii = discs.centers, discs.radii
        b = shapely.bounds(self.polys)
        self.bbox = b

    def __len__(self) -> int:
        return len(self.polys)

    def contains(self, z: np.ndarray) -> np.ndarray:
        """(m, n) bool: z (m, n, 2) inside polygon i."""
        return shapely.contains_xy(self.polys[:, None], z[..., 0], z[..., 1])

    def sample_at(self, rows: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """(k, 2) one uniform point in polygon ``rows[i]`` for each i."""
        rows = np.asarray(rows, np.int64)
        out = np.empty((len(rows), 2))
        for i in np.unique(rows):
            sel = np.flatnonzero(rows == i)
            out[sel] = self._draw(int(i), len(sel), rng)
        return out

    def sample_uniform(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """(m, n, 2) points uniform over each polygon, by rejection in its bounding box."""
        out = np.empty((len(self), n, 2))
        for i in range(len(self)):
            out[i] = self._draw(i, n, rng)
        return out

    def _draw(self, i: int, n: int, rng: np.random.Generator) -> np.ndarray:
        out = np.empty((n, 2))
        poly, lo, hi = self.polys[i], self.bbox[i, :2], self.bbox[i, 2:]
        share = self.area[i] / max(float(np.prod(hi - lo)), 1e-300)
        got = 0
        for _ in range(10_000):
            if got == n:
                return out
            k = int(1.2 * (n - got) / share) + 8
            z = lo + (hi - lo) * rng.random((k, 2))
            z = z[shapely.contains_xy(poly, z[:, 0], z[:, 1])][: n - got]
            out[got:got + len(z)] = z
            got += len(z)
        raise TwinError("a street region is too thin to sample; use coverage.region = 'disc'")

    def polygons(self) -> np.ndarray:
        """(m,) the polygons themselves (they are the region: no approximation)."""
        return self.polys

    def take(self, index: Any) -> PolygonRegions:
        idx = np.asarray(index, dtype=np.int64)
        return PolygonRegions(self.polys[idx], self.discs.take(idx))


Region = Discs | PolygonRegions


def street_regions(discs: Discs, street: Any, min_share: float = 0.01) -> PolygonRegions:
    """C intersected with ``street``, the street area (``city.streets``: walkable ∪ drivable), for
    every user.

    A user whose disc holds less than ``min_share`` of street area (a position just off the
    mapped lanes) keeps the whole disc polygon.
    """
    disc_p = discs.polygons()
    polys = np.empty(len(discs), dtype=object)
    for i in range(len(discs)):
        cut = shapely.intersection(disc_p[i], street)
        polys[i] = cut if cut.area >= min_share * disc_p[i].area else disc_p[i]
    return PolygonRegions(polys, discs)


def mobility_radius(speed_history: np.ndarray, interval_s: float, min_radius_m: float) -> np.ndarray:
    """(m,) radius r = max(min_radius_m, interval_s * max speed over the history) [m].

    Args:
        speed_history: (m, H) float speeds [m/s] (zeros where there is no sample yet).
        interval_s: the decision interval Delta t [s].
        min_radius_m: floor for users standing still [m], > 0.
    """
    if not min_radius_m > 0:
        raise TwinError(f"coverage.min_radius_m = {min_radius_m} is not allowed; give a radius floor > 0 m")
    s = np.array(speed_history, dtype=np.float64)
    s[np.isnan(s)] = 0.0  # (np.nan_to_num, without its overhead: +inf stays +inf, as it should)
    vmax = s.max(axis=1) if s.ndim == 2 and s.shape[1] else np.zeros(len(s))
    return np.maximum(interval_s * vmax, float(min_radius_m))
