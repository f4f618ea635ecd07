"""Imports point down: no module imports a package above its own (function-level imports included)."""

from __future__ import annotations

import ast
from pathlib import Path

ORDER = ("errors", "jit", "config", "geometry", "city", "traffic", "radio", "scenario", "coverage", "planning",
         "experiments", "viz", "bench", "demo", "commands", "cli")
"""The layers, lowest first; a package's ``commands`` / ``demo`` modules are CLI wiring, above all."""
CLI_MODULES = ("commands", "demo", "osm_commands")
KNOWN = {("twin/city/network.py", "twin.traffic.tools"), ("twin/city/osm.py", "twin.traffic.tools"),
         ("twin/city/osm.py", "twin.scenario"), ("twin/config.py", "twin.traffic.tools")}
"""Upward imports that predate this test (the SUMO tool paths and the OSM import's bundle step)."""


def test_imports_point_down() -> None:
    rank = {n: i for i, n in enumerate(ORDER)}
    root = Path(__file__).resolve().parents[1]
    bad = []
    for f in sorted((root / "twin").rglob("*.py")):
        rel = f.relative_to(root)
        parts = rel.with_suffix("").parts[1:]
        if parts[0] not in rank or parts[-1] in CLI_MODULES:
            continue
        for node in ast.walk(ast.parse(f.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module] if isinstance(node, ast.ImportFrom) and node.module else []
            for name in names:
                top = name.split(".")[1] if name.startswith("twin.") else None
                if top in rank and rank[top] > rank[parts[0]] and (rel.as_posix(), name) not in KNOWN:
                    bad.append(f"{rel} imports {name}")
    assert not bad, bad
