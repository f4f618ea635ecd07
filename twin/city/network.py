"""The road network's geometry: lanes, junction shapes and street areas, parsed from a SUMO .net.xml.

Making the network (netgenerate, a copied file, an OSM extract) is :mod:`twin.city.netgen`.
"""

from __future__ import annotations

import logging
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import shapely
from shapely.geometry import LineString, Polygon

from twin.errors import TwinError

log = logging.getLogger(__name__)

DEFAULT_LANE_WIDTH_M = 3.2  # SUMO's default lane width


@dataclass(frozen=True)
class Lane:
    """One lane's centre line. kind: road | sidewalk | crossing | walkingarea."""

    id: str
    kind: str
    shape: np.ndarray  # (k, 2) float64 [m]
    width_m: float


@dataclass(frozen=True)
class NetworkGeometry:
    """What the city needs from a SUMO network."""

    bounds: tuple[float, float, float, float]  # convBoundary (xmin, ymin, xmax, ymax) [m]
    lanes: list[Lane]
    junctions: list[Polygon]
    walkable: shapely.Geometry  # sidewalks, crossings, walking areas
    drivable: shapely.Geometry  # car lanes and junctions

    @property
    def has_pedestrian_lanes(self) -> bool:
        return any(lane.kind == "sidewalk" for lane in self.lanes)

    @property
    def streets(self) -> shapely.Geometry:
        """Everything users may stand on: no building may touch it."""
        return shapely.union(self.walkable, self.drivable)


def _shape(text: str) -> np.ndarray:
    pts = [tuple(map(float, p.split(",")[:2])) for p in text.split()]
    return np.asarray(pts, dtype=np.float64).reshape(-1, 2)


def parse_network(path: Path) -> NetworkGeometry:
    """Read lanes, junction shapes and the boundary from a SUMO .net.xml."""
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as e:
        raise TwinError(f"{path}: not a readable SUMO network ({e}); regenerate it with netconvert") from None
    if root.tag != "net":
        raise TwinError(f"{path}: not a SUMO network (root <{root.tag}>); give a .net.xml")
    loc = root.find("location")
    if loc is None:
        raise TwinError(f"{path}: SUMO network without <location>; regenerate it with netconvert")
    bounds = tuple(float(v) for v in loc.get("convBoundary", "0,0,0,0").split(","))
    lanes: list[Lane] = []
    for edge in root.iter("edge"):
        func = edge.get("function", "normal")
        if func == "internal":
            continue
        for ln in edge.iter("lane"):
            shape = _shape(ln.get("shape", ""))
            if len(shape) < 2:
                continue
            allow = (ln.get("allow") or "").split()
            if func in ("crossing", "walkingarea"):
                kind = func
            elif allow == ["pedestrian"]:
                kind = "sidewalk"
            else:
                kind = "road"
            lanes.append(Lane(ln.get("id", ""), kind, shape, float(ln.get("width", DEFAULT_LANE_WIDTH_M))))
    junctions = []
    for j in root.iter("junction"):
        if j.get("type") == "internal" or not j.get("shape"):
            continue
        s = _shape(j.get("shape"))
        if len(s) >= 3:
            poly = Polygon(s).buffer(0)
            if not poly.is_empty:
                junctions.append(poly)
    if not lanes:
        raise TwinError(f"{path}: the network has no lanes; give a network with streets")

    def area(kinds: tuple[str, ...]) -> shapely.Geometry:
        geoms = []
        for lane in lanes:
            if lane.kind not in kinds:
                continue
            if lane.kind == "walkingarea" and len(lane.shape) >= 3:
                geoms.append(Polygon(lane.shape).buffer(0))
            else:
                geoms.append(LineString(lane.shape).buffer(lane.width_m / 2, cap_style="flat"))
        return shapely.union_all(geoms) if geoms else Polygon()

    walkable = area(("sidewalk", "crossing", "walkingarea"))
    drivable = shapely.union(area(("road",)), shapely.union_all(junctions) if junctions else Polygon())
    return NetworkGeometry(bounds, lanes, junctions, walkable, drivable)  # type: ignore[arg-type]
