"""A sanitised OpenStreetMap extract: hostile input refused, cropped to a box, written as plain OSM XML.

netconvert reads OSM XML only and trusts what it reads, so every import goes through here first:

1. ``check_input`` looks at the file *before any XML parser runs*: its size against the caps
   (``MAX_PBF_BYTES``; ``MAX_XML_BYTES`` of XML, counted *decompressed* for .osm.gz/.osm.bz2 by a
   streaming pass, so a compression bomb stops at the cap), and its head: a PBF blob header
   ``OSMHeader``, or XML whose first element is ``<osm``. A ``<!DOCTYPE`` or ``<!ENTITY``
   declaration (entity expansion, "billion laughs", external entities) is refused outright; OSM
   files never carry one.
2. ``write_extract`` reads the file once with pyosmium (node locations in its C++ cache, ways and
   relations in Python), refuses a way of more than ``MAX_WAY_NODES`` nodes and a relation of more
   than ``MAX_RELATION_MEMBERS`` members; keeps the ways that touch the box (all of their nodes,
   also those outside) and the relations with a kept member (multipolygons with all their member
   ways, so that their rings stay closed); and writes them, with the nodes they reference, as OSM
   XML through osmium's BackReferenceWriter (a second pass, in C++).

Memory is bounded by the size caps: the node cache grows with the file (about 16 bytes a node),
the kept ids live in osmium's compact id sets, and no object is held in Python beyond the one
being read.
"""

from __future__ import annotations

import bz2
import gzip
import logging
import math
import os
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from twin.errors import TwinError

log = logging.getLogger(__name__)

EXTRACT_NAME = "osm.extract.osm"  # the sanitised extract's name, beside the network in a bundle
MAX_PBF_BYTES = 256 * 1024**2  # a large city region as .osm.pbf (~30 M nodes); crop bigger ones first
MAX_XML_BYTES = 2 * 1024**3  # OSM XML (decompressed), about the same number of nodes
MAX_WAY_NODES = 100_000  # OSM's own API caps a way at 2000 nodes
MAX_RELATION_MEMBERS = 50_000  # OSM's API caps a relation at 32000 members
MAX_WAYS = 2_000_000  # ways kept in the box (streets and buildings); Berlin as a whole has about 1.5 M
HEAD_BYTES = 64 * 1024  # how much of the (decompressed) head is scanned before any parser runs

_FORMATS = {"pbf": "pbf", "xml": "osm", "xml.gz": "osm.gz", "xml.bz2": "osm.bz2"}


@dataclass(frozen=True)
class OsmInput:
    """A checked input file and the osmium format string to read it with."""

    path: Path
    format: str  # "pbf" | "osm" | "osm.gz" | "osm.bz2"
    size_bytes: int


@dataclass
class ExtractStats:
    """What ``write_extract`` kept, and the extent of the input it saw (degrees)."""

    ways_read: int = 0
    ways_kept: int = 0
    relations_kept: int = 0
    extent: list[float] = field(default_factory=lambda: [math.inf, math.inf, -math.inf, -math.inf])  # W, S, E, N

    def extent_text(self) -> str:
        w, s, e, n = self.extent
        return "nothing" if w > e else f"[{w:.5f}, {s:.5f}, {e:.5f}, {n:.5f}]"


_SKIP = re.compile(rb"\s+|<\?.*?\?>|<!--.*?-->", re.S)


def _head(path: Path, kind: str) -> bytes:
    """The first HEAD_BYTES of the file's content (decompressed for .gz/.bz2)."""
    opener = {"gz": gzip.open, "bz2": bz2.open}.get(kind, open)
    try:
        with opener(path, "rb") as f:
            return f.read(HEAD_BYTES)
    except (OSError, EOFError, ValueError) as e:
        raise TwinError(f"{path}: cannot read it as an OSM file ({e}); give an .osm or .osm.pbf extract") from None


def _xml_root_ok(path: Path, head: bytes) -> bool:
    """True when the head is XML whose first element is <osm>; refuses any DTD declaration."""
    if re.search(rb"<!(DOCTYPE|ENTITY)", head, re.I):
        raise TwinError(f"{path}: refused: the file declares a DOCTYPE/ENTITY (XML entity expansion, e.g. a "
                        "'billion laughs' document); OSM files never do, so export the extract again")
    pos = 3 if head.startswith(b"\xef\xbb\xbf") else 0
    while True:
        m = _SKIP.match(head, pos)
        if not m or m.end() == pos:
            break
        pos = m.end()
    return re.match(rb"<osm[\s>/]", head[pos:pos + 5] + b" ") is not None


def check_input(path: str | Path) -> OsmInput:
    """Check an OSM file before anything parses it: exists, size cap, format from its first bytes."""
    p = Path(path)
    if not p.is_file():
        raise TwinError(f"{p}: no such file; give the path to an .osm or .osm.pbf extract")
    size = p.stat().st_size
    if size == 0:
        raise TwinError(f"{p}: the file is empty; give an .osm or .osm.pbf extract")
    with open(p, "rb") as f:
        raw = f.read(64)
    if raw[4:5] == b"\x0a" and raw[6:15] == b"OSMHeader":
        _check_size(p, size, MAX_PBF_BYTES)
        return OsmInput(p, "pbf", size)
    kind = "gz" if raw[:2] == b"\x1f\x8b" else "bz2" if raw[:3] == b"BZh" else "xml"
    if not _xml_root_ok(p, _head(p, kind)):
        raise TwinError(f"{p}: not an OSM file (neither OSM XML with an <osm> root nor .osm.pbf); "
                        "export the area from openstreetmap.org or a Geofabrik extract")
    _check_size(p, size if kind == "xml" else _decompressed_size(p, kind, MAX_XML_BYTES), MAX_XML_BYTES)
    return OsmInput(p, _FORMATS["xml" if kind == "xml" else f"xml.{kind}"], size)


def _check_size(p: Path, size: int, cap: int) -> None:
    if size > cap:
        raise TwinError(f"{p}: {size / 1024**2:.0f} MiB of OSM data is over the {cap // 1024**2} MiB import cap; "
                        "cut a smaller region first (e.g. 'osmium extract -b W,S,E,N')")


def _decompressed_size(p: Path, kind: str, cap: int) -> int:
    """Bytes of decompressed content, counted by streaming and stopping just past ``cap``."""
    opener = gzip.open if kind == "gz" else bz2.open
    total = 0
    try:
        with opener(p, "rb") as f:
            while total <= cap:
                chunk = f.read(1 << 20)
                if not chunk:
                    break
                total += len(chunk)
    except (OSError, EOFError, ValueError) as e:
        raise TwinError(f"{p}: damaged compressed file ({e}); download the extract again") from None
    return total


_UNDEFINED = 2**31 - 1  # osmium's coordinate of a node the file does not hold (a cut extract)


def _read_errors() -> tuple[type[BaseException], ...]:
    """What osmium raises on a file it cannot read (an invalid coordinate is its own class)."""
    import osmium

    return (RuntimeError, ValueError, OSError, osmium.InvalidLocationError)


def _osmium_error(src: OsmInput, e: Exception) -> TwinError:
    msg = str(e).splitlines()[0][:200] if str(e) else type(e).__name__
    if "coordinate" in msg or "location" in msg.lower():
        return TwinError(f"{src.path}: a node has invalid coordinates ({msg}); latitudes lie in -90..90 and "
                         "longitudes in -180..180: fix that node or export the extract again")
    return TwinError(f"{src.path}: not a readable OSM file ({msg}); export the extract again")


def write_extract(src: OsmInput, out: Path, bbox: list[float] | None = None) -> ExtractStats:
    """Write the (cropped) extract of ``src`` to ``out`` as OSM XML; returns what was kept.

    ``bbox`` is [west, south, east, north] in degrees; empty or None keeps every way. Raises
    TwinError for oversized objects, an unreadable file, or when no way is kept. ``out`` is written
    beside itself under a temporary name and renamed into place only when complete.
    """
    import osmium
    from osmium.osm import NODE, RELATION, WAY

    box = list(bbox) if bbox else None
    stats = ExtractStats()
    kept_ways = osmium.index.IdSet()
    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp")
    tmp.unlink(missing_ok=True)
    ext = stats.extent

    def inside(lon: float, lat: float) -> bool:  # for node members of relations
        return box is None or (box[0] <= lon <= box[2] and box[1] <= lat <= box[3])

    try:
        fp = (osmium.FileProcessor(osmium.io.File(str(src.path), src.format), NODE | WAY | RELATION)
              .with_locations().with_filter(osmium.filter.EntityFilter(WAY | RELATION)))
        writer = osmium.BackReferenceWriter(osmium.io.File(str(tmp), "osm"), osmium.io.File(str(src.path), src.format),
                                            overwrite=True, remove_tags=False)
        done = False
        try:
            for obj in fp:
                if obj.is_way():
                    stats.ways_read += 1
                    nodes = obj.nodes
                    if len(nodes) > MAX_WAY_NODES:
                        raise TwinError(f"{src.path}: refused: way {obj.id} has {len(nodes)} nodes (cap "
                                        f"{MAX_WAY_NODES}); this is not real map data, export the extract again")
                    hit = box is None
                    pts = []
                    for n in nodes:
                        loc = n.location
                        if loc.valid():
                            pts.append((loc.lon, loc.lat))
                        elif loc.x != _UNDEFINED and loc.y != _UNDEFINED:  # present in the file, off the globe
                            raise TwinError(f"{src.path}: node {n.ref} of way {obj.id} lies at lat "
                                            f"{loc.lat_without_check():.7g}, lon {loc.lon_without_check():.7g}; "
                                            "latitudes lie in -90..90 and longitudes in -180..180: fix that node "
                                            "or export the extract again")
                    if pts:
                        lons, lats = [q[0] for q in pts], [q[1] for q in pts]
                        wb = (min(lons), min(lats), max(lons), max(lats))
                        ext[:] = [min(ext[0], wb[0]), min(ext[1], wb[1]), max(ext[2], wb[2]), max(ext[3], wb[3])]
                        if not hit:
                            hit = _way_touches(pts, wb, box or [])
                    if hit:
                        kept_ways.set(obj.id)
                        stats.ways_kept += 1
                        if stats.ways_kept > MAX_WAYS:
                            raise TwinError(f"{src.path}: more than {MAX_WAYS} ways in the area (a city holds fewer); "
                                            "crop it with --bbox W,S,E,N")
                        writer.add_way(obj)
                elif obj.is_relation():
                    members = obj.members
                    if len(members) > MAX_RELATION_MEMBERS:
                        raise TwinError(f"{src.path}: refused: relation {obj.id} has {len(members)} members (cap "
                                        f"{MAX_RELATION_MEMBERS}); crop the area or export the extract again")
                    if _relation_touches(members, kept_ways, fp, inside):
                        stats.relations_kept += 1
                        writer.add_relation(obj)  # its member ways and their nodes come back at close()
            done = True
        finally:
            try:  # completes the back references (a second pass); on failure the output is discarded
                writer.close()
            except _read_errors():
                if done:
                    raise
    except TwinError:
        tmp.unlink(missing_ok=True)
        raise
    except _read_errors() as e:
        tmp.unlink(missing_ok=True)
        raise _osmium_error(src, e) from None
    if stats.ways_kept == 0:
        tmp.unlink(missing_ok=True)
        if box is not None and stats.ways_read:
            raise TwinError(f"--bbox {box} holds no ways of {src.path.name}, which covers {stats.extent_text()} "
                            "(W, S, E, N); give a box inside that extent")
        raise TwinError(f"{src.path}: the file holds no ways (streets or buildings); give an extract of a city area")
    os.replace(tmp, out)
    log.debug("extract %s: %d of %d ways, %d relations", out, stats.ways_kept, stats.ways_read, stats.relations_kept)
    return stats


def _way_touches(pts: list[tuple[float, float]], wb: tuple[float, float, float, float], box: list[float]) -> bool:
    """True when a node lies in the box or a segment crosses it (nodes of long ways can be far apart)."""
    w, s, e, n = box
    if wb[2] < w or wb[0] > e or wb[3] < s or wb[1] > n:
        return False
    if any(w <= x <= e and s <= y <= n for x, y in pts):
        return True
    return any(_segment_hits(pts[i], pts[i + 1], box) for i in range(len(pts) - 1))


def _segment_hits(a: tuple[float, float], b: tuple[float, float], box: list[float]) -> bool:
    """Liang-Barsky: does the segment a-b meet the box [W, S, E, N]?"""
    t0, t1 = 0.0, 1.0
    dx, dy = b[0] - a[0], b[1] - a[1]
    for p, q in ((-dx, a[0] - box[0]), (dx, box[2] - a[0]), (-dy, a[1] - box[1]), (dy, box[3] - a[1])):
        if p == 0:
            if q < 0:
                return False
        else:
            t = q / p
            if p < 0:
                t0 = max(t0, t)
            else:
                t1 = min(t1, t)
            if t0 > t1:
                return False
    return True


def _relation_touches(members: Any, kept_ways: Any, fp: Any, inside: Callable[[float, float], bool]) -> bool:
    """True when a relation has a kept way member or a node member inside the box."""
    storage = fp.node_location_storage
    for m in members:
        if m.type == "w" and m.ref in kept_ways:
            return True
        if m.type == "n":
            try:
                loc = storage.get(m.ref)
            except KeyError:
                continue
            if loc.valid() and inside(loc.lon, loc.lat):
                return True
    return False
