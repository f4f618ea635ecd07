"""A deterministic synthetic OpenStreetMap extract: a street grid with buildings, for tests and benchmarks.

No real extract ships with twin's dependencies that has both streets and many buildings, so the
import figures in docs/EXPERIMENTS.md are measured on this generator. It writes plain OSM XML
(version 0.6) around a chosen origin:

- a ``blocks_x`` x ``blocks_y`` grid of ``highway=residential`` streets (the outer ring and every
  third street ``secondary``), ``block_m`` apart, plus a ``footway`` across the first block;
- in each block a ``lots`` x ``lots`` grid of rectangular ``building`` ways set back from the
  streets, tagged in turn with ``height`` (in the unit forms people write: "12", "15 m", "40'",
  "9.5m"), ``building:levels``, or nothing;
- every ``courtyard_every``-th block holds one multipolygon relation (an outer ring with a
  courtyard hole) instead of its lots;
- ``broken`` multipolygon relations whose outer ring does not close.

Run ``python -m tests.city.osm_synth OUT.osm [--blocks N]`` (from the repository root) to write one.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

LAT0, LON0 = 52.5200, 13.4000  # near Berlin; any origin works
M_PER_DEG_LAT = 111_320.0
HEIGHT_FORMS = ("{m:.0f}", "{m:.1f} m", "{ft:.0f}'", "{m:.1f}m")


class _Writer:
    """Collects nodes, ways and relations with sequential ids and writes them as OSM XML."""

    def __init__(self, lat0: float, lon0: float) -> None:
        self.lat0, self.lon0 = lat0, lon0
        self.m_per_deg_lon = M_PER_DEG_LAT * math.cos(math.radians(lat0))
        self.nodes: list[tuple[int, float, float]] = []
        self.ways: list[tuple[int, list[int], dict[str, str]]] = []
        self.relations: list[tuple[int, list[tuple[str, int, str]], dict[str, str]]] = []

    def node(self, x_m: float, y_m: float) -> int:
        nid = len(self.nodes) + 1
        self.nodes.append((nid, self.lat0 + y_m / M_PER_DEG_LAT, self.lon0 + x_m / self.m_per_deg_lon))
        return nid

    def way(self, refs: list[int], tags: dict[str, str]) -> int:
        wid = len(self.ways) + 1
        self.ways.append((wid, refs, tags))
        return wid

    def ring(self, pts: list[tuple[float, float]], tags: dict[str, str], *, close: bool = True) -> int:
        refs = [self.node(x, y) for x, y in pts]
        return self.way(refs + ([refs[0]] if close else []), tags)

    def relation(self, members: list[tuple[str, int, str]], tags: dict[str, str]) -> int:
        rid = len(self.relations) + 1
        self.relations.append((rid, members, tags))
        return rid

    def write(self, path: Path) -> None:
        def tags_xml(tags: dict[str, str]) -> str:
            return "".join(f'  <tag k={quoteattr(k)} v={quoteattr(v)}/>\n' for k, v in tags.items())

        with open(path, "w", encoding="utf-8") as f:
            f.write('<?xml version="1.0" encoding="UTF-8"?>\n<osm version="0.6" generator="twin.osm_synth">\n')
            lats = [n[1] for n in self.nodes]
            lons = [n[2] for n in self.nodes]
            f.write(f' <bounds minlat="{min(lats):.7f}" minlon="{min(lons):.7f}" '
                    f'maxlat="{max(lats):.7f}" maxlon="{max(lons):.7f}"/>\n')
            for nid, lat, lon in self.nodes:
                f.write(f' <node id="{nid}" version="1" lat="{lat:.7f}" lon="{lon:.7f}"/>\n')
            for wid, refs, tags in self.ways:
                f.write(f' <way id="{wid}" version="1">\n')
                f.write("".join(f'  <nd ref="{r}"/>\n' for r in refs))
                f.write(tags_xml(tags) + " </way>\n")
            for rid, members, tags in self.relations:
                f.write(f' <relation id="{rid}" version="1">\n')
                f.write("".join(f'  <member type="{t}" ref="{r}" role="{role}"/>\n' for t, r, role in members))
                f.write(tags_xml(tags) + " </relation>\n")
            f.write("</osm>\n")


def _height_tags(i: int, rng: np.random.Generator) -> dict[str, str]:
    """Rotate through height / levels / untagged buildings, with the unit forms seen in OSM."""
    kind = i % 3
    if kind == 0:
        m = float(rng.uniform(8.0, 40.0))
        form = HEIGHT_FORMS[(i // 3) % len(HEIGHT_FORMS)]
        return {"building": "yes", "height": form.format(m=m, ft=m / 0.3048)}
    if kind == 1:
        return {"building": "apartments", "building:levels": str(int(rng.integers(2, 9)))}
    return {"building": "yes"}


def write_synthetic_osm(path: str | Path, *, blocks_x: int = 9, blocks_y: int = 9, block_m: float = 130.0,
                        lots: int = 4, setback_m: float = 12.0, courtyard_every: int = 10, broken: int = 1,
                        seed: int = 0, lat0: float = LAT0, lon0: float = LON0) -> dict[str, int]:
    """Write the synthetic extract to ``path``; returns counts of what it holds.

    The defaults make a 1.17 km x 1.17 km city (1.37 km^2) with about 1000 buildings. Counts:
    ``buildings`` (ways and multipolygons, broken ones excluded), ``height``, ``levels``,
    ``untagged``, ``multipolygons``, ``broken``, ``streets``.
    """
    rng = np.random.default_rng(seed)
    w = _Writer(lat0, lon0)
    nx, ny = blocks_x + 1, blocks_y + 1
    grid = [[w.node(i * block_m, j * block_m) for i in range(nx)] for j in range(ny)]
    counts = {"buildings": 0, "height": 0, "levels": 0, "untagged": 0, "multipolygons": 0, "broken": 0, "streets": 0}

    def street_tags(k: int, n: int, name: str) -> dict[str, str]:
        major = k in (0, n - 1) or k % 3 == 0
        return {"highway": "secondary" if major else "residential", "name": name, "maxspeed": "50"}

    for j in range(ny):
        w.way(list(grid[j]), street_tags(j, ny, f"Street {j}"))
        counts["streets"] += 1
    for i in range(nx):
        w.way([grid[j][i] for j in range(ny)], street_tags(i, nx, f"Avenue {i}"))
        counts["streets"] += 1
    # a footpath diagonally across the first block (no buildings are put in that block)
    w.way([grid[0][0], w.node(block_m / 2, block_m / 2), grid[1][1]], {"highway": "footway"})

    b = 0
    for bj in range(blocks_y):
        for bi in range(blocks_x):
            x0, y0 = bi * block_m + setback_m, bj * block_m + setback_m
            inner = block_m - 2 * setback_m
            block_no = bj * blocks_x + bi
            if block_no == 0:
                continue
            if courtyard_every and block_no % courtyard_every == 0:
                outer = w.ring([(x0, y0), (x0 + inner, y0), (x0 + inner, y0 + inner), (x0, y0 + inner)], {})
                c = inner * 0.3
                hole = w.ring([(x0 + c, y0 + c), (x0 + inner - c, y0 + c), (x0 + inner - c, y0 + inner - c),
                               (x0 + c, y0 + inner - c)], {})
                tags = {"type": "multipolygon", **_height_tags(b, rng)}
                w.relation([("way", outer, "outer"), ("way", hole, "inner")], tags)
                counts["multipolygons"] += 1
            else:
                cell = inner / lots
                for lj in range(lots):
                    for li in range(lots):
                        jx, jy = rng.uniform(0.5, 2.0, size=2)
                        bx0, by0 = x0 + li * cell + jx, y0 + lj * cell + jy
                        bw, bh = cell - 2 * jx - rng.uniform(0, 2), cell - 2 * jy - rng.uniform(0, 2)
                        tags = _height_tags(b, rng)
                        w.ring([(bx0, by0), (bx0 + bw, by0), (bx0 + bw, by0 + bh), (bx0, by0 + bh)], tags)
                        counts["buildings"] += 1
                        counts[("height", "levels", "untagged")[b % 3]] += 1
                        b += 1
                continue
            counts["buildings"] += 1
            counts[("height", "levels", "untagged")[b % 3]] += 1
            b += 1
    for k in range(broken):  # an outer ring that never closes: skipped and counted by the importer
        x0, y0 = block_m * 0.3 + 5 * k, block_m * 0.2
        way = w.ring([(x0, y0), (x0 + 10, y0), (x0 + 10, y0 + 10)], {}, close=False)
        w.relation([("way", way, "outer")], {"type": "multipolygon", "building": "yes"})
        counts["broken"] += 1
    w.write(Path(path))
    return counts


def main(argv: list[str] | None = None) -> int:
    """Command line: write a synthetic extract."""
    p = argparse.ArgumentParser(description="write a synthetic OSM extract (streets + ~1000 buildings)")
    p.add_argument("out")
    p.add_argument("--blocks", type=int, default=9, help="blocks per side")
    p.add_argument("--block-m", type=float, default=130.0)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    write_synthetic_osm(a.out, blocks_x=a.blocks, blocks_y=a.blocks, block_m=a.block_m, seed=a.seed)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
