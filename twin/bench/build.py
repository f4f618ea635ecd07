"""`twin bench build [NAME]`: build a scenario from nothing (SUMO included) into a fresh cache."""

from __future__ import annotations

import tempfile
import time
from typing import Any

from twin.config import load_config
from twin.scenario import build_bundle, resolve

NEEDS_SCENARIO = False  # takes the name and builds it itself


def run(name: str, *, quick: bool = False, **_: Any) -> dict[str, Any]:
    cfg = load_config(resolve(name))
    with tempfile.TemporaryDirectory(prefix="twin-bench-") as tmp:
        t0 = time.perf_counter()
        folder, _built = build_bundle(cfg, cache=tmp, force=True)
        total = time.perf_counter() - t0
        import json

        manifest = json.loads((folder / "manifest.json").read_text())
        size = sum(p.stat().st_size for p in folder.iterdir())
    return {"scenario": cfg.name, "build_s": total, **manifest["timings"], "bundle_mb": size / 1e6,
            "target_build_s": 30.0}
