"""Named planning presets (twin train --preset NAME): what they set, what wins, what is refused."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.test_cli import twin
from twin.errors import TwinError
from twin.planning import parse_overrides, planning_config, value_of
from twin.planning.preset import as_sets, load, names


def test_every_preset_is_a_valid_planning_config() -> None:
    assert "student" in names()
    for name in names():
        keys = load(name)
        assert keys
        cfg = planning_config(keys)
        assert all(value_of(cfg, k) == v for k, v in keys.items())
        assert parse_overrides(as_sets(name)) == keys  # the ladder's form says the same


def test_an_unknown_preset_names_the_shipped_ones() -> None:
    with pytest.raises(TwinError, match="unknown preset 'nope'; use one of .*student"):
        load("nope")
    with pytest.raises(TwinError, match="unknown preset"):
        load("../presets/student")


def test_train_applies_the_preset_under_set(tmp_path: Path) -> None:
    out = tmp_path / "run"
    small = [f"--set={kv}" for kv in ("episode_steps=3", "teacher_episodes=1", "warmup_steps=2", "batch_size=4",
                                      "critic_warmup_updates=1", "hidden=8")]
    r = twin("train", "tiny", "--algo", "maddpg", "--episodes", "2", "--out", str(out), "--preset", "student",
             "--set", "actor_lr=0.01", *small,
             env={"TWIN_CACHE_DIR": str(tmp_path / "cache")})
    assert r.returncode == 0, r.stderr
    cfg = json.loads((out / "run.json").read_text())["config"]
    assert cfg["observe_ahead"] is True and cfg["maddpg"]["actor"] == "scores" and cfg["maddpg"]["teacher"] == "ahead"
    assert cfg["training"]["actor_lr"] == 0.01  # --set wins
    assert "sac" not in cfg and "bo" not in cfg  # a MADDPG run records the sections it reads
    r = twin("train", "tiny", "--algo", "maddpg", "--episodes", "3", "--out", str(out), "--resume",
             "--preset", "student", env={"TWIN_CACHE_DIR": str(tmp_path / "cache")})
    assert r.returncode == 2 and "new runs only" in r.stderr and len(r.stderr.strip().splitlines()) == 1
