"""The SUMO network of an OpenStreetMap extract (netconvert).

``twin.city.netgen.generate_network`` calls ``osm_network`` when a scenario says
``network.source = "osm"``. It goes through the sanitised extract of :mod:`twin.osm.extract`,
written once beside the network in the bundle (``osm.extract.osm``) and read again for the
buildings (:func:`twin.osm.buildings.osm_buildings`).
"""

from __future__ import annotations

import logging
import xml.etree.ElementTree as ET
from pathlib import Path

from twin.config import NetworkConfig
from twin.errors import TwinError
from twin.osm.extract import EXTRACT_NAME, check_input, write_extract
from twin.sumo_tools import run_tool, sumo_home

log = logging.getLogger(__name__)


# netconvert: OSM's road types with their pedestrian variants, pedestrian infrastructure (the
# extract's own sidewalk/crossing tags, then guessed ones), only edges cars or pedestrians may
# use, the largest connected part (so random trips route), joined junctions and guessed lights.
NETCONVERT_OPTIONS = (
    "--proj.utm",
    "--osm.sidewalks", "--osm.crossings",
    "--sidewalks.guess", "--sidewalks.guess.min-speed=0", "--crossings.guess",
    "--keep-edges.by-vclass=passenger,pedestrian", "--remove-edges.isolated", "--keep-edges.components=1",
    "--geometry.remove", "--roundabouts.guess", "--ramps.guess",
    "--junctions.join", "--tls.guess-signals", "--tls.discard-simple", "--tls.join",
    "--ignore-errors.edge-type", "--output.street-names", "--output.original-names",
)



# ---------------------------------------------------------------------- network
def osm_network(cfg: NetworkConfig, src_path: Path, out: Path) -> Path:
    """Write the SUMO network ``out`` from an OSM extract (cropped to ``cfg.bbox``); returns ``out``.

    Raises TwinError for hostile or unreadable input, an empty box, and a network without
    walkable lanes. Leaves the sanitised extract beside ``out`` for ``osm_buildings``.
    """
    src = check_input(src_path)
    extract = out.parent / EXTRACT_NAME
    write_extract(src, extract, list(cfg.bbox) or None)
    typemap = sumo_home() / "data" / "typemap"
    types = f"{typemap / 'osmNetconvert.typ.xml'},{typemap / 'osmNetconvertPedestrians.typ.xml'}"
    try:
        run_tool("netconvert", ["--osm-files", str(extract), "--type-files", types, *NETCONVERT_OPTIONS,
                                "--log", str(out.parent / "netconvert.log"), "--output-file", str(out)])
    except TwinError as e:
        if not out.is_file() or "no edges" in str(e).lower() or "no nodes" in str(e).lower():
            raise _no_walkable(src.path) from None
        raise
    if not out.is_file() or walkable_lanes(out) == 0:
        raise _no_walkable(src.path)
    return out


def _no_walkable(path: Path) -> TwinError:
    return TwinError(f"{path}: no walkable ways: netconvert finds no street or path that pedestrians may use "
                     "(highway=residential, footway, ...) in the extract; import an area with city streets")


def walkable_lanes(net_file: Path) -> int:
    """How many lanes of a SUMO network pedestrians may use (sidewalks, shared lanes, crossings)."""
    n = 0
    func = "normal"
    for event, el in ET.iterparse(net_file, events=("start", "end")):
        if event == "start" and el.tag == "edge":
            func = el.get("function", "normal")
        elif event == "end" and el.tag == "lane":
            if func != "internal":
                allow, disallow = (el.get("allow") or "").split(), (el.get("disallow") or "").split()
                if func in ("crossing", "walkingarea") or "pedestrian" in allow or "all" in allow or (
                        not allow and "pedestrian" not in disallow and "all" not in disallow):
                    n += 1
            el.clear()
        elif event == "end" and el.tag in ("edge", "junction", "connection"):
            el.clear()
    return n
