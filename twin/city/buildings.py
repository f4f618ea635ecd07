"""Buildings from the faces left between the roads: blocks, setback, lots, heights."""

from __future__ import annotations

import numpy as np
import shapely
from shapely.geometry import Polygon, box

from twin.config import BuildingsConfig
from twin.errors import TwinError

STREET_CLEARANCE_M = 0.5  # extra gap between any street surface and a facade [m]


def blocks(streets: shapely.Geometry, bounds: tuple[float, float, float, float]) -> list[Polygon]:
    """The faces of the area not covered by streets, largest first order-independent (sorted by position)."""
    xmin, ymin, xmax, ymax = bounds
    if xmax <= xmin or ymax <= ymin:
        raise TwinError(f"the network's boundary {bounds} has no area; give a network with extent")
    faces = shapely.difference(box(xmin, ymin, xmax, ymax), streets.buffer(STREET_CLEARANCE_M))
    polys = [g for g in getattr(faces, "geoms", [faces]) if isinstance(g, Polygon) and not g.is_empty]
    polys.sort(key=lambda p: (round(p.centroid.y, 3), round(p.centroid.x, 3)))
    return polys


def lots(block: Polygon, cfg: BuildingsConfig) -> list[Polygon]:
    """Shrink a block by the setback and split it into a lots_x x lots_y grid with gaps."""
    inner = block.buffer(-cfg.setback_m, join_style="mitre")
    if inner.is_empty:
        return []
    x0, y0, x1, y1 = inner.bounds
    out = []
    g = cfg.lot_gap_m / 2
    for j in range(cfg.lots_y):
        for i in range(cfg.lots_x):
            cx0 = x0 + (x1 - x0) * i / cfg.lots_x + (g if i > 0 else 0)
            cx1 = x0 + (x1 - x0) * (i + 1) / cfg.lots_x - (g if i < cfg.lots_x - 1 else 0)
            cy0 = y0 + (y1 - y0) * j / cfg.lots_y + (g if j > 0 else 0)
            cy1 = y0 + (y1 - y0) * (j + 1) / cfg.lots_y - (g if j < cfg.lots_y - 1 else 0)
            if cx1 <= cx0 or cy1 <= cy0:
                continue
            piece = inner.intersection(box(cx0, cy0, cx1, cy1))
            for p in getattr(piece, "geoms", [piece]):
                if isinstance(p, Polygon) and p.area >= cfg.min_area_m2:
                    out.append(shapely.normalize(p))
    return out


def draw_heights(n: int, cfg: BuildingsConfig, rng: np.random.Generator) -> np.ndarray:
    """(n,) float64 building heights [m] drawn as configured."""
    lo, hi = cfg.height_min_m, cfg.height_max_m
    if cfg.height_distribution == "uniform":
        return rng.uniform(lo, hi, size=n)
    # lognormal with median at the geometric mean of [lo, hi], ~95% inside the range, clipped
    mu = 0.5 * (np.log(lo) + np.log(hi))
    sigma = max((np.log(hi) - np.log(lo)) / 4, 1e-9)
    return np.clip(rng.lognormal(mu, sigma, size=n), lo, hi)


def make_buildings(streets: shapely.Geometry, bounds: tuple[float, float, float, float],
                   cfg: BuildingsConfig, rng: np.random.Generator) -> tuple[list[Polygon], np.ndarray]:
    """Footprints and heights for the area between the streets."""
    footprints = [lot for b in blocks(streets, bounds) for lot in lots(b, cfg)]
    if cfg.keep_fraction < 1.0 and footprints:
        keep = rng.random(len(footprints)) < cfg.keep_fraction
        footprints = [f for f, k in zip(footprints, keep) if k]
    return footprints, draw_heights(len(footprints), cfg, rng)
