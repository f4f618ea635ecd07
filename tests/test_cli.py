"""The command line as a user meets it: real subprocesses, exit codes, one-line errors."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import TINY


def twin(*args: str, env: dict | None = None, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "twin.cli", *args], capture_output=True, text=True,
                          env={**os.environ, **(env or {})}, cwd=cwd, timeout=300)


def tiny_toml(tmp_path: Path) -> Path:
    lines = [f'name = "{TINY["name"]}"', f"seed = {TINY['seed']}"]
    for sec, vals in TINY.items():
        if isinstance(vals, dict):
            lines.append(f"[{sec}]")
            for k, v in vals.items():
                lines.append(f"{k} = {json.dumps(v)}")
    p = tmp_path / "tinytest.toml"
    p.write_text("\n".join(lines) + "\n")
    return p


def test_info_json_and_cache(tmp_path: Path) -> None:
    scn = tiny_toml(tmp_path)
    env = {"TWIN_CACHE_DIR": str(tmp_path / "cache")}
    r = twin("build", str(scn), env=env)
    assert r.returncode == 0, r.stderr
    assert "built in" in r.stdout
    r = twin("build", str(scn), env=env)
    assert r.returncode == 0 and "up to date" in r.stdout
    r = twin("info", str(scn), "--json", env=env)
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout)
    for key in ("area_m", "buildings", "triangles", "height_range_m", "persons", "vehicles", "urllc", "embb",
                "duration_s", "dt_s"):
        assert key in info
    r = twin("simulate", str(scn), "--steps", "3", "--json", env=env)
    rows = [json.loads(line) for line in r.stdout.splitlines()]
    assert r.returncode == 0 and len(rows) == 3 and rows[1]["t_s"] - rows[0]["t_s"] == 10


def test_scenarios_lists_bundled() -> None:
    r = twin("scenarios", "--json")
    assert r.returncode == 0
    names = {row["name"] for row in json.loads(r.stdout)}
    assert {"manhattan", "tiny"} <= names


@pytest.mark.parametrize("args, fragment", [
    (["info", "atlantis"], "unknown scenario 'atlantis'"),
    (["build", "nowhere/x.toml"], "no such scenario file"),
    (["simulate", "tiny", "--steps", "0"], "--steps 0"),
    (["frobnicate"], "unknown command 'frobnicate'; use one of"),
    (["bench", "warp"], "unknown benchmark 'warp'; use one of"),
    (["bench", "step", "tiny", "--set", "hidden=8"], "unrecognized arguments: '--set hidden=8'; remove them (see 'twin bench step --help')"),
    (["bench", "learn", "--rung", "1"], "unknown benchmark 'learn'; use twin experiment ladder"),
    (["bench", "reference"], "unknown benchmark 'reference'; use twin experiment reference"),
    (["experiment", "ladder", "--rung", "1", "--set", "nokey=1"], "unknown key 'nokey'"),
    (["experiment", "ladder", "--rung", "1", "--set", "action"], "expected KEY=VALUE"),
    (["experiment", "ladder", "--rung", "9"], "unknown rung 9; choose one of 1, 2"),
    (["experiment", "ladder", "--seeds", "3"], "unrecognized arguments: '--seeds 3'; remove them (see 'twin experiment ladder --help')"),
])
def test_bad_input_one_line_exit_2(args: list[str], fragment: str) -> None:
    r = twin(*args)
    assert r.returncode == 2
    assert fragment in r.stderr
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_bad_toml_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[uavs]\naltitude_min_m = 300.0\n")
    r = twin("info", str(bad))
    assert r.returncode == 2 and "altitude_min_m" in r.stderr and "Traceback" not in r.stderr


def test_json_stdout_stays_clean_while_building(tmp_path: Path) -> None:
    """Logs and progress go to stderr: a first `info --json` (which builds) prints only JSON."""
    scn = tiny_toml(tmp_path)
    r = twin("-v", "info", str(scn), "--json", env={"TWIN_CACHE_DIR": str(tmp_path / "fresh")})
    assert r.returncode == 0, r.stderr
    json.loads(r.stdout)
