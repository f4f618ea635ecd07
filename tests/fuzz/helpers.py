"""What every bad input must give: exit 2, one line ``twin: error: <problem>; <fix>`` as the last
line of stderr, no traceback, and every file written before byte-identical afterwards."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from tests.conftest import TINY
from twin.cli import main

# the tiny test scenario with 2 s decisions (training episodes of a few steps take milliseconds)
TOML_SECTIONS = {**TINY, "uavs": {"count": 2, "decision_interval_s": 2.0}}
SMALL = ["--set", "episode_steps=3", "--set", "hidden=16", "--set", "batch_size=8", "--set", "warmup_steps=4",
         "--set", "checkpoint_every=2"]


def write_toml(path: Path, extra: dict[str, dict] | None = None, top: dict | None = None) -> Path:
    """The tiny test scenario as a TOML file, with ``extra`` section keys and ``top`` keys replaced."""
    sections = {k: dict(v) for k, v in TOML_SECTIONS.items() if isinstance(v, dict)}
    for sec, vals in (extra or {}).items():
        sections.setdefault(sec, {}).update(vals)
    head = {"name": TINY["name"], "seed": TINY["seed"], **(top or {})}
    lines = [f"{k} = {json.dumps(v)}" for k, v in head.items()]
    for sec, vals in sections.items():
        lines.append(f"[{sec}]")
        lines += [f"{k} = {json.dumps(v)}" for k, v in vals.items()]
    path.write_text("\n".join(lines) + "\n")
    return path


def cli(capsys: pytest.CaptureFixture, *argv: str) -> tuple[int, str, str]:
    """``twin ARGV`` in this process: (exit status, stdout, stderr)."""
    capsys.readouterr()
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def twin_process(*argv: str, env: dict | None = None, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "twin.cli", *map(str, argv)], capture_output=True, text=True,
                          env={**os.environ, **(env or {})}, timeout=timeout, check=False)


def refused(rc: int, err: str, *fragments: str, alone: bool = True) -> str:
    """Assert the one-line refusal; returns the message."""
    assert "Traceback" not in err, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 2, f"exit {rc}: {err}"
    assert lines, "nothing on stderr"
    last = lines[-1]
    assert last.startswith("twin: error: "), err
    assert sum(ln.startswith("twin: error:") for ln in lines) == 1, err
    assert "; " in last, last  # the problem; the fix
    if alone:
        assert len(lines) == 1, err
    for f in fragments:
        assert f in last, (f, last)
    return last


def snapshot(*roots: Path) -> dict[str, bytes | str | None]:
    """Every file and folder under ``roots``: bytes of files, link targets, None for folders."""
    out: dict[str, bytes | str | None] = {}
    for root in roots:
        if not root.exists() and not root.is_symlink():
            out[str(root)] = "<absent>"
            continue
        for p in [root, *sorted(root.rglob("*"))] if root.is_dir() else [root]:
            if p.is_symlink():
                out[str(p)] = "-> " + os.readlink(p)
            elif p.is_file():
                out[str(p)] = p.read_bytes()
            else:
                out[str(p)] = None
    return out


def copy_bundle(src_folder: Path, cache: Path) -> Path:
    """A private copy of a built bundle in ``cache`` (the same name, so the config finds it)."""
    cache.mkdir(parents=True, exist_ok=True)
    dst = cache / src_folder.name
    shutil.copytree(src_folder, dst)
    return dst


def tiny_world(tiny_scenario: Any, tmp_path_factory: pytest.TempPathFactory, name: str,
               episodes: int | None = None) -> dict[str, Path]:
    """A private world in a fresh folder ``name``: the tiny scenario's file (``toml``), a cache holding
    its bundle (``cache``, ``bundle``) and, with ``episodes``, a finished maddpg run of that many
    episodes trained through the CLI (``run``)."""
    root = tmp_path_factory.mktemp(name)
    toml = write_toml(root / "tinytest.toml")
    cache = root / "cache"
    world = {"root": root, "toml": toml, "cache": cache, "bundle": copy_bundle(tiny_scenario.folder, cache)}
    if episodes is not None:
        world["run"] = root / "run"
        assert main(["train", str(toml), "--algo", "maddpg", "--episodes", str(episodes), "--seed", "0", "--out",
                     str(world["run"]), "--cache-dir", str(cache), *SMALL]) == 0
    return world
