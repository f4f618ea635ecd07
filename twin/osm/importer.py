"""Importing an OpenStreetMap extract as a user scenario: what ``twin import-osm`` runs.

``import_osm`` checks the file, copies it into the user scenario folder, builds the bundle (the
network and buildings through :mod:`twin.osm.network` and :mod:`twin.osm.buildings`), and only
then writes the scenario file.
Demand and user counts scale with the extract's size (:func:`scale_to_extent`).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from twin.atomic import copy_atomic, remove_stale_temporaries, temp_dir, write_bytes
from twin.config import NAME_RE, NAME_RULE, DemandConfig, ScenarioConfig, _sha256_file, from_dict
from twin.errors import TwinError
from twin.osm.extract import EXTRACT_NAME, OsmInput, check_input, write_extract
from twin.scenario import Progress, build_bundle, bundled_scenario_dir, read_manifest, user_scenario_dir
from twin.tomlfile import dumps, read_toml

MAX_EXTENT_M = 25_000.0  # the largest side of an imported area [m]; a city district, not a country

PAPER_SIDE_M = 1500.0  # the default scenario's side (manhattan); users scale with the extract's side
PAPER_USERS = (30, 200)  # URLLC, eMBB on that side
MIN_USERS = (2, 5)
OSM_BUILDING_DEFAULTS = {"source": "osm", "storey_m": 3.0, "min_area_m2": 20.0, "height_min_m": 6.0,
                         "height_max_m": 30.0, "height_distribution": "lognormal"}


# ---------------------------------------------------------------------- import
@dataclass(frozen=True)
class ImportResult:
    """What ``import_osm`` made."""

    scenario_file: Path
    bundle: Path
    built_now: bool
    config: ScenarioConfig
    manifest: dict[str, Any]


def extent_m(bbox: list[float]) -> tuple[float, float]:
    """Approximate (width, height) [m] of a [W, S, E, N] box in degrees."""
    w, s, e, n = bbox
    lat = math.radians((s + n) / 2)
    return (e - w) * 111_320.0 * math.cos(lat), (n - s) * 110_574.0


def file_extent(src: OsmInput) -> list[float]:
    """[W, S, E, N] of an extract: its header's bounds, else the extent of its ways."""
    import osmium

    try:
        reader = osmium.io.Reader(osmium.io.File(str(src.path), src.format), osmium.osm.NOTHING)
        b = reader.header().box()
        reader.close()
        if b.valid():
            return [b.bottom_left.lon, b.bottom_left.lat, b.top_right.lon, b.top_right.lat]
    except (RuntimeError, osmium.InvalidLocationError):
        pass
    with temp_dir("twin-osm") as tmp:
        return write_extract(src, Path(tmp) / EXTRACT_NAME, None).extent


def scale_to_extent(width_m: float, height_m: float) -> tuple[dict[str, float], dict[str, int]]:
    """Demand and user targets for an extract, scaled from the default 1500 m square.

    With f = side / 1500 m (side = sqrt(width x height), at most 1): trips start 1/f times less
    often than the default scenario's (0.6 s pedestrians, 1.5 s vehicles) and are at least
    0.2 x side long (at most the default 300 m). Users present grow with the start rate times the
    trip time (~ side), so about f^2; the URLLC/eMBB targets (30 + 200) scale by f^2 too, so the
    served share of present users stays the default scenario's and the slots can fill.
    """
    side = math.sqrt(max(width_m, 1.0) * max(height_m, 1.0))
    f = min(1.0, side / PAPER_SIDE_M)
    d = DemandConfig()
    demand = {"pedestrian_period_s": round(d.pedestrian_period_s / f, 3), "vehicle_period_s": round(d.vehicle_period_s / f, 3),
              "min_trip_m": float(min(d.min_trip_m, round(0.2 * side)))}
    users = {"urllc": max(MIN_USERS[0], round(PAPER_USERS[0] * f * f)),
             "embb": max(MIN_USERS[1], round(PAPER_USERS[1] * f * f))}
    return demand, users


def scenario_data(name: str, osm_copy: Path, bbox: list[float] | None, extent: list[float]) -> dict[str, Any]:
    """The scenario written by ``import_osm`` (validated by twin.config before use)."""
    demand, users = scale_to_extent(*extent_m(extent))
    return {
        "name": name,
        "seed": 0,
        "network": {"source": "osm", "file": str(osm_copy), "bbox": list(bbox or [])},
        "buildings": dict(OSM_BUILDING_DEFAULTS),
        "demand": demand,
        "users": users,
    }


def _atomic_write(path: Path, text: str) -> None:
    write_bytes(path, text.encode("utf-8"))


def import_osm(file: str | Path, name: str, *, bbox: list[float] | None = None, cache: str | Path | None = None,
               force: bool = False, overrides: dict[str, dict[str, Any]] | None = None,
               progress: Progress | None = None) -> ImportResult:
    """Import an OSM extract as the user scenario ``name`` and build it.

    The input is checked first (nothing is copied for a hostile or non-OSM file), then copied
    into ``<user scenario dir>/osm/`` (so the scenario stays valid when the original moves),
    the bundle is built, and only then is ``<user scenario dir>/<name>.toml`` written, atomically.
    A failed build leaves no scenario file and removes the copy. ``overrides`` replaces keys of
    the written scenario's sections, e.g. ``{"demand": {"duration_s": 60.0}}``.
    """
    if not NAME_RE.match(name):
        raise TwinError(f"--name {name[:40]!r} is not a valid name; {NAME_RULE}")
    if (bundled_scenario_dir() / f"{name}.toml").is_file():
        raise TwinError(f"--name {name!r} is a bundled scenario; choose another name")
    folder = user_scenario_dir()
    toml_path = folder / f"{name}.toml"
    if toml_path.exists() and not force:
        raise TwinError(f"a user scenario {name!r} exists ({toml_path}); choose another --name or pass --force")
    src = check_input(file)
    box = list(bbox) if bbox else []
    from_dict({"network": {"source": "osm", "file": str(src.path), "bbox": box}}, origin="--bbox")  # validates
    extent = box or file_extent(src)
    size = extent_m(extent)
    if not box and max(size) > MAX_EXTENT_M:
        raise TwinError(f"{src.path}: the extract spans about {size[0] / 1000:.0f} km x {size[1] / 1000:.0f} km "
                        f"(at most {MAX_EXTENT_M / 1000:.0f} km a side; a node far away may have a wrong "
                        "coordinate); crop it with --bbox W,S,E,N")
    data_dir = folder / "osm"
    data_dir.mkdir(parents=True, exist_ok=True)
    for d in (folder, data_dir):  # what imports killed mid-copy left
        remove_stale_temporaries(d)
    suffix = {"pbf": ".osm.pbf", "osm": ".osm", "osm.gz": ".osm.gz", "osm.bz2": ".osm.bz2"}[src.format]
    copy = data_dir / f"{name}-{_sha256_file(src.path)[:12]}{suffix}"
    copied_now = not copy.is_file()
    if copied_now:
        copy_atomic(src.path, copy)
    data = scenario_data(name, copy.resolve(), box or None, extent)
    for sec, vals in (overrides or {}).items():
        data.setdefault(sec, {}).update(vals)
    try:
        cfg = from_dict(data, origin=name, source_dir=str(folder.resolve()))
        bundle, built = build_bundle(cfg, cache=cache, force=force, progress=progress)
    except TwinError as e:  # name the user's file, not the private copy
        _discard(copy, data_dir, copied_now)
        msg = str(e).replace(str(copy.resolve()), str(src.path)).replace(copy.name, src.path.name)
        raise TwinError(msg) from None
    except BaseException:
        _discard(copy, data_dir, copied_now)
        raise
    manifest = read_manifest(bundle, cfg)
    old = _previous_copy(toml_path)
    header = (f"Imported by 'twin import-osm' from {src.path.name}" + (f", cropped to {box}" if box else "")
              + f".\nOSM data (c) OpenStreetMap contributors, ODbL 1.0. Users scaled to the extract "
              f"(~{extent_m(extent)[0]:.0f} m x {extent_m(extent)[1]:.0f} m).")
    _atomic_write(toml_path, dumps(data, header))
    if old is not None and old != copy.resolve() and old.parent == data_dir.resolve():
        old.unlink(missing_ok=True)
    return ImportResult(toml_path, bundle, built, dataclasses.replace(cfg), manifest)


def _discard(copy: Path, data_dir: Path, copied_now: bool) -> None:
    """Remove the extract copy made for a failed import (and its folder when that is empty)."""
    if copied_now:
        copy.unlink(missing_ok=True)
        if data_dir.is_dir() and not any(data_dir.iterdir()):
            data_dir.rmdir()


def _previous_copy(toml_path: Path) -> Path | None:
    """The extract copy an existing scenario file points to (to tidy up after --force)."""
    if not toml_path.is_file():
        return None
    try:
        net = read_toml(toml_path).get("network", {})
        ref = net.get("file", "") if isinstance(net, dict) else ""
        return Path(ref).resolve() if isinstance(ref, str) and ref else None
    except (TwinError, OSError, ValueError):
        return None
