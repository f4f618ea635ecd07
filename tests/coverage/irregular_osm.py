"""An OSM extract of a small city with irregular footprints, written from a seed: L, U and T
shapes, courtyard multipolygons (outer + inner rings), rotated and many-sided footprints, all with
height tags, between residential streets with sidewalks.

``python -m tests.coverage.irregular_osm OUT.osm [--blocks 4] [--seed 0]`` writes one.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
import shapely
from shapely import affinity

LAT0, LON0 = 52.2600, 10.5200
M_LAT = 111_320.0
M_LON = M_LAT * math.cos(math.radians(LAT0))


def _shape(kind: str, w: float, d: float, rng: np.random.Generator) -> shapely.Polygon:
    """A footprint of the given kind within a w x d lot centred at the origin."""
    if kind == "L":
        t = rng.uniform(0.35, 0.5)
        return shapely.Polygon([(0, 0), (w, 0), (w, t * d), (t * w, t * d), (t * w, d), (0, d)])
    if kind == "U":
        t = rng.uniform(0.25, 0.35)
        return shapely.Polygon([(0, 0), (w, 0), (w, d), ((1 - t) * w, d), ((1 - t) * w, t * d), (t * w, t * d),
                                (t * w, d), (0, d)])
    if kind == "T":
        t = rng.uniform(0.3, 0.4)
        return shapely.Polygon([(0, (1 - t) * d), (0, d), (w, d), (w, (1 - t) * d), (0.65 * w, (1 - t) * d),
                                (0.65 * w, 0), (0.35 * w, 0), (0.35 * w, (1 - t) * d)])
    if kind == "court":
        t = rng.uniform(0.25, 0.32)
        return shapely.Polygon([(0, 0), (w, 0), (w, d), (0, d)],
                               [[(t * w, t * d), (t * w, (1 - t) * d), ((1 - t) * w, (1 - t) * d), ((1 - t) * w, t * d)]])
    if kind == "round":
        k = int(rng.integers(7, 15))
        a = np.sort(rng.uniform(0, 2 * np.pi, k))
        rr = rng.uniform(0.35, 0.5, k)
        return shapely.Polygon(np.column_stack([w * (0.5 + rr * np.cos(a)), d * (0.5 + rr * np.sin(a))])).buffer(0)
    return shapely.box(0, 0, w, d)


def city(blocks: int = 4, block_m: float = 110.0, seed: int = 0) -> tuple[list[tuple[float, float]], list, list]:
    """(street polylines as lists of points, footprints, heights [m]) in metres."""
    rng = np.random.default_rng([seed, 31])
    n = blocks + 1
    streets = [[(i * block_m, k * block_m) for i in range(n)] for k in range(n)]
    streets += [[(k * block_m, i * block_m) for i in range(n)] for k in range(n)]
    kinds = ("L", "U", "T", "court", "round", "box")
    fps, hs = [], []
    margin = 14.0  # street half-width + sidewalk + setback
    for bx in range(blocks):
        for by in range(blocks):
            x0, y0 = bx * block_m + margin, by * block_m + margin
            inner = block_m - 2 * margin
            for lx in range(2):
                for ly in range(2):
                    w, d = inner / 2 - 4.0, inner / 2 - 4.0
                    poly = _shape(kinds[int(rng.integers(len(kinds)))], w * rng.uniform(0.7, 1.0),
                                  d * rng.uniform(0.7, 1.0), rng)
                    c = poly.centroid
                    poly = affinity.rotate(poly, float(rng.uniform(-25, 25)), origin=c)
                    cx, cy = x0 + (lx + 0.5) * inner / 2, y0 + (ly + 0.5) * inner / 2
                    poly = affinity.translate(poly, cx - c.x, cy - c.y)
                    fps.append(poly)
                    hs.append(float(rng.uniform(8.0, 45.0)))
    return streets, fps, hs


def write(path: Path, blocks: int = 4, seed: int = 0) -> Path:
    streets, fps, hs = city(blocks, seed=seed)
    nodes: list[str] = []
    ways: list[str] = []
    rels: list[str] = []

    def node(x: float, y: float) -> int:
        nodes.append(f'<node id="{len(nodes) + 1}" version="1" lat="{LAT0 + y / M_LAT:.7f}" '
                     f'lon="{LON0 + x / M_LON:.7f}"/>')
        return len(nodes)

    def way(pts: list, tags: dict, close: bool) -> int:
        refs = [node(float(x), float(y)) for x, y in pts]
        refs += [refs[0]] if close else []
        body = "".join(f'<nd ref="{r}"/>' for r in refs) + "".join(f'<tag k="{k}" v="{v}"/>' for k, v in tags.items())
        ways.append(f'<way id="{len(ways) + 1}" version="1">{body}</way>')
        return len(ways)

    for k, s in enumerate(streets):
        way(s, {"highway": "residential", "name": f"Street {k}", "sidewalk": "both"}, False)
    for p, h in zip(fps, hs):
        tags = {"building": "yes", "height": f"{h:.1f}"}
        outer = list(p.exterior.coords)[:-1]
        if not p.interiors:
            way(outer, tags, True)
            continue
        o = way(outer, {}, True)
        members = [(o, "outer")] + [(way(list(r.coords)[:-1], {}, True), "inner") for r in p.interiors]
        body = "".join(f'<member type="way" ref="{r}" role="{role}"/>' for r, role in members)
        body += "".join(f'<tag k="{k}" v="{v}"/>' for k, v in {"type": "multipolygon", **tags}.items())
        rels.append(f'<relation id="{len(rels) + 1}" version="1">{body}</relation>')
    xml = '<?xml version="1.0" encoding="UTF-8"?>\n<osm version="0.6" generator="twin-tests">\n'
    xml += "\n".join(nodes + ways + rels) + "\n</osm>\n"
    path.write_text(xml, encoding="utf-8")
    return path


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--blocks", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    write(Path(a.out), a.blocks, a.seed)
