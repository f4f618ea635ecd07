"""[planning]'s sub-tables: each learner's keys live in their owner's table, a bare name means one
key, run.json records only the tables its algorithm reads."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.test_cli import twin
from twin.config import PLANNING_SECTIONS, from_dict
from twin.errors import TwinError
from twin.planning import OWN_KEYS, SECTION_KEYS, config_dict, parse_overrides, planning_config, value_of
from twin.planning.algos import TABLE


def test_a_bare_name_is_one_key() -> None:
    names = list(OWN_KEYS) + [k for keys in SECTION_KEYS.values() for k in keys]
    assert len(names) == len(set(names)), sorted(n for n in names if names.count(n) > 1)
    assert set(SECTION_KEYS) == set(PLANNING_SECTIONS)


def test_dotted_and_bare_keys_set_the_same_field() -> None:
    a = planning_config(parse_overrides(["maddpg.policy_delay=3", "training.gamma=0.9", "sac.alpha_lr=0.01"]))
    b = planning_config(parse_overrides(["policy_delay=3", "gamma=0.9", "alpha_lr=0.01"]))
    assert a == b
    assert (a.maddpg.policy_delay, a.training.gamma, a.sac.alpha_lr) == (3, 0.9, 0.01)
    assert value_of(a, "maddpg.policy_delay") == value_of(a, "policy_delay") == 3
    # a later entry wins, whichever form it has
    assert planning_config(parse_overrides(["gamma=0.5", "training.gamma=0.7"])).training.gamma == 0.7


@pytest.mark.parametrize(("item", "message"), [
    ("nosuch.gamma=1", "unknown section 'nosuch'"),
    ("sac.gamma=1", r"unknown key 'sac.gamma'; \[planning.sac\] holds alpha_lr"),
    ("sac_alpha_lr=0.1", "unknown key 'sac_alpha_lr'; known keys: .*sac.{alpha_lr"),
    ("maddpg.policy_delay=0", "policy_delay = 0 is out of range"),
])
def test_a_bad_key_names_the_tables(item: str, message: str) -> None:
    with pytest.raises(TwinError, match=message):
        planning_config(parse_overrides([item]), origin="--set")


def test_a_scenario_file_nests_the_tables_strictly() -> None:
    cfg = from_dict({"name": "x", "planning": {"episode_steps": 5, "maddpg": {"teacher": "probe"}}})
    assert cfg.planning.maddpg.teacher == "probe" and cfg.planning.episode_steps == 5
    with pytest.raises(TwinError, match=r"planning: unknown key 'gamma'; it belongs in the sub-table \[planning.training\]"):  # flat in the file: refused
        from_dict({"name": "x", "planning": {"gamma": 0.9}})
    with pytest.raises(TwinError, match=r"planning.maddpg must be a table"):
        from_dict({"name": "x", "planning": {"maddpg": 3}})


def test_each_algorithm_records_its_own_tables() -> None:
    cfg = planning_config()
    assert set(config_dict(cfg, TABLE["sac"].sections)) - set(OWN_KEYS) == {"training", "sac"}
    assert set(config_dict(cfg, TABLE["maddpg-bo"].sections)) - set(OWN_KEYS) == {"training", "maddpg", "bo"}
    assert set(config_dict(cfg, TABLE["kmeans"].sections)) == set(OWN_KEYS)
    for algo in ("maddpg", "maddpg-pis", "maddpg-fa"):
        assert TABLE[algo].sections == ("training", "maddpg")


def test_train_takes_a_dotted_set_and_records_the_tables(tmp_path: Path) -> None:
    out = tmp_path / "sac"
    r = twin("train", "tiny", "--algo", "sac", "--episodes", "2", "--out", str(out), "--set", "episode_steps=3",
             "--set", "training.warmup_steps=2", "--set", "batch_size=4", "--set", "sac.alpha_init=0.2",
             env={"TWIN_CACHE_DIR": str(tmp_path / "cache")})
    assert r.returncode == 0, r.stderr
    cfg = json.loads((out / "run.json").read_text())["config"]
    assert cfg["sac"]["alpha_init"] == 0.2 and cfg["training"]["warmup_steps"] == 2 and "maddpg" not in cfg
    r = twin("train", "tiny", "--algo", "sac", "--episodes", "2", "--out", str(tmp_path / "bad"),
             "--set", "sac.policy_delay=2", env={"TWIN_CACHE_DIR": str(tmp_path / "cache")})
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "[planning.sac] holds" in r.stderr


def test_the_cross_checks_hold_for_set_and_file_alike() -> None:
    from twin.errors import TwinError

    with pytest.raises(TwinError, match=r"maddpg.noise_end \(0.3\) > maddpg.noise_start.*make the exploration noise decay"):
        planning_config(noise_start=0.1, noise_end=0.3)
    with pytest.raises(TwinError, match="w_thr..w_coll are all 0; give at least one"):
        planning_config(w_thr=0.0, w_cov=0.0, w_bal=0.0, w_energy=0.0, w_coll=0.0)
