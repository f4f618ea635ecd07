"""Scenarios: find a scenario file, build its bundle once (cached by the config hash), load it."""

from __future__ import annotations

import copy
import dataclasses
import errno
import fcntl
import json
import logging
import os
import shutil
import time
import zipfile
import zlib
from collections.abc import Callable
from functools import cached_property
from pathlib import Path
from typing import Any, Literal, overload

import numpy as np

from twin.atomic import alive, folder_bytes, full_disk, is_full, nearly_full
from twin.city.buildings import make_buildings
from twin.city.model import City
from twin.city.netgen import generate_network
from twin.city.network import parse_network
from twin.config import NAME_RULE, ScenarioConfig, check_name, load_config, resolve_path, to_dict
from twin.errors import TwinError, shown
from twin.osm.buildings import osm_buildings
from twin.radio.embree import EmbreeLos
from twin.radio.engines import make_los
from twin.radio.los import LosEngine
from twin.radio.shadows import ShadowLos
from twin.sumo_tools import sumo_version
from twin.traffic.demand import demand_files, make_demand
from twin.traffic.simulate import record_traffic
from twin.traffic.store import STORE_FORMAT, TrajectoryStore
from twin.version import __version__

log = logging.getLogger(__name__)

Progress = Callable[[str, float], None]  # (stage, fraction done)
BUNDLE_FILES = ("manifest.json", "net.net.xml", "buildings.npz", "streets.npz", "city.ply", "traffic.npz")
# what reading a truncated, bit-flipped or foreign bundle file can raise
DAMAGED = (OSError, ValueError, KeyError, IndexError, TypeError, EOFError, zipfile.BadZipFile, zlib.error)


# ---------------------------------------------------------------------- locations
def bundled_scenario_dir() -> Path:
    """The scenarios shipped with twin (inside the wheel, or the repository's scenarios/)."""
    here = Path(__file__).resolve().parent
    for cand in (here / "_bundled" / "scenarios", here.parent / "scenarios"):
        if cand.is_dir():
            return cand
    return here / "_bundled" / "scenarios"


def user_scenario_dir() -> Path:
    """Where imported scenarios go: $TWIN_SCENARIO_DIR, else ~/.local/share/twin/scenarios."""
    env = os.environ.get("TWIN_SCENARIO_DIR")
    base = Path(env) if env else Path(os.environ.get("XDG_DATA_HOME", Path.home() / ".local" / "share")) / "twin" / "scenarios"
    return absolute(base)


def cache_dir(override: str | Path | None = None) -> Path:
    """Bundle cache: the argument, else $TWIN_CACHE_DIR, else ~/.cache/twin; always absolute."""
    if override:
        return absolute(override)
    env = os.environ.get("TWIN_CACHE_DIR")
    if env:
        return absolute(env)
    return absolute(Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "twin")


def absolute(path: str | Path) -> Path:
    """A folder as a user typed it (relative, with '~', spaces or any script), made absolute once here:
    SUMO's tools run in other working directories and must get paths that do not depend on it."""
    return Path(os.path.abspath(os.path.expanduser(str(path))))


def list_scenarios() -> dict[str, Path]:
    """Scenario name -> file, user scenarios shadowing bundled ones of the same name."""
    out: dict[str, Path] = {}
    for d in (bundled_scenario_dir(), user_scenario_dir()):
        if d.is_dir():
            for p in sorted(d.glob("*.toml")):
                out[p.stem] = p
    return out


def resolve(name_or_path: str | Path) -> Path:
    """A scenario name (bundled or user) or a path to a .toml file."""
    s = str(name_or_path)
    p = Path(s)
    if s.endswith(".toml") or os.sep in s or _is_file(p):
        if not _is_file(p):
            raise TwinError(f"{p}: no such scenario file; check the path or run 'twin scenarios'")
        return p
    known = list_scenarios()
    if s not in known:
        names = ", ".join(known) or "none"
        raise TwinError(f"unknown scenario {shown(s)}; known: {names} (or give a path to a .toml)")
    return known[s]


def _is_file(p: Path) -> bool:
    try:
        return p.is_file()
    except OSError:  # a name too long for the file system, say: no such file
        return False


# ---------------------------------------------------------------------- building
def bundle_path(cfg: ScenarioConfig, cache: str | Path | None = None) -> Path:
    """``<cache>/<name>-<hash>-s<store format>``; TwinError when the name would place it anywhere else.

    The store format is part of the key: a twin with a new trajectory layout builds its own
    bundle beside the old ones and never reads them."""
    root = cache_dir(cache)
    check_name(cfg.name, "scenario name")
    path = root / f"{cfg.name}-{cfg.build_hash()}-s{STORE_FORMAT}"
    if path.parent != root or path.name in (".", "..") or os.sep in path.name:
        raise TwinError(f"scenario name {cfg.name!r} would place its bundle outside {root}; {NAME_RULE}")
    return path


def _make_cache(root: Path) -> None:
    try:
        root.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise TwinError(f"cannot create the bundle cache {root} ({e.strerror}); pass a writable --cache-dir "
                        "or set TWIN_CACHE_DIR") from None
    if not root.is_dir() or not os.access(root, os.W_OK | os.X_OK):
        raise TwinError(f"the bundle cache {root} is not a writable folder; pass a writable --cache-dir "
                        "or set TWIN_CACHE_DIR")


def build_bundle(cfg: ScenarioConfig, *, cache: str | Path | None = None, force: bool = False,
                 progress: Progress | None = None) -> tuple[Path, bool]:
    """Build the bundle unless an identical one exists. Returns (folder, built_now).

    The bundle is written into a temporary folder beside its final place and renamed into place
    only when complete: a failed or killed build never leaves a half-written bundle, and any
    previous bundle stays intact.
    """
    final = bundle_path(cfg, cache)
    if final.parent.is_dir():
        remove_stale(final)
    if (final / "manifest.json").is_file() and not force:
        return final, False
    _make_cache(final.parent)
    tmp = final.parent / f".tmp-{final.name}-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        tmp.mkdir()
        held = _hold(tmp)
    except OSError as e:
        raise TwinError(f"cannot write into the bundle cache {final.parent} ({e.strerror}); pass a writable "
                        "--cache-dir or set TWIN_CACHE_DIR") from None
    try:
        return _build_into(cfg, final, tmp, progress)
    finally:
        os.close(held)


def _hold(folder: Path) -> int:
    """An open descriptor of ``folder`` holding an exclusive ``flock`` on it: the mark of a live build,
    which the kernel drops when the building process ends, however it ends."""
    fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as e:  # a file system without flock: no mark, and remove_stale leaves such folders alone
        if e.errno in (errno.EWOULDBLOCK, errno.EAGAIN):
            os.close(fd)
            raise
        log.debug("%s: no flock here (%s)", folder, e.strerror)
    return fd


def remove_stale(final: Path) -> list[Path]:
    """Remove what dead builds of the bundle ``final`` left beside it: ``.tmp-NAME-PID`` folders that
    no live build holds (a SIGKILL leaves no way to remove them), and ``.old-NAME-PID`` folders of a
    ``--force`` swap whose process is gone. Returns what was removed."""
    gone = []
    for p in final.parent.glob(f".tmp-{final.name}-*"):
        try:
            fd = os.open(p, os.O_RDONLY | os.O_DIRECTORY)
        except OSError:
            continue
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            pid = p.name.rpartition("-")[2]
            if e.errno in (errno.EWOULDBLOCK, errno.EAGAIN) or not pid.isdigit() or alive(int(pid)):
                continue  # a live build of the same bundle (without flock: its process is there)
        finally:
            os.close(fd)
        shutil.rmtree(p, ignore_errors=True)
        gone.append(p)
    for p in final.parent.glob(f".old-{final.name}-*"):
        pid = p.name.rpartition("-")[2]
        if pid.isdigit() and not alive(int(pid)):
            shutil.rmtree(p, ignore_errors=True)
            gone.append(p)
    if gone:
        log.info("removed %d folder%s left by dead builds of %s", len(gone), "s" * (len(gone) > 1), final.name)
    return gone


def _build_into(cfg: ScenarioConfig, final: Path, tmp: Path, progress: Progress | None) -> tuple[Path, bool]:
    say = progress or (lambda stage, frac: None)
    timings: dict[str, float] = {}
    try:
        t0 = time.perf_counter()
        say("network", 0.0)
        net_file = generate_network(cfg.network, tmp / "net.net.xml", cfg.seed, cfg.source_dir)
        geom = parse_network(net_file)
        if cfg.demand.pedestrians and not geom.has_pedestrian_lanes:
            raise TwinError(f"{cfg.name}: the network has no pedestrian lanes (sidewalks); rebuild it with "
                            "'netconvert --sidewalks.guess --crossings.guess' or set demand.pedestrians = false")
        timings["network_s"] = time.perf_counter() - t0
        say("buildings", 0.05)
        t1 = time.perf_counter()
        rng = np.random.default_rng([cfg.seed, 1])
        extra: dict[str, Any] = {}
        if cfg.buildings.source == "osm":
            footprints, heights, extra["height_sources"] = osm_buildings(
                resolve_path(cfg.network.file, cfg.source_dir), net_file, geom, cfg.buildings, rng)
        else:
            footprints, heights = make_buildings(geom.streets, geom.bounds, cfg.buildings, rng)
        city = City.from_parts(geom, footprints, heights)
        city.save(tmp)
        timings["buildings_s"] = time.perf_counter() - t1
        say("demand", 0.1)
        t2 = time.perf_counter()
        if cfg.demand.source == "files":
            routes, additional = demand_files(cfg.demand, cfg.source_dir)
        else:
            routes, additional = make_demand(net_file, tmp, cfg.demand, cfg.seed), []
        timings["demand_s"] = time.perf_counter() - t2
        t3 = time.perf_counter()
        d = cfg.demand
        store, shortfall = record_traffic(
            net_file, routes, d, cfg.users, cfg.seed, additional=additional, log_file=tmp / "sumo.log",
            progress=lambda t: say("traffic", 0.15 + 0.8 * (t - d.begin_s) / (d.warmup_s + d.duration_s)))
        timings["traffic_s"] = time.perf_counter() - t3
        say("saving", 0.95)
        store.save(tmp / "traffic.npz")
        manifest = {
            "name": cfg.name, "config_hash": cfg.build_hash(), "config": to_dict(cfg),
            "twin_version": __version__, "sumo_version": sumo_version(),
            "created_unix": time.time(), "timings": timings,
            "shortfall_max": {"urllc": int(shortfall[:, 0].max()), "embb": int(shortfall[:, 1].max())},
            "shortfall_steps": int((shortfall.sum(1) > 0).sum()),
            "sumo_warnings": sumo_warnings(tmp / "sumo.log"),
            **extra,
        }
        (tmp / "manifest.json").write_text(json.dumps(manifest, indent=2))
        if final.exists() or final.is_symlink():  # --force: swap the old bundle out only now
            old = final.parent / f".old-{final.name}-{os.getpid()}"
            os.replace(final, old)
            os.replace(tmp, final)
            if old.is_symlink():  # a linked bundle: drop the link, leave what it points at
                old.unlink()
            else:
                shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, final)
        say("done", 1.0)
        return final, True
    except BaseException as e:
        # SUMO's tools do not all notice a full disk (netgenerate exits 0 with a truncated network):
        # a failure with next to no space left is the disk's
        full = is_full(e) or (isinstance(e, (TwinError, OSError)) and nearly_full(tmp))
        written = folder_bytes(tmp) if full else 0
        shutil.rmtree(tmp, ignore_errors=True)
        if full:
            raise full_disk(final, written, more=True) from None
        raise


def sumo_warnings(log: Path) -> dict[str, int]:
    """Counts of SUMO's warnings in a run's log: persons jammed (and moved on), vehicle teleports."""
    jammed = teleports = 0
    try:
        with open(log, errors="replace") as f:
            for line in f:
                if line.startswith("Warning: "):
                    jammed += "is jammed" in line
                    teleports += line.startswith("Warning: Teleporting vehicle")
    except OSError:
        pass
    return {"persons_jammed": jammed, "vehicle_teleports": teleports}


# ---------------------------------------------------------------------- loading
# manifest.json keys and their types; name and config_hash are required, the rest may be absent
MANIFEST_TYPES: dict[str, type | tuple[type, ...]] = {
    "name": str, "config_hash": str, "config": dict, "twin_version": str, "sumo_version": str,
    "created_unix": (int, float), "timings": dict, "shortfall_max": dict, "shortfall_steps": int,
    "sumo_warnings": dict, "height_sources": dict}


def read_manifest(folder: Path, config: ScenarioConfig) -> dict[str, Any]:
    """A bundle's manifest.json, checked: a JSON object with the types above, of this config's bundle."""
    fix = f"rebuild with 'twin build {config.name} --force'"
    try:
        m = json.loads((folder / "manifest.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        raise TwinError(f"{folder}: damaged bundle (manifest.json unreadable); {fix}") from None
    if not isinstance(m, dict):
        raise TwinError(f"{folder}: damaged bundle (manifest.json holds {type(m).__name__}, not an object); {fix}")
    for key, typ in MANIFEST_TYPES.items():
        v = m.get(key)
        if (key in m or key in ("name", "config_hash")) and (not isinstance(v, typ) or isinstance(v, bool)):
            raise TwinError(f"{folder}: damaged bundle (manifest.json: {key} = {shown(v, 40)}); {fix}")
    if m["config_hash"] != config.build_hash():
        raise TwinError(f"{folder}: damaged bundle (manifest.json: built from config {shown(m['config_hash'], 40)}, "
                        f"not {config.build_hash()}); {fix}")
    return m


class Scenario:
    """A loaded scenario: config, city, traffic and (lazily) the LoS engine."""

    def __init__(self, config: ScenarioConfig, folder: Path):
        self.config = config
        self.folder = folder
        self.manifest: dict[str, Any] = read_manifest(folder, config)

    def _damaged(self, what: str, e: BaseException) -> TwinError:
        detail = (str(e).splitlines() or [type(e).__name__])[0][:120] or type(e).__name__
        return TwinError(f"{self.folder}: damaged {what} ({detail}); rebuild with "
                         f"'twin build {self.config.name} --force'")

    @cached_property
    def city(self) -> City:
        import shapely.errors

        try:
            return City.load(self.folder)
        except (*DAMAGED, shapely.errors.ShapelyError) as e:
            raise self._damaged("city files", e) from None

    @cached_property
    def traffic(self) -> TrajectoryStore:
        try:
            return TrajectoryStore.load(self.folder / "traffic.npz", hint=self.config.name)
        except DAMAGED as e:
            raise self._damaged("traffic file", e) from None

    @cached_property
    def los(self) -> EmbreeLos:
        """The default LoS engine (Embree) on this city."""
        return self.los_engine("embree")

    @overload
    def los_engine(self, engine: Literal["embree"] = "embree") -> EmbreeLos: ...
    @overload
    def los_engine(self, engine: Literal["exact"]) -> ShadowLos: ...
    @overload
    def los_engine(self, engine: str) -> LosEngine: ...

    def los_engine(self, engine: str = "embree") -> LosEngine:
        """A new LoS engine ``engine`` ("embree" | "exact") on this city."""
        return make_los(self.city, engine=engine)

    def __repr__(self) -> str:
        return f"Scenario({self.config.name!r}, {self.folder})"


def with_interval(scenario: Scenario, interval_s: float | None) -> Scenario:
    """``scenario`` with the UAVs' decision interval set to ``interval_s`` [s] (None: as it is): the
    same traffic store, replayed at another stride, episodes as long in seconds as before (as many
    whole decision steps as fit). One line when Delta t is not a whole number of the store's steps."""
    if interval_s is None:
        return scenario
    dt = float(scenario.traffic.dt)
    k = float(interval_s) / dt
    if not interval_s > 0 or abs(k - round(k)) > 1e-9 or round(k) < 1:
        raise TwinError(f"--interval {interval_s:g}: the decision interval must be a whole number of the store's "
                        f"{dt:g} s steps; give a multiple of {dt:g}")
    cfg = scenario.config
    steps = max(1, int(round(cfg.planning.episode_steps * cfg.uavs.decision_interval_s / float(interval_s))))
    out = copy.copy(scenario)  # shares the loaded city, traffic and LoS engine
    out.config = dataclasses.replace(cfg, uavs=dataclasses.replace(cfg.uavs, decision_interval_s=float(interval_s)),
                                     planning=dataclasses.replace(cfg.planning, episode_steps=steps))
    return out


def load_scenario(name_or_path: str | Path, *, cache: str | Path | None = None,
                  progress: Progress | None = None) -> Scenario:
    """Load a scenario by name or path, building its bundle first when it is missing."""
    cfg = load_config(resolve(name_or_path))
    folder, _ = build_bundle(cfg, cache=cache, progress=progress)
    return Scenario(cfg, folder)


def summary(scn: Scenario) -> dict[str, Any]:
    """The facts `twin info --json` prints."""
    city, tr = scn.city, scn.traffic
    by_kind, by_class = tr.count_by_kind(), tr.count_by_class()
    pc = tr.present_by_class()
    hr = [float(city.heights.min()), float(city.heights.max())] if len(city.heights) else [0.0, 0.0]
    return {
        "name": scn.config.name,
        "bundle": str(scn.folder),
        "config_hash": scn.manifest.get("config_hash"),
        "area_m": list(city.size_m),
        "bounds_m": list(city.bounds),
        "buildings": len(city.footprints),
        "triangles": int(len(city.mesh.faces)),
        "height_range_m": hr,
        "persons": by_kind["pedestrian"],
        "vehicles": by_kind["vehicle"],
        "urllc": by_class["urllc"],
        "embb": by_class["embb"],
        "present_min": int(tr.present_count.min()),
        "present_max": int(tr.present_count.max()),
        "urllc_present_min": int(pc[:, 0].min()),
        "embb_present_min": int(pc[:, 1].min()),
        "duration_s": tr.duration_s,
        "dt_s": tr.dt,
        "steps": tr.n_steps,
        "uavs": scn.config.uavs.count,
        "sumo_version": scn.manifest.get("sumo_version"),
        "twin_version": scn.manifest.get("twin_version"),
        **({"height_sources": scn.manifest["height_sources"]} if "height_sources" in scn.manifest else {}),
    }
