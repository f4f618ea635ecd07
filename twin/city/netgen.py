"""Making a scenario's road network: netgenerate (grid, spider, random), a copied .net.xml, or an
OpenStreetMap extract through netconvert (:func:`twin.osm.network.osm_network`)."""

from __future__ import annotations

import gzip
import shutil
from pathlib import Path

from twin.config import NetworkConfig, resolve_path
from twin.errors import TwinError
from twin.osm.network import osm_network
from twin.sumo_tools import run_tool

MAX_NET_BYTES = 2 * 1024**3  # a .net.xml (decompressed); a country's network, not a city's


def generate_network(cfg: NetworkConfig, out: Path, seed: int, source_dir: str = "") -> Path:
    """Write ``out`` (a .net.xml) with netgenerate, or copy the configured file."""
    if cfg.source == "file":
        src = resolve_path(cfg.file, source_dir)
        if not src.is_file():
            raise TwinError(f"network.file: {src} does not exist; give the path to a .net.xml "
                            "(relative to the scenario file)")
        if src.stat().st_size > MAX_NET_BYTES:
            raise TwinError(f"network.file: {src} is {src.stat().st_size / 1024**2:.0f} MiB, over the "
                            f"{MAX_NET_BYTES // 1024**2} MiB a network may have; cut the network to the city first")
        if src.suffix == ".gz":
            with gzip.open(src, "rb") as fin, open(out, "wb") as fout:
                copied = 0
                while chunk := fin.read(1 << 20):  # a compression bomb stops at the cap
                    copied += len(chunk)
                    if copied > MAX_NET_BYTES:
                        raise TwinError(f"network.file: {src} holds more than {MAX_NET_BYTES // 1024**2} MiB "
                                        "decompressed; cut the network to the city first")
                    fout.write(chunk)
        else:
            shutil.copyfile(src, out)
        return out
    if cfg.source == "osm":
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
