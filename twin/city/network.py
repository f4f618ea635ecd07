"""The road network: made by netgenerate or read from a .net.xml, and parsed into geometry."""

from __future__ import annotations

import gzip
import logging
import shutil
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import shapely
from shapely.geometry import LineString, Polygon

from twin.config import NetworkConfig, resolve_path
from twin.errors import TwinError
from twin.traffic.tools import run_tool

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


def generate_network(cfg: NetworkConfig, out: Path, seed: int, source_dir: str = "") -> Path:
    """Write ``out`` (a .net.xml) with netgenerate, or copy the configured file."""
    if cfg.source == "file":
        src = resolve_path(cfg.file, source_dir)
        if not src.is_file():
            raise TwinError(f"network.file: {src} does not exist; give the path to a .net.xml "
                            "(relative to the scenario file)")
        if src.suffix == ".gz":
            with gzip.open(src, "rb") as fin, open(out, "wb") as fout:
                shutil.copyfileobj(fin, fout)
        else:
            shutil.copyfile(src, out)
        return out
    if cfg.source == "osm":
        from twin.city.osm import osm_network

        return osm_network(cfg, resolve_path(cfg.file, source_dir), out)
    common = [
        f"--default.lanenumber={cfg.lanes}", f"--default.speed={cfg.speed_mps}",
        "--sidewalks.guess", "--sidewalks.guess.max-speed=1000", "--sidewalks.guess.min-speed=0",
        "--crossings.guess", "--no-turnarounds", f"--seed={seed}", "--output-file", str(out),
    ]
    if cfg.source == "grid":
        args = ["--grid", f"--grid.x-number={cfg.blocks_x + 1}", f"--grid.y-number={cfg.blocks_y + 1}",
                f"--grid.x-length={cfg.width_m / cfg.blocks_x}", f"--grid.y-length={cfg.height_m / cfg.blocks_y}"]
    elif cfg.source == "spider":
        radius = min(cfg.width_m, cfg.height_m) / 2 / cfg.spider_circles
        args = ["--spider", f"--spider.arm-number={cfg.spider_arms}",
                f"--spider.circle-number={cfg.spider_circles}", f"--spider.space-radius={radius}"]
    else:  # random
        args = ["--rand", f"--rand.iterations={cfg.random_iterations}",
                f"--rand.max-distance={max(cfg.width_m, cfg.height_m) / 6}",
                f"--rand.min-distance={max(cfg.width_m, cfg.height_m) / 20}", "--rand.grid"]
    run_tool("netgenerate", args + common)
    return out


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
