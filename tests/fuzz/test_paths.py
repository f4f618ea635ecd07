"""Paths as users type them: relative, with spaces, in any script; given as flags or through the
environment; and a twin run by its interpreter's full path without the venv on PATH."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest

from tests.fuzz.helpers import SMALL, copy_bundle, twin_process, write_toml
from twin.scenario import Scenario

ODD = "dir with spaces/ünïcødé ✓"


@pytest.fixture()
def odd_cwd(tmp_path: Path) -> Path:
    cwd = tmp_path / "wörk dir"
    cwd.mkdir()
    return cwd


def _run(cwd: Path, *argv: str, env: dict | None = None, timeout: float = 300):  # noqa: ANN202
    old = os.getcwd()
    os.chdir(cwd)
    try:
        return twin_process(*argv, env=env, timeout=timeout)
    finally:
        os.chdir(old)


def test_a_fresh_build_into_a_relative_cache(odd_cwd: Path) -> None:
    """What a new user types first: a relative --cache-dir, then the same through TWIN_CACHE_DIR."""
    write_toml(odd_cwd / "tinytest.toml")
    r = _run(odd_cwd, "build", "tinytest.toml", "--cache-dir", f"{ODD}/cache")
    assert r.returncode == 0, r.stderr[-600:]
    built = [p for p in (odd_cwd / ODD / "cache").iterdir()]
    assert len(built) == 1 and (built[0] / "manifest.json").is_file(), built
    r = _run(odd_cwd, "info", "tinytest.toml", "--json", env={"TWIN_CACHE_DIR": f"{ODD}/cache"})
    assert r.returncode == 0, r.stderr[-600:]
    assert json.loads(r.stdout.splitlines()[-1])["bundle"] == str(built[0])  # found, not built again


def test_relative_out_and_scenario_dir(odd_cwd: Path, tiny_scenario: Scenario) -> None:
    scen = odd_cwd / ODD / "scenarios"
    scen.mkdir(parents=True)
    write_toml(scen / "tinytest.toml")
    copy_bundle(tiny_scenario.folder, odd_cwd / "c")
    env = {"TWIN_SCENARIO_DIR": f"{ODD}/scenarios", "TWIN_CACHE_DIR": "c"}
    r = _run(odd_cwd, "scenarios", "--json", env=env)
    assert r.returncode == 0 and "tinytest" in {row["name"] for row in json.loads(r.stdout)}, r.stderr[-600:]
    r = _run(odd_cwd, "train", "tinytest", "--algo", "kmeans", "--episodes", "1", "--out", f"{ODD}/run", *SMALL,
             env=env)
    assert r.returncode == 0, r.stderr[-600:]
    assert (odd_cwd / ODD / "run" / "metrics.jsonl").is_file()
    r = _run(odd_cwd, "record", "tinytest", "--steps", "2", "--out", f"{ODD}/x y.rrd", env=env)
    assert r.returncode == 0, r.stderr[-600:]
    assert (odd_cwd / ODD / "x y.rrd").stat().st_size > 0


def test_the_rrd_check_needs_no_rerun_on_path(tmp_path: Path, tiny_scenario: Scenario,
                                              monkeypatch: pytest.MonkeyPatch) -> None:
    """`twin demo` run as /path/to/venv/bin/twin, the venv not activated: the rerun CLI is the one
    of this interpreter's rerun-sdk, not a PATH lookup."""
    from twin.viz.demo import verify_rrd
    from twin.viz.episode import run_episode
    from twin.viz.recorder import record

    out = tmp_path / "a b.rrd"
    record(tiny_scenario, run_episode(tiny_scenario, 2), out)
    monkeypatch.setenv("PATH", str(tmp_path / "nothing-here"))
    assert shutil.which("rerun") is None
    assert "verified" in verify_rrd(out)
