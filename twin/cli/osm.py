"""twin import-osm FILE.osm|FILE.osm.pbf --name NAME [--bbox W,S,E,N] [--duration-s S] [--force] [--cache-dir DIR]."""

from __future__ import annotations

import argparse
import math
import time
from typing import Any

from twin.cli.args import field_range
from twin.cli.common import emit_json, stage_progress
from twin.config import DemandConfig
from twin.errors import TwinError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("import-osm", help="import an OpenStreetMap extract as a user scenario and build it")
    p.add_argument("file", help="an .osm, .osm.gz, .osm.bz2 or .osm.pbf extract")
    p.add_argument("--name", required=True, help="the scenario's name (then 'twin info NAME')")
    p.add_argument("--bbox", default=None, metavar="W,S,E,N",
                   help="crop to this box in degrees: west,south,east,north (ways touching it are kept whole)")
    p.add_argument("--duration-s", type=field_range(DemandConfig, "duration_s", "a duration in seconds"), default=None,
                   help="recorded traffic duration [s] (default: the default scenario's demand.duration_s, 1800)")
    p.add_argument("--force", action="store_true", help="replace a user scenario of the same name")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    p.add_argument("--cache-dir", default=None, help="bundle cache (default $TWIN_CACHE_DIR or ~/.cache/twin)")
    p.set_defaults(func=cmd_import_osm)


def parse_bbox(text: str | None) -> list[float] | None:
    """'W,S,E,N' -> [W, S, E, N] (degrees); TwinError naming the fix when malformed."""
    if text is None:
        return None
    parts = [t.strip() for t in text.split(",")]
    try:
        vals = [float(t) for t in parts]
    except ValueError:
        vals = []
    if len(vals) != 4 or not all(math.isfinite(v) for v in vals):
        raise TwinError(f"--bbox {text!r} is not allowed; give four numbers west,south,east,north in degrees, "
                        "e.g. --bbox 13.38,52.51,13.41,52.53")
    return vals


def cmd_import_osm(args: argparse.Namespace) -> int:
    from twin.osm.importer import import_osm

    bbox = parse_bbox(args.bbox)
    overrides = {"demand": {"duration_s": args.duration_s}} if args.duration_s is not None else None
    t0 = time.perf_counter()
    with stage_progress(f"importing {args.name}", quiet=args.json) as say:
        res = import_osm(args.file, args.name, bbox=bbox, cache=args.cache_dir, force=args.force, overrides=overrides,
                         progress=say)
    dt = time.perf_counter() - t0
    m = res.manifest
    out: dict[str, Any] = {
        "name": res.config.name, "scenario": str(res.scenario_file), "bundle": str(res.bundle),
        "built_now": res.built_now, "seconds": round(dt, 2), "height_sources": m.get("height_sources", {}),
        "users": {"urllc": res.config.users.urllc, "embb": res.config.users.embb},
        "shortfall_max": m.get("shortfall_max", {}),
    }
    if args.json:
        emit_json(out)
        return 0
    hs = out["height_sources"]
    n = hs.get("height", 0) + hs.get("levels", 0) + hs.get("default", 0)
    state = f"built in {dt:.1f} s" if res.built_now else "up to date"
    print(f"{res.config.name}: {state} -> {res.bundle}")
    print(f"scenario file: {res.scenario_file}")
    print(f"buildings: {n} (height tag {hs.get('height', 0)}, levels {hs.get('levels', 0)}, "
          f"default {hs.get('default', 0)}); broken multipolygons skipped: {hs.get('broken_multipolygons', 0)}")
    short = out["shortfall_max"]
    if short and (short.get("urllc", 0) or short.get("embb", 0)):
        print(f"note: up to {short.get('urllc', 0)} URLLC / {short.get('embb', 0)} eMBB slots stay empty at "
              f"times; lower [users] in {res.scenario_file} if that matters")
    return 0
