"""Building footprints and heights from an OSM extract, in the SUMO network's frame.

Footprints come from closed ``building=*`` ways and ``type=multipolygon`` building relations
(holes kept), assembled by osmium's area handler. Multipolygons osmium cannot assemble (a ring
that does not close, a missing member) are skipped and counted, as are building ways that do not
close. Coordinates are projected with the network's own ``<location projParameter=... netOffset=...>``
through pyproj, so buildings and lanes share one frame.

Heights, in this order: the ``height`` tag (or ``building:height``; "12", "12 m", "12.5m",
"40'", "40 ft", "12'6\\"", decimal commas), else ``building:levels`` x ``storey_m``, else a draw
from the config's height distribution (``height_distribution`` on [``height_min_m``,
``height_max_m``]). A tag outside (0, 1000] m or (0, 200] levels is treated as missing.

Cleaning (each step in array form where shapely allows): ``make_valid``; clip to the network's
boundary; subtract every lane, walking area and junction grown by ``STREET_CLEARANCE_M`` (the
rule of the blocks code, so no footprint touches a street); an opening by ``SLIVER_M`` removes
slivers and spikes thinner than ``2 * SLIVER_M``; overlapping buildings are made disjoint
(larger first keeps the shared area); parts under ``min_area_m2`` are dropped.

``twin.scenario.build_bundle`` calls :func:`osm_buildings` when a scenario says
``buildings.source = "osm"``.
"""

from __future__ import annotations

import logging
import re
import xml.etree.ElementTree as ET
from collections.abc import Callable
from pathlib import Path

import numpy as np
import shapely
from shapely.geometry import LineString, Polygon, box

from twin.atomic import temp_dir
from twin.city.buildings import STREET_CLEARANCE_M, draw_heights
from twin.city.network import NetworkGeometry
from twin.config import BuildingsConfig
from twin.errors import TwinError
from twin.osm.extract import EXTRACT_NAME, check_input, write_extract

log = logging.getLogger(__name__)

SLIVER_M = 0.5  # parts thinner than 2 x this are removed [m]
MAX_HEIGHT_M = 1000.0
MAX_LEVELS = 200.0
FOOT_M = 0.3048
INCH_M = 0.0254

_NUM = r"(\d+(?:\.\d+)?)"
_METRES = re.compile(rf"^{_NUM}\s*(m|metres?|meters?)?$")
_FEET = re.compile(rf"^{_NUM}\s*(?:'|ft|feet|foot)\s*(?:{_NUM}\s*(?:\"|''|in|inch|inches))?$")
_LEADING_NUM = re.compile(rf"^\s*{_NUM}")


# ---------------------------------------------------------------------- heights
def parse_height(text: str | None) -> float | None:
    """A ``height`` tag in metres, or None when missing, unparseable or outside (0, 1000] m."""
    if not text:
        return None
    t = text.strip().lower().replace(",", ".")
    m = _METRES.match(t)
    if m:
        h = float(m.group(1))
    else:
        m = _FEET.match(t)
        if not m:
            return None
        h = float(m.group(1)) * FOOT_M + (float(m.group(2)) * INCH_M if m.group(2) else 0.0)
    return h if 0.0 < h <= MAX_HEIGHT_M else None


def parse_levels(text: str | None) -> float | None:
    """A ``building:levels`` tag as a number of storeys ("3", "3.5", "4;5" -> 4), or None."""
    if not text:
        return None
    m = _LEADING_NUM.match(text.replace(",", "."))
    if not m:
        return None
    n = float(m.group(1))
    return n if 0.0 < n <= MAX_LEVELS else None


# ---------------------------------------------------------------------- projection
def net_projection(net_file: Path) -> tuple[str, tuple[float, float]]:
    """The network's ``projParameter`` and ``netOffset`` (read from its <location>)."""
    try:
        for _, el in ET.iterparse(net_file, events=("start",)):
            if el.tag == "location":
                proj = el.get("projParameter", "!")
                off = tuple(float(v) for v in el.get("netOffset", "0,0").split(","))
                if proj in ("", "!"):
                    break
                return proj, (off[0], off[1])
    except (ET.ParseError, ValueError, OSError) as e:
        raise TwinError(f"{net_file}: cannot read the network's <location> ({e}); rebuild it") from None
    raise TwinError(f"{net_file}: the network has no geographic projection; build it from OSM with netconvert")


def _projector(net_file: Path) -> Callable[[np.ndarray], np.ndarray]:
    """(n, 2) lon/lat [deg] -> (n, 2) network x/y [m], for shapely.transform."""
    from pyproj import CRS, Transformer

    proj, (dx, dy) = net_projection(net_file)
    tr = Transformer.from_crs(CRS.from_epsg(4326), CRS.from_proj4(proj), always_xy=True)

    def project(lonlat: np.ndarray) -> np.ndarray:
        x, y = tr.transform(lonlat[:, 0], lonlat[:, 1])
        return np.column_stack([np.asarray(x) + dx, np.asarray(y) + dy])

    return project


# ---------------------------------------------------------------------- reading
def read_buildings(extract: Path) -> tuple[list[shapely.Geometry], list[dict[str, str]], dict[str, int]]:
    """Building areas of an OSM XML extract in lon/lat, their tags, and the broken-object counts.

    Returns (geometries, tags, {"broken_multipolygons": k, "broken_ways": k2}) with geometries in
    the order osmium yields them (ways by id, then relations by id).
    """
    import osmium
    from osmium.osm import AREA, NODE, RELATION, WAY

    wkb = osmium.geom.WKBFactory()
    geoms: list[shapely.Geometry] = []
    tags: list[dict[str, str]] = []
    mp_relations: set[int] = set()
    mp_areas: set[int] = set()
    broken_ways = 0
    fp = (osmium.FileProcessor(osmium.io.File(str(extract), "osm"), NODE | WAY | RELATION | AREA)
          .with_areas(osmium.filter.KeyFilter("building"))
          .with_filter(osmium.filter.KeyFilter("building")))
    try:
        for obj in fp:
            if obj.tags.get("building") == "no":
                continue
            if obj.is_area():
                try:  # osmium hands on a ringless area for a multipolygon it could not assemble
                    g = shapely.from_wkb(wkb.create_multipolygon(obj))
                except (RuntimeError, shapely.errors.GEOSException):
                    g = None
                if g is None or g.is_empty:
                    broken_ways += int(obj.from_way())
                    continue
                if not obj.from_way():
                    mp_areas.add(obj.orig_id())
                geoms.append(g)
                tags.append({k: obj.tags[k] for k in ("height", "building:height", "building:levels") if k in obj.tags})
            elif obj.is_relation():
                if obj.tags.get("type") == "multipolygon":
                    mp_relations.add(obj.id)
            elif obj.is_way():
                nodes = obj.nodes
                if len(nodes) < 4 or nodes[0].ref != nodes[len(nodes) - 1].ref:
                    broken_ways += 1
    except (RuntimeError, ValueError, osmium.InvalidLocationError) as e:
        raise TwinError(f"{extract}: cannot read the buildings ({str(e).splitlines()[0][:200]}); "
                        "export the extract again") from None
    return geoms, tags, {"broken_multipolygons": len(mp_relations - mp_areas), "broken_ways": broken_ways}


def building_height(tags: dict[str, str], storey_m: float) -> tuple[float | None, str]:
    """(height [m] or None, source) with source "height" | "levels" | "default"."""
    for key in ("height", "building:height"):
        h = parse_height(tags.get(key))
        if h is not None:
            return h, "height"
    n = parse_levels(tags.get("building:levels"))
    if n is not None:
        return n * storey_m, "levels"
    return None, "default"


# ---------------------------------------------------------------------- cleaning
def street_pieces(geom: NetworkGeometry) -> np.ndarray:
    """(k,) shapely polygons: each lane, walking area and junction grown by STREET_CLEARANCE_M."""
    lines, widths, polys = [], [], list(geom.junctions)
    for lane in geom.lanes:
        if lane.kind == "walkingarea" and len(lane.shape) >= 3:
            polys.append(Polygon(lane.shape).buffer(0))
        else:
            lines.append(LineString(lane.shape))
            widths.append(lane.width_m / 2)
    pieces = list(shapely.buffer(np.asarray(lines, dtype=object), np.asarray(widths), cap_style="flat")) if lines else []
    arr = np.asarray(pieces + polys, dtype=object)
    return shapely.buffer(arr, STREET_CLEARANCE_M) if len(arr) else arr


def _polygons(g: shapely.Geometry) -> list[Polygon]:
    if isinstance(g, Polygon):
        return [] if g.is_empty else [g]
    return [p for part in getattr(g, "geoms", []) for p in _polygons(part)]


def _open(g: shapely.Geometry) -> shapely.Geometry:
    """Remove parts and spikes thinner than 2 * SLIVER_M, never growing the shape."""
    opened = g.buffer(-SLIVER_M, join_style="mitre").buffer(SLIVER_M, join_style="mitre")
    return shapely.intersection(opened, g)


def clean_footprints(shapes: list[shapely.Geometry], geom: NetworkGeometry,
                     min_area_m2: float) -> list[tuple[int, Polygon]]:
    """Valid, disjoint footprints clear of every street, as (source index, polygon) pairs."""
    if not shapes:
        return []
    arr = shapely.make_valid(np.asarray(shapes, dtype=object))
    arr = shapely.intersection(arr, box(*geom.bounds))
    pieces = street_pieces(geom)
    if len(pieces):
        tree = shapely.STRtree(pieces)
        src, hit = tree.query(arr, predicate="intersects")
        by_src: dict[int, list[int]] = {}
        for s, h in zip(src.tolist(), hit.tolist()):
            by_src.setdefault(s, []).append(h)
        for s, hits in by_src.items():
            arr[s] = shapely.difference(arr[s], shapely.union_all(pieces[hits]))
    parts: list[tuple[int, Polygon]] = []
    for i, g in enumerate(arr):
        if g is None or g.is_empty:
            continue
        for p in _polygons(_open(g)):
            if p.area >= min_area_m2:
                parts.append((i, p))
    # disjoint: larger first keeps the shared area; ties broken by source order
    parts.sort(key=lambda ip: (-round(ip[1].area, 6), ip[0]))
    tree = shapely.STRtree([p for _, p in parts])
    out: list[tuple[int, Polygon]] = []
    accepted = np.zeros(len(parts), dtype=bool)
    for k, (i, p) in enumerate(parts):
        near = [j for j in tree.query(p, predicate="intersects").tolist() if accepted[j] and j != k]
        if near:
            p2 = _open(shapely.difference(p, shapely.union_all([parts[j][1] for j in near])))
            pieces_k = [q for q in _polygons(p2) if q.area >= min_area_m2]
            if not pieces_k:
                continue
            p = max(pieces_k, key=lambda q: q.area)  # a building cut in two keeps its larger part
            parts[k] = (i, p)
        accepted[k] = True
        out.append((i, shapely.normalize(p)))
    out.sort(key=lambda ip: (ip[0], round(ip[1].centroid.x, 3), round(ip[1].centroid.y, 3)))
    return out


# ---------------------------------------------------------------------- all together
def buildings_from_extract(extract: Path, net_file: Path, geom: NetworkGeometry, cfg: BuildingsConfig,
                           rng: np.random.Generator) -> tuple[list[Polygon], np.ndarray, dict[str, int]]:
    """Footprints (network frame), heights [m] and the count of each height source."""
    lonlat, tags, broken = read_buildings(extract)
    project = _projector(net_file)
    shapes = list(shapely.transform(np.asarray(lonlat, dtype=object), project)) if lonlat else []
    kept = clean_footprints(shapes, geom, cfg.min_area_m2)
    counts = {"height": 0, "levels": 0, "default": 0, **broken, "dropped": 0}
    sources = [building_height(tags[i], cfg.storey_m) for i, _ in kept]
    n_default = sum(1 for h, _ in sources if h is None)
    drawn = iter(draw_heights(n_default, cfg, rng).tolist())
    heights = np.empty(len(kept), dtype=np.float64)
    for k, (h, source) in enumerate(sources):
        heights[k] = h if h is not None else next(drawn)
        counts[source] += 1
    counts["dropped"] = len(shapes) - len({i for i, _ in kept})
    footprints = [p for _, p in kept]
    if not footprints:
        log.warning("%s: no buildings survive in the extract (%d read); the city has line of sight everywhere",
                    extract.name, len(shapes))
    log.debug("OSM buildings: %d footprints from %d areas; heights %s", len(footprints), len(shapes), counts)
    return footprints, heights, counts


# ---------------------------------------------------------------------- the bundle's hook
def osm_buildings(src_path: Path, net_file: Path, geom: NetworkGeometry, cfg: BuildingsConfig,
                  rng: np.random.Generator) -> tuple[list[Polygon], np.ndarray, dict[str, int]]:
    """Footprints, heights [m] and height-source counts from the extract that made ``net_file``.

    Uses the sanitised extract :func:`twin.osm.network.osm_network` left beside ``net_file``; without one (a network
    made elsewhere) the whole input is sanitised again and its buildings clipped to the network.
    """
    extract = Path(net_file).parent / EXTRACT_NAME
    if extract.is_file():
        return buildings_from_extract(extract, Path(net_file), geom, cfg, rng)
    with temp_dir("twin-osm") as tmp:
        path = Path(tmp) / EXTRACT_NAME
        write_extract(check_input(src_path), path, None)
        return buildings_from_extract(path, Path(net_file), geom, cfg, rng)
